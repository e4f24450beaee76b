"""The sensor description: one TOML file for the camera, imager, lasers, flight software and
targets that every command simulates (docs/sensor.md documents each key, with its unit).

``load_sensor(path)`` reads and validates a description, listing every problem at once
(SensorDescriptionError); ``shipped_sensor("oe")`` is the built-in example every command uses by
default, ``shipped_sensor("dart")`` the second one. Paths inside a description are relative
to its folder. ``SensorDescription.to_dict()`` is the description made self-contained (the
lens model, Target Matrices and ILOAD inline): what a sweep carries to its workers and what
each run writes to ``sensor.toml`` beside its results, with the SHA-256 of every file read.

Sections
--------
- ``[camera]``: the lens, as one of ``pinhole = {fl_px, cx_px, cy_px}`` (with
  ``imagersize``), ``cameramodel = "FILE"`` (an mrcal ``.cameramodel``, any lens model) or
  ``lensmodel`` + ``intrinsics`` (+ ``imagersize``) inline; ``axes`` (the imager-to-sensor
  mapping: "eq345" or a 3x3 matrix R_camera_sensor), ``pixel_pitch_m``, ``f_number``,
  ``focus_distance_m``, ``transmittance = {808 = .., 850 = ..}`` and
  ``filter_bandwidth_nm`` (the band-pass per band: how much sunlight it admits).
- ``[imager]``: the ImagerModel's parameters (its size is the camera's).
- ``[laser.850]``, ``[laser.808]``: each laser's position beside the lens (sensor frame),
  emitting radius, divergence (half-angle) and power limits.
- ``[flight]``: ``iload = "default" | "generate" | "FILE"`` (TOML or binary) or an inline
  ILOAD table; with "generate", ``oct = "FILE"``, an ILOAD whose table it takes.
- ``[targets.srt]``, ``[targets.lrt]``: ``matrix`` (a shipped Target Matrix name, a TOML
  file or an inline table), ``lens``, ``divergence_rad`` and ``filter``: the optics the
  reflectors are built with.
"""

import copy
import dataclasses
import hashlib
import math
import tomllib
import warnings
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from avgsim.files import toml_document, write_text
from avgsim.optics.camera import EQ345_CAMERA_FROM_SENSOR, CameraModel
from avgsim.optics.imager import ImagerModel
from avgsim.optics.spectra import filter_transmittance
from avgsim.pipeline import frames as _frames
from avgsim.pipeline.azel import IdentityCorrection, ImagerCalibration, RadialCorrection
from avgsim.pipeline.iload import Iload, IloadError, default_iload, roi_margin_px, target_from_dict
from avgsim.pipeline.targets import load_target, target_names
from avgsim.scenes.target import target_design, target_meshes
from avgsim.validation import (
    ProblemsError,
    describe,
    integer_problem,
    real_array_problem,
    real_problem,
)

__all__ = [
    "BANDS_NM",
    "SHIPPED_SENSORS",
    "Laser",
    "SensorDescription",
    "SensorDescriptionError",
    "TargetOptics",
    "default_sensor",
    "iload_sensor",
    "load_sensor",
    "sensor_from_dict",
    "settings_sensor",
    "shipped_sensor",
    "shipped_text",
]

#: The sensor's two laser bands, nm: the foreground (850, which the targets' filters pass)
#: and the background (808, which they absorb). Materials, filters and the render layers are
#: tabulated at these two wavelengths (docs/sensor.md).
BANDS_NM = (850.0, 808.0)

#: The descriptions shipped with avgsim: name -> file in avgsim/avgsim/sim/data.
SHIPPED_SENSORS = {"oe": "sensor_oe.toml", "dart": "sensor_dart.toml"}

#: The mapping of seed 002's eqs 3-5 (optics.camera.EQ345_CAMERA_FROM_SENSOR).
EQ345 = "eq345"


class SensorDescriptionError(ProblemsError):
    """A sensor description with problems; ``problems`` lists each."""

    what = "sensor description"


@dataclass(frozen=True)
class Laser:
    """One illuminator: position beside the lens (sensor frame, m), emitting disc radius (m),
    divergence half-angle (rad), and the power range the OCT may command (W)."""

    offset_m: tuple = (0.0, 0.03, 0.0)
    radius_m: float = 0.005
    divergence_rad: float = 0.14
    max_power_w: float = 2.0
    min_power_w: float = 0.001


@dataclass(frozen=True, eq=False)
class TargetOptics:
    """A target as built: its Target Matrix, its reflectors' optics and its mounting plate.

    ``design``: the negative lens (``{"divergence_rad": ...}``, as scenes.target_design
    gives), None for lens-less cubes. ``filter``: the window's transmittance per band
    ``{808.0: t, 850.0: t}``, or None for the shipped long-pass glass
    (optics.filter_transmittance). ``plate_margin_m``: how far the mounting plate extends
    beyond the cubes on each side (scenes.target_meshes' ``margin``).
    """

    target: object  # avgsim.pipeline.targets.Target
    design: dict | None = None
    filter: dict | None = None
    plate_margin_m: float = 0.02  # the mounting plate beyond the cubes, each side

    def window_transmittance(self, band):

        if self.filter is None:
            return float(filter_transmittance(band))
        return float(self.filter[float(band)])


@dataclass(frozen=True, eq=False)
class SensorDescription:
    """A validated sensor description (load_sensor, shipped_sensor, sensor_from_dict).

    ``camera`` (optics.CameraModel), ``imager`` (optics.ImagerModel, the camera's size),
    ``lasers`` ({850.0: Laser, 808.0: Laser}), ``filter_bandwidth_nm``, ``iload`` (the
    flight software's pipeline.Iload), ``targets`` ({"srt": TargetOptics, "lrt": ...});
    ``files``: {what: (path, sha256)} of every file it was read from.
    """

    name: str
    description: str
    camera: object
    imager: object
    lasers: dict
    filter_bandwidth_nm: float
    iload: object
    targets: dict
    files: dict = field(default_factory=dict)
    iload_origin: str = "inline"

    # -- what the renderer and the imager need ----------------------------------------------

    def laser_settings(self):
        """``render_layers``' laser keywords: offset, radius and divergence per band."""
        return {
            "laser_offset": {b: x.offset_m for b, x in self.lasers.items()},
            "laser_radius": {b: x.radius_m for b, x in self.lasers.items()},
            "laser_divergence": {b: x.divergence_rad for b, x in self.lasers.items()},
        }

    def geometry(self, cube, *, plate="black", extra=None):
        """``geometry(band) -> MeshSpecs`` of the two targets as built
        (calibration.source.targets_geometry), plus ``extra(band)`` if given."""
        return targets_geometry(self.targets, cube, plate=plate, extra=extra)

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)

    # -- self-contained form ------------------------------------------------------------------

    def to_dict(self):
        """The description as plain data with everything inline (lens model, Target
        Matrices, ILOAD): ``sensor_from_dict`` reads it back to an equal description."""
        cam, im = self.camera, self.imager
        camera = {
            "lensmodel": cam.lensmodel,
            "intrinsics": [float(v) for v in cam.intrinsics],
            "imagersize": [int(v) for v in cam.imagersize],
            "axes": [[float(v) for v in row] for row in cam.R_camera_sensor],
            "pixel_pitch_m": float(cam.pixel_pitch),
            "f_number": float(cam.f_number),
            "focus_distance_m": float(cam.focus_distance),
            "transmittance": {_band_key(b): float(t) for b, t in cam.transmittance.items()},
            "filter_bandwidth_nm": float(self.filter_bandwidth_nm),
        }
        imager = {key: getattr(im, attr) for key, (attr, *_) in _IMAGER.items()}
        imager["gain_dn_per_e"] = float(im.gain)
        imager["qe"] = (
            {_band_key(wl): float(q) for wl, q in im.qe_bands} if im.qe_bands else im.qe_variant
        )
        lasers = {
            _band_key(b): {
                "offset_m": [float(v) for v in laser.offset_m],
                "radius_m": float(laser.radius_m),
                "divergence_rad": float(laser.divergence_rad),
                "max_power_w": float(laser.max_power_w),
                "min_power_w": float(laser.min_power_w),
            }
            for b, laser in self.lasers.items()
        }
        targets = {}
        for role, t in self.targets.items():
            entry = {"matrix": t.target.to_dict() | {"name": t.target.name}}
            entry["lens"] = t.design is not None
            if t.design is not None:
                div = np.asarray(t.design["divergence_rad"], float)
                entry["divergence_rad"] = float(div) if div.ndim == 0 else div.tolist()
            if t.filter is not None:
                entry["filter"] = {_band_key(b): float(v) for b, v in t.filter.items()}
            entry["plate_margin_m"] = float(t.plate_margin_m)
            targets[role] = entry
        return {
            "name": self.name,
            "description": self.description,
            "camera": camera,
            "imager": imager,
            "laser": lasers,
            "flight": {"iload": self.iload.to_dict()},
            "targets": targets,
        }

    def to_toml(self, header=None):
        """The self-contained description as TOML (``to_dict``), led by comment lines
        ``header`` and the files it was read from with their SHA-256."""
        lines = [f"# {line}" for line in (header or [])]
        for what, (path, digest) in self.files.items():
            lines.append(f"# {what}: {path} (sha256 {digest})")
        text = "\n".join(lines) + ("\n\n" if lines else "")
        return text + toml_document(self.to_dict())

    def provenance(self):
        """One line on what this description is and the files it came from (for a summary)."""
        files = "; ".join(f"{w} {p} (sha256 {d[:12]})" for w, (p, d) in self.files.items())
        lens = self.camera.lensmodel.removeprefix("LENSMODEL_")
        w, h = self.camera.imagersize
        return (
            f"Sensor: {self.name} ({lens} {w}x{h}, FL {self.camera.fl:.1f} px; targets "
            f"{self.targets['srt'].target.name} and {self.targets['lrt'].target.name}; ILOAD "
            f"{self.iload.name!r}, {self.iload_origin})" + (f"; read from {files}" if files else "")
        )

    def write(self, out, header=None):
        """Write ``sensor.toml`` (``to_toml``) into the folder ``out``."""
        self.write_to(Path(out) / "sensor.toml", header)

    def write_to(self, path, header=None):
        """Write the self-contained description (``to_toml``) to ``path``, atomically."""

        write_text(path, self.to_toml(header))


def _band_key(band):
    return f"{float(band):g}"


# -- the schema ---------------------------------------------------------------------------------

# [imager] key -> (ImagerModel attribute, kind, low, high); "gain_dn_per_e" and "qe" apart
_IMAGER = {
    "full_well_e": ("full_well", float, 0.0, None),
    "read_noise_e": ("read_noise", float, 0.0, None),
    "dark_current_e_per_s": ("dark_current", float, 0.0, None),
    "offset_dn": ("offset", float, 0.0, 255.0),
    "prnu": ("prnu", float, 0.0, 1.0),
    "dsnu_e": ("dsnu", float, 0.0, None),
    "hot_pixel_fraction": ("hot_pixel_fraction", float, 0.0, 1.0),
    "hot_pixel_current_e_per_s": ("hot_pixel_current", float, 0.0, None),
    "blooming": ("blooming", bool, None, None),
    "psf": ("psf", bool, None, None),
    "pattern_seed": ("pattern_seed", int, 0, 2**31 - 1),
}
_IMAGER_KEYS = (*_IMAGER, "gain_dn_per_e", "qe")
_CAMERA_KEYS = (
    "pinhole", "cameramodel", "lensmodel", "intrinsics", "imagersize", "axes",
    "pixel_pitch_m", "f_number", "focus_distance_m", "transmittance", "filter_bandwidth_nm",
)  # fmt: skip
_LASER_KEYS = ("offset_m", "radius_m", "divergence_rad", "max_power_w", "min_power_w")
_TARGET_KEYS = ("matrix", "lens", "divergence_rad", "filter", "plate_margin_m")
_TOP_KEYS = ("name", "description", "camera", "imager", "laser", "flight", "targets")
#: The largest imager side, pixels: that of the frames the flight software reads.
_MAX_PIXELS = _frames.MAX_SIDE
#: The largest corner-cube aperture a target may be built with, metres.
MAX_REFLECTOR_DIAMETER_M = 1.0
#: How closely a generated ILOAD's eq 4 must follow the lens, pixels (at worst over the
#: imager): half the 0.1 px Az/El residual a lens calibration is held to.
MAX_CORRECTION_RESIDUAL_PX = 0.05


class _Problems(list):
    """The problems found, each prefixed with where it is."""

    def unknown(self, table, d, known):
        for k in d:
            if k not in known:
                self.append(f"{table}: unknown key {k!r}; known: {', '.join(known)}")

    def table(self, where, d, key, *, required=True):
        """``d[key]`` when it is a table; else a problem and None."""
        if key not in d:
            if required:
                self.append(f"{where}: missing [{key}] table")
            return None
        v = d[key]
        if not isinstance(v, dict):
            self.append(f"{where}.{key} is {describe(v)}; expected a table")
            return None
        return v

    def number(self, where, d, key, default, *, low=None, high=None, open_low=False):
        """``d[key]`` (default when absent) as a float in bounds; else a problem and None."""
        v = d.get(key, default)
        if v is None:
            self.append(f"{where}: missing key {key!r}")
            return None
        problem = real_problem(v)
        if problem is None and low is not None and (v < low or (open_low and v == low)):
            problem = f"is {v!r}; expected {'>' if open_low else '>='} {low:g}"
        if problem is None and high is not None and v > high:
            problem = f"is {v!r}; expected at most {high:g}"
        if problem:
            self.append(f"{where}.{key} {problem}")
            return None
        return float(v)


def _read_toml(path, what, problems):
    """The parsed TOML file ``path`` and its SHA-256, or (None, None) with a problem."""
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        problems.append(f"{what}: {path} does not exist")
        return None, None
    except IsADirectoryError:
        problems.append(f"{what}: {path} is a folder; expected a file")
        return None, None
    except OSError as e:
        problems.append(f"{what}: cannot read {path}: {e.strerror}")
        return None, None
    digest = hashlib.sha256(data).hexdigest()
    try:
        return tomllib.loads(data.decode("utf-8")), digest
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, ValueError) as e:
        problems.append(f"{what}: {path} is not TOML: {e}")
        return None, digest


def _hash(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _path(base, text):
    p = Path(text).expanduser()
    return p if p.is_absolute() or base is None else Path(base) / p


def _camera(d, base, problems, files):

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import mrcal

    where = "camera"
    problems.unknown(where, d, _CAMERA_KEYS)
    forms = [k for k in ("pinhole", "cameramodel", "lensmodel") if k in d]
    lens = None  # (lensmodel, intrinsics, imagersize)
    if len(forms) != 1:
        got = f"got {', '.join(forms)}" if forms else "got none"
        problems.append(
            f"{where}: expected exactly one lens: pinhole = {{fl_px, cx_px, cy_px}}, "
            f'cameramodel = "FILE", or lensmodel with intrinsics ({got})'
        )
    elif forms[0] == "cameramodel":
        for k in ("intrinsics", "imagersize"):
            if k in d:
                problems.append(f"{where}.{k}: the .cameramodel file gives it; remove the key")
        text = d["cameramodel"]
        if not isinstance(text, str):
            problems.append(f"{where}.cameramodel is {describe(text)}; expected a file path")
        else:
            path = _path(base, text)
            if not path.is_file():
                problems.append(f"{where}.cameramodel: {path} does not exist or is not a file")
            else:
                try:
                    m = mrcal.cameramodel(str(path))
                    lm, intr = m.intrinsics()
                    lens = (lm, np.asarray(intr, float), tuple(int(v) for v in m.imagersize()))
                    files["cameramodel"] = (str(path), _hash(path))
                except Exception as e:  # mrcal raises several kinds for a bad file
                    problems.append(
                        f"{where}.cameramodel: mrcal cannot read {path}: "
                        f"{str(e).strip() or type(e).__name__}"
                    )
    else:
        size = d.get("imagersize")
        if size is None:
            problem = "is missing; expected [width, height] in pixels"
        elif not (isinstance(size, list) and len(size) == 2):
            problem = f"is {describe(size)}; expected [width, height] in pixels"
        else:
            problem = next(
                (p for p in (integer_problem(v, low=1, high=_MAX_PIXELS) for v in size) if p),
                None,
            )
        if problem:
            problems.append(f"{where}.imagersize {problem}")
            size = None
        if forms[0] == "pinhole":
            if "intrinsics" in d:
                problems.append(f"{where}.intrinsics: a pinhole takes fl_px, cx_px, cy_px")
            ph = problems.table(where, d, "pinhole")
            if ph is not None:
                problems.unknown(f"{where}.pinhole", ph, ("fl_px", "cx_px", "cy_px"))
                w = f"{where}.pinhole"
                fl = problems.number(w, ph, "fl_px", None, low=0, high=1e6, open_low=True)
                cx = problems.number(w, ph, "cx_px", None, low=-1e6, high=1e6)
                cy = problems.number(w, ph, "cy_px", None, low=-1e6, high=1e6)
                if None not in (fl, cx, cy, size):
                    lens = ("LENSMODEL_PINHOLE", np.array([fl, fl, cx, cy]), tuple(size))
        else:
            lm, intr = d["lensmodel"], d.get("intrinsics")
            try:
                n = mrcal.lensmodel_num_params(lm) if isinstance(lm, str) else None
            except Exception:
                n = None
            if n is None:
                problems.append(
                    f"{where}.lensmodel is {describe(lm)}; expected an mrcal lens model such as "
                    f"'LENSMODEL_OPENCV8' (mrcal.supported_lensmodels())"
                )
            problem = "is missing" if intr is None else real_array_problem(intr, ndim=1)
            if problem:
                problems.append(f"{where}.intrinsics {problem}")
            elif n is not None and len(intr) != n:
                problems.append(f"{where}.intrinsics has {len(intr)} values; {lm} takes {n}")
            elif n is not None and size is not None:
                lens = (lm, np.asarray(intr, float), tuple(size))
    if lens is not None:
        if np.abs(lens[1][:4]).max() > 1e6:
            problems.append(f"{where}: fx, fy, cx, cy are {lens[1][:4]}; expected within 1e6 px")
            lens = None
        elif not (lens[1][0] > 0 and lens[1][1] > 0):
            problems.append(f"{where}: focal lengths fx, fy are {lens[1][:2]}; expected > 0")
            lens = None
        elif any(not 1 <= v <= _MAX_PIXELS for v in lens[2]):
            problems.append(f"{where}: imager size {lens[2]}; expected 1 to {_MAX_PIXELS} px")
            lens = None
    axes = d.get("axes", EQ345)
    R = None
    if axes == EQ345:
        R = EQ345_CAMERA_FROM_SENSOR.copy()
    else:
        problem = (
            real_array_problem(axes, ndim=2, width=3)
            if not isinstance(axes, str)
            else (f'is {axes!r}; expected "{EQ345}" or a 3x3 matrix')
        )
        if problem is None:
            R = np.asarray(axes, float)
            if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-9):
                problem = "is not an orthogonal 3x3 matrix (R_camera_sensor)"
                R = None
        if problem:
            problems.append(f"{where}.axes {problem}")
    kw = {
        "pixel_pitch": problems.number(
            where, d, "pixel_pitch_m", 5.5e-6, low=0, high=1e-3, open_low=True
        ),
        "f_number": problems.number(where, d, "f_number", 2.8, low=0.5, high=64.0),
        "focus_distance": problems.number(
            where, d, "focus_distance_m", 30.0, low=0, high=1e6, open_low=True
        ),
    }
    bandwidth = problems.number(
        where, d, "filter_bandwidth_nm", 10.0, low=0, high=200.0, open_low=True
    )
    tau = _per_band(f"{where}.transmittance", d.get("transmittance", {}), 0.9, problems)
    if lens is None or R is None or None in kw.values() or tau is None or bandwidth is None:
        return None, bandwidth
    try:
        return CameraModel(
            lens[0], lens[1], imagersize=lens[2], R_camera_sensor=R, transmittance=tau, **kw
        ), bandwidth
    except ValueError as e:
        problems.append(f"{where}: {e}")
        return None, bandwidth


def _per_band(where, d, default, problems, *, low=0.0, open_low=True):
    """``{808.0: v, 850.0: v}`` from a table keyed by band ("808", "850"), each in
    (low, 1]; a band left out takes ``default`` (None: required)."""
    if not isinstance(d, dict):
        problems.append(f"{where} is {describe(d)}; expected a table {{808 = .., 850 = ..}}")
        return None
    bands = {_band_key(b): b for b in BANDS_NM}
    problems.unknown(where, d, tuple(bands))
    out = {}
    for key, band in bands.items():
        v = problems.number(where, d, key, default, low=low, high=1.0, open_low=open_low)
        if v is None:
            return None
        out[band] = v
    return dict(sorted(out.items()))


def _imager(d, camera, problems):

    where = "imager"
    problems.unknown(where, d, _IMAGER_KEYS)
    base = ImagerModel()
    kw = {}
    for key, (attr, kind, low, high) in _IMAGER.items():
        v = d.get(key, getattr(base, attr))
        if kind is bool:
            if not isinstance(v, bool):
                problems.append(f"{where}.{key} is {describe(v)}; expected true or false")
                continue
        elif kind is int:
            problem = integer_problem(v, low=low, high=high)
            if problem:
                problems.append(f"{where}.{key} {problem}")
                continue
        else:
            v = problems.number(where, d, key, v, low=low, high=high, open_low=key == "full_well_e")
            if v is None:
                continue
        kw[attr] = v
    full_well = kw.get("full_well")
    gain = d.get("gain_dn_per_e")
    if gain is None and full_well is not None:
        kw["gain"] = 255.0 / full_well  # the full well at the 8-bit frame's top
        if kw["gain"] > 1e3:
            problems.append(
                f"{where}.full_well_e is {full_well!r}: its gain 255 / full_well_e is above "
                "1000 DN/e-; expected a full well of at least 0.255 e-"
            )
    elif gain is not None:
        g = problems.number(where, d, "gain_dn_per_e", None, low=0, high=1e3, open_low=True)
        if g is not None:
            kw["gain"] = g
    q = d.get("qe", base.qe_variant)
    if isinstance(q, str):
        if q not in ("nir", "standard"):
            problems.append(f"{where}.qe is {q!r}; expected 'nir', 'standard' or {{808, 850}}")
        else:
            kw["qe_variant"] = q
    else:
        bands = _per_band(f"{where}.qe", q, None, problems)
        if bands is not None:
            kw["qe_bands"] = tuple(bands.items())
    if camera is None or len(kw) != len(_IMAGER) + 2:
        return None
    w, h = camera.imagersize
    try:
        return ImagerModel(rows=h, cols=w, **kw)
    except ValueError as e:
        problems.append(f"{where}: {e}")
        return None


def _lasers(d, problems):
    where = "laser"
    bands = {_band_key(b): b for b in BANDS_NM}
    problems.unknown(where, d, tuple(bands))
    base = Laser()
    out = {}
    for key, band in bands.items():
        t = problems.table(where, d, key)
        if t is None:
            continue
        w = f"{where}.{key}"
        problems.unknown(w, t, _LASER_KEYS)
        offset = t.get("offset_m", list(base.offset_m))
        problem = real_array_problem(offset, ndim=1)
        if problem is None and len(offset) != 3:
            problem = f"has {len(offset)} values; expected [x, y, z] in metres"
        if problem is None and max(abs(v) for v in offset) > 1.0:
            problem = f"is {offset}; expected a position within 1 m of the lens"
        if problem:
            problems.append(f"{w}.offset_m {problem}")
        kw = {
            "radius_m": problems.number(w, t, "radius_m", base.radius_m, low=0, high=0.1,
                                        open_low=True),
            "divergence_rad": problems.number(w, t, "divergence_rad", base.divergence_rad,
                                              low=0, high=math.pi / 2 - 1e-6, open_low=True),
            "max_power_w": problems.number(w, t, "max_power_w", base.max_power_w, low=0,
                                           high=1e3, open_low=True),
            "min_power_w": problems.number(w, t, "min_power_w", base.min_power_w, low=0,
                                           high=1e3, open_low=True),
        }  # fmt: skip
        if problem or None in kw.values():
            continue
        if kw["min_power_w"] > kw["max_power_w"]:
            problems.append(
                f"{w}: min_power_w {kw['min_power_w']:g} W is above max_power_w "
                f"{kw['max_power_w']:g} W"
            )
            continue
        out[band] = Laser(offset_m=tuple(float(v) for v in offset), **kw)
    return out if len(out) == len(bands) else None


def _matrix(role, v, base, problems, files):
    """The Target Matrix of ``targets.<role>.matrix``: a shipped name, a file or a table."""

    where = f"targets.{role}.matrix"
    if isinstance(v, dict):
        target, p = target_from_dict(role, v, table=where)
        problems.extend(p)
        return _built(target, where, problems)
    if not isinstance(v, str):
        problems.append(
            f"{where} is {describe(v)}; expected a shipped target name, a file or a table"
        )
        return None
    if v in target_names():
        return load_target(v)
    if not v.endswith(".toml"):
        problems.append(
            f"{where} is {v!r}; expected a shipped target ({', '.join(target_names())}) or a "
            "Target Matrix .toml file"
        )
        return None
    path = _path(base, v)
    data, digest = _read_toml(path, where, problems)
    if data is None:
        return None
    files[f"{role} matrix"] = (str(path), digest)
    if len(data) == 1 and isinstance(next(iter(data.values())), dict):  # one [name] table
        name, data = next(iter(data.items()))
        data = {"name": name} | data
    target, p = target_from_dict(path.stem, data, table=f"{where} ({path})")
    problems.extend(p)
    return _built(target, f"{where} ({path})", problems)


def _built(target, where, problems):
    """``target`` if its cubes can be built (the renderer makes each reflector a cube of
    its clear aperture: at most 1 m), else None with a problem."""
    if target is not None and target.reflector_diameter > MAX_REFLECTOR_DIAMETER_M:
        problems.append(
            f"{where}.reflector_diameter is {target.reflector_diameter!r} m; expected at most "
            f"{MAX_REFLECTOR_DIAMETER_M:g} m (a corner cube's clear aperture)"
        )
        return None
    return target


def _targets(d, base, problems, files):

    out = {}
    problems.unknown("targets", d, ("srt", "lrt"))
    for role in ("srt", "lrt"):
        t = problems.table("targets", d, role)
        if t is None:
            continue
        where = f"targets.{role}"
        problems.unknown(where, t, _TARGET_KEYS)
        if "matrix" not in t:
            problems.append(f"{where}: missing key 'matrix'")
            continue
        target = _matrix(role, t["matrix"], base, problems, files)
        lens = t.get("lens", True)
        if not isinstance(lens, bool):
            problems.append(f"{where}.lens is {describe(lens)}; expected true or false")
            continue
        design = None
        if "divergence_rad" in t:
            div = t["divergence_rad"]
            scalar = real_problem(div) is None
            problem = None if scalar else real_array_problem(div, ndim=1)
            values = [div] if scalar else (div if problem is None else [])
            if problem is None and not all(1e-5 <= v <= 0.5 for v in values):
                problem = f"is {div}; expected half-angles from 1e-5 to 0.5 rad"
            if problem is None and target is not None and not scalar:
                if len(div) != target.n_reflectors:
                    problem = (
                        f"has {len(div)} values; the target has {target.n_reflectors} reflectors"
                    )
            if problem is None and not lens:
                problem = "is given with lens = false; remove one"
            if problem:
                problems.append(f"{where}.divergence_rad {problem}")
                continue
            design = {"divergence_rad": float(div) if scalar else [float(v) for v in div]}
        elif lens and target is not None:
            design = target_design(target.name)  # None: a target with no shipped design
        filt = None
        if "filter" in t:
            filt = _per_band(f"{where}.filter", t["filter"], None, problems, low=0.0,
                             open_low=False)  # fmt: skip
            if filt is None:
                continue
        margin = problems.number(where, t, "plate_margin_m", 0.02, low=0.0, high=2.0)
        if target is not None and margin is not None:
            out[role] = TargetOptics(target, design, filt, margin)
    return out if len(out) == 2 else None


def _flight(d, base, camera, targets, problems, files, name="sensor"):
    """The flight software's ILOAD and where it came from."""

    where = "flight"
    problems.unknown(where, d, ("iload", "oct"))
    spec = d.get("iload", "default")
    if "oct" in d and spec != "generate":
        problems.append(f'{where}.oct: only with iload = "generate" (the table it takes)')
    try:
        if isinstance(spec, dict):
            return Iload.from_dict(spec, where=f"{where}.iload"), "inline"
        if not isinstance(spec, str):
            problems.append(
                f'{where}.iload is {describe(spec)}; expected "default", "generate", a file '
                "or a table"
            )
            return None, None
        if spec == "default":
            return default_iload(), "the shipped default"
        if spec == "generate":
            oct_il = default_iload()
            origin = "generated from this description with the shipped default's OCT"
            if "oct" in d:
                if not isinstance(d["oct"], str):
                    problems.append(
                        f"{where}.oct is {describe(d['oct'])}; expected an ILOAD file path"
                    )
                    return None, None
                oct_il, digest = _read_iload(_path(base, d["oct"]), f"{where}.oct", problems)
                if oct_il is None:
                    return None, None
                files["oct"] = (str(_path(base, d["oct"])), digest)
                origin = f"generated from this description with the OCT of {d['oct']}"
            if camera is None or targets is None:
                return None, None
            il = _generate_iload(camera, targets, oct_il.oct, problems, name)
            return il, origin
        path = _path(base, spec)
        il, digest = _read_iload(path, f"{where}.iload", problems)
        if il is not None:
            files["iload"] = (str(path), digest)
        return il, f"file {spec}"
    except IloadError as e:
        problems.extend(f"{where}.iload: {p}" for p in e.problems)
        return None, None


def _read_iload(path, where, problems):
    """An ILOAD file (TOML, or the binary image by its magic) and its SHA-256."""

    if not isinstance(path, Path | str):
        problems.append(f"{where} is {describe(path)}; expected a file path")
        return None, None
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        problems.append(f"{where}: cannot read {path}: {e.strerror}")
        return None, None
    digest = hashlib.sha256(data).hexdigest()
    try:
        if data[:4] == b"AVIL":
            return Iload.from_bytes(data), digest
        return Iload.from_toml(Path(path)), digest
    except IloadError as e:
        problems.extend(f"{where} ({path}): {p}" for p in e.problems)
        return None, None


def _generate_iload(camera, targets, oct_, problems, name):
    """The ILOAD of a description: its Target Matrices, the imager calibration of its lens
    (eqs 3-5: the focal length, the centre, eq 4's radial correction fitted to the lens),
    its frame size, the ROI margin for its focal length, and the given OCT."""

    if not np.allclose(camera.R_camera_sensor, EQ345_CAMERA_FROM_SENSOR):
        problems.append(
            'flight.iload = "generate": eqs 3-5 fix the imager axes to axes = "eq345"; give '
            "an ILOAD file for other axes"
        )
        return None
    fl, cx, cy = camera.fl, float(camera.intrinsics[2]), float(camera.intrinsics[3])
    fy = float(camera.intrinsics[1])
    if abs(fy - fl) > 1e-4 * fl:
        problems.append(
            f'flight.iload = "generate": the lens has fx {fl:g} and fy {fy:g} px; eqs 3-5 '
            "have one focal length: give an ILOAD file"
        )
        return None
    if camera.lensmodel == "LENSMODEL_PINHOLE":
        correction = IdentityCorrection()
    else:
        try:
            (k1, k2, k3), residual = camera.fit_radial_correction()
        except ValueError as e:
            problems.append(f'flight.iload = "generate": eq 4 cannot follow the lens: {e}')
            return None
        if residual > MAX_CORRECTION_RESIDUAL_PX:
            problems.append(
                f'flight.iload = "generate": eq 4\'s radial polynomial follows the lens to '
                f"{residual:.3g} px at worst; expected within {MAX_CORRECTION_RESIDUAL_PX:g} px "
                "(a lens eq 4 cannot correct): give an ILOAD file with your correction"
            )
            return None
        correction = RadialCorrection(k1, k2, k3, scale=fl)
    w, h = camera.imagersize
    base = Iload.__dataclass_fields__
    return Iload(
        name=f"{name} (generated)",
        srt=targets["srt"].target,
        lrt=targets["lrt"].target,
        oct=oct_,
        imager=ImagerCalibration(fl=fl, x0=cx, y0=cy, correction=correction),
        rows=h,
        cols=w,
        roi_margin_px=roi_margin_px(fl, base["tbav_rad_s"].default, 0.1),
    )


def sensor_from_dict(data, *, where="sensor description", base=None, files=None):
    """A SensorDescription from the parsed TOML of a description (``base``: the folder its
    paths are relative to). Raises SensorDescriptionError listing every problem."""
    problems = _Problems()
    files = dict(files or {})
    if not isinstance(data, dict):
        raise SensorDescriptionError(
            where, [f"the description is {describe(data)}; expected a table"]
        )
    problems.unknown("top level", data, _TOP_KEYS)
    name = data.get("name", "unnamed")
    text = data.get("description", "")
    for k, v in (("name", name), ("description", text)):
        if not isinstance(v, str):
            problems.append(f"{k} is {describe(v)}; expected a string")
    cam_d = problems.table("top level", data, "camera")
    camera, bandwidth = (None, None) if cam_d is None else _camera(cam_d, base, problems, files)
    im_d = problems.table("top level", data, "imager", required=False)
    imager = _imager({} if im_d is None else im_d, camera, problems)
    las_d = problems.table("top level", data, "laser")
    lasers = None if las_d is None else _lasers(las_d, problems)
    tar_d = problems.table("top level", data, "targets")
    targets = None if tar_d is None else _targets(tar_d, base, problems, files)
    fl_d = problems.table("top level", data, "flight", required=False)
    iload, origin = _flight(
        {} if fl_d is None else fl_d, base, camera, targets, problems, files, str(name)
    )
    if iload is not None and camera is not None:
        w, h = camera.imagersize
        if (iload.cols, iload.rows) != (w, h):
            problems.append(
                f"flight.iload: the ILOAD's frame is {iload.cols}x{iload.rows}; the camera's is "
                f"{w}x{h}"
            )
    if problems:
        raise SensorDescriptionError(where, problems)
    return SensorDescription(
        name=name,
        description=text,
        camera=camera,
        imager=imager,
        lasers=lasers,
        filter_bandwidth_nm=bandwidth,
        iload=iload,
        targets=targets,
        files=files,
        iload_origin=origin,
    )


def load_sensor(path):
    """Read a sensor description: a TOML file, or the name of a shipped one ("oe",
    "dart"). Raises SensorDescriptionError naming the file and every problem."""
    if isinstance(path, str) and path in SHIPPED_SENSORS:
        return shipped_sensor(path)
    path = Path(path)
    problems = []
    data, digest = _read_toml(path, "sensor description", problems)
    if data is None:
        raise SensorDescriptionError(path, problems)
    return sensor_from_dict(
        data, where=str(path), base=path.parent, files={"description": (str(path), digest)}
    )


def shipped_sensor(name="oe"):
    """A description shipped with avgsim: "oe" (the default, the Orbital Express-like
    sensor every command simulates without ``--sensor``) or "dart" (the second example)."""
    if name not in SHIPPED_SENSORS:
        raise ValueError(
            f"shipped_sensor(): no sensor {name!r}; shipped: {', '.join(SHIPPED_SENSORS)}"
        )
    return _shipped(name)


def shipped_text(name="oe"):
    """The shipped description's file text (what ``avgsim sensor show`` prints)."""
    return resources.files("avgsim.sim").joinpath(f"data/{SHIPPED_SENSORS[name]}").read_text()


_SHIPPED = {}


def _shipped(name):
    if name not in _SHIPPED:
        folder = resources.files("avgsim.sim").joinpath("data")
        with resources.as_file(folder) as base:
            path = Path(base) / SHIPPED_SENSORS[name]
            desc = load_sensor(path)
        files = {"description": (f"shipped:{name}", desc.files["description"][1])}
        files |= {k: (f"shipped:{Path(p).name}", d) for k, (p, d) in desc.files.items()
                  if k != "description"}  # fmt: skip
        _SHIPPED[name] = desc.replace(files=files)
    return _SHIPPED[name]


def default_sensor():
    """The default sensor description (``shipped_sensor("oe")``)."""
    return shipped_sensor("oe")


def iload_sensor(iload):
    """The sensor an ILOAD alone implies, for callers that give an ILOAD and no description:
    its Target Matrices built with their shipped designs, the pinhole of its imager
    calibration (``source.iload_camera``), the default imager of its frame and the default
    lasers. The shipped default ILOAD gives the default description."""

    default = default_sensor()
    if iload == default.iload:
        return default
    targets = {
        role: TargetOptics(getattr(iload, role), target_design(getattr(iload, role).name))
        for role in ("srt", "lrt")
    }
    return SensorDescription(
        name=f"{iload.name} (its ILOAD's sensor)",
        description="",
        camera=iload_camera(iload),
        imager=ImagerModel(rows=iload.rows, cols=iload.cols),
        lasers=dict.fromkeys(BANDS_NM, Laser()),
        filter_bandwidth_nm=default.filter_bandwidth_nm,
        iload=iload,
        targets=targets,
        iload_origin="the ILOAD given",
    )


def settings_sensor(settings):
    """The description a sweep task simulates: its settings' ``to_dict()``, or the default."""
    if settings is None:
        return default_sensor()
    return sensor_from_dict(copy.deepcopy(settings), where="sweep settings: sensor")


def iload_camera(iload):
    """The camera model an ILOAD's imager calibration describes: the pinhole of its focal
    length and centre over its frame. An imager with a rotation or a distortion correction
    was calibrated from a real lens, whose model must be given instead (ValueError)."""

    im = iload.imager
    if im.theta != 0.0 or not isinstance(im.correction, IdentityCorrection):
        raise ValueError(
            "iload_camera(): the ILOAD's imager has a rotation or a distortion correction; "
            "pass the camera model it was calibrated from"
        )
    return CameraModel.pinhole(im.fl, cx=im.x0, cy=im.y0, imagersize=(iload.cols, iload.rows))


def iload_geometry(iload, cube, *, plate="black", extra=None):
    """``targets_geometry`` of an ILOAD's SRT and LRT, built with their shipped designs and
    the shipped filter glass."""
    from avgsim.sim.description import TargetOptics

    targets = {
        role: TargetOptics(t, target_design(t.name))
        for role, t in (("srt", iload.srt), ("lrt", iload.lrt))
    }
    return targets_geometry(targets, cube, plate=plate, extra=extra)


def targets_geometry(targets, cube, *, plate="black", extra=None):
    """``geometry(band) -> MeshSpecs`` of targets as built (``{"srt": TargetOptics, "lrt":
    ...}``; both Target Matrices share the target frame, which is the world): each
    reflector the template ``cube`` at its target's aperture, with its target's lens and
    window filter at the band, plus ``extra(band)`` (spacecraft panels, struts, the Earth)
    if given."""

    def geometry(band):
        specs = []
        for role in ("srt", "lrt"):
            t = targets[role]
            c = dataclasses.replace(
                cube, band_nm=float(band), window_transmittance=t.window_transmittance(band)
            )
            meshes = target_meshes(
                t.target,
                c,
                np.eye(3),
                np.zeros(3),
                plate=plate,
                margin=t.plate_margin_m,
                design=t.design,
            )
            for m in meshes:
                m.name = f"{role}_{m.name}"
            specs += meshes
        return specs + (list(extra(band)) if extra is not None else [])

    return geometry

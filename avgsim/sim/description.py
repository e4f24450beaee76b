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
  emitting radius, divergence (half-angle), power limits (``max_power_w``: the peak power of
  a pulsed illuminator) and the exposure it can light (``max_gate_s``, the longest gate,
  and ``max_duty``, the share of the imaging period it may emit: both exposures of a pair
  must fit). An ILOAD whose OCT asks for more power or a longer exposure than the lasers
  allow is refused.
- ``[flight]``: ``iload = "default" | "generate" | "FILE"`` (TOML or binary) or an inline
  ILOAD table; with "generate", ``oct = "FILE"``, an ILOAD whose table it takes.
- ``[targets.srt]``, ``[targets.lrt]``: ``matrix`` (a shipped Target Matrix name, a TOML
  file or an inline table), ``lens``, ``divergence_rad`` and ``filter``: the optics the
  reflectors are built with; ``plate_margin_m``, how far the black mounting plate reaches
  beyond the cubes.

Shipped descriptions (``SHIPPED_SENSORS``): "oe" (the default: pulsed, gated lasers of 40 W
peak and a 10 ms gate behind a 4 nm band), "oe-cw" (the continuous-wave design it
replaced: 2 W, 50 ms, 10 nm, on the same targets) and "dart" (docs/sensor.md).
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
from avgsim.optics.camera import EQ345_CAMERA_FROM_SENSOR, FILTER_BANDWIDTH_NM, CameraModel
from avgsim.optics.imager import ImagerModel
from avgsim.optics.spectra import filter_transmittance
from avgsim.pipeline import frames as _frames
from avgsim.pipeline.azel import (
    GridCorrection,
    IdentityCorrection,
    ImagerCalibration,
    RadialCorrection,
)
from avgsim.pipeline.iload import Iload, IloadError, default_iload, roi_margin_px, target_from_dict
from avgsim.pipeline.sensor import PERIOD as _PERIOD
from avgsim.pipeline.sensor import Mode as _Mode
from avgsim.pipeline.targets import load_target, target_names
from avgsim.scenes.cornercube import Laser
from avgsim.scenes.target import PLATE_MARGIN_M, target_design, target_meshes
from avgsim.validation import (
    REQUIRED,
    Field,
    ProblemsError,
    Replaceable,
    check_input_file,
    dataclass_default,
    describe,
    integer_problem,
    read_input_file,
    read_table,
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
    "lens_correction",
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
SHIPPED_SENSORS = {"oe": "sensor_oe.toml", "oe-cw": "sensor_oe_cw.toml", "dart": "sensor_dart.toml"}

#: The mapping of seed 002's eqs 3-5 (optics.camera.EQ345_CAMERA_FROM_SENSOR).
EQ345 = "eq345"


class SensorDescriptionError(ProblemsError):
    """A sensor description with problems; ``problems`` lists each.

    Parameters
    ----------
    where : str or path-like
        What was read (the description's file), the start of the message.
    problems : iterable of str
        One line per problem, each naming its key (``camera.f_number is ...``).
    """

    what = "sensor description"


@dataclass(frozen=True, eq=False)
class TargetOptics:
    """A target as built: its Target Matrix, its reflectors' optics and its mounting plate.

    Parameters
    ----------
    target : Target
        Its Target Matrix (avgsim.pipeline.targets.Target; target frame, m).
    design : dict or None
        The reflectors' negative lens, ``{"divergence_rad": float or (n,) list}`` (rad, as
        scenes.target_design gives); None for lens-less cubes.
    filter : dict or None
        The window's transmittance per band, ``{808.0: t, 850.0: t}`` (nm: fraction in
        [0, 1]); None for the shipped long-pass glass (optics.filter_transmittance).
    plate_margin_m : float or dict
        How far the mounting plate extends beyond the cubes, m: one value for every side,
        or ``{"sides": m, "top": m, "bottom": m}`` (scenes.target.plate_extent;
        scenes.target_meshes' ``margin``; default ``scenes.target.PLATE_MARGIN_M``).
    """

    target: object  # avgsim.pipeline.targets.Target
    design: dict | None = None
    filter: dict | None = None
    plate_margin_m: float | dict = PLATE_MARGIN_M  # the plate beyond the cubes (or per side)

    def window_transmittance(self, band):
        """The window's transmittance at a band.

        Parameters
        ----------
        band : float
            The band, nm (808 or 850).

        Returns
        -------
        float
            The fraction transmitted, in [0, 1]: ``filter``'s, or the shipped glass's.
        """
        if self.filter is None:
            return float(filter_transmittance(band))
        return float(self.filter[float(band)])


@dataclass(frozen=True, eq=False)
class SensorDescription(Replaceable):
    """A validated sensor description (load_sensor, shipped_sensor, sensor_from_dict).

    Parameters
    ----------
    name : str
        The description's name.
    description : str
        What it describes, free text.
    camera : CameraModel
        The lens and optics (avgsim.optics.CameraModel: intrinsics in pixels, pixel pitch
        in m, the imager-to-sensor rotation).
    imager : ImagerModel
        The imager (avgsim.optics.ImagerModel), of the camera's size.
    lasers : dict of float to Laser
        ``{850.0: Laser, 808.0: Laser}``: each band's illuminator (band in nm).
    filter_bandwidth_nm : float
        The band-pass per band, nm: how much sunlight it admits.
    iload : Iload
        The flight software's ILOAD (avgsim.pipeline.Iload).
    targets : dict of str to TargetOptics
        ``{"srt": TargetOptics, "lrt": TargetOptics}``: the targets as built.
    files : dict of str to (str, str)
        ``{what: (path, sha256)}`` of every file it was read from.
    iload_origin : str
        Where the ILOAD came from (``"inline"``, ``"the shipped default"``, ``"file X"``).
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

    def geometry(self, cube, *, plate="black", extra=None):
        """The two targets as built, as the renderer draws them per band.

        Parameters
        ----------
        cube : CornerCube
            The reflectors' template (``targets_geometry`` sets its aperture, band and
            window).
        plate : str
            The mounting plates' material (scenes.MATERIALS).
        extra : callable, optional
            ``extra(band) -> list of MeshSpec``: more of the scene (spacecraft, the Earth).

        Returns
        -------
        callable
            ``geometry(band) -> list of MeshSpec`` (target frame, m; band in nm):
            ``targets_geometry``.
        """
        return targets_geometry(self.targets, cube, plate=plate, extra=extra)

    # -- self-contained form ------------------------------------------------------------------

    def to_dict(self):
        """The description as plain data with everything inline.

        Returns
        -------
        dict
            The tables of a description file, the lens model, Target Matrices and ILOAD
            inline (units as the keys name them): ``sensor_from_dict`` reads it back to an
            equal description.
        """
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
            "diffraction": bool(cam.diffraction),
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
                "max_gate_s": float(laser.max_gate_s),
                "max_duty": float(laser.max_duty),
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
            m = t.plate_margin_m
            entry["plate_margin_m"] = (
                {k: float(v) for k, v in m.items()} if isinstance(m, dict) else float(m)
            )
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
        """The self-contained description as TOML.

        Parameters
        ----------
        header : iterable of str, optional
            Lines of the leading comment.

        Returns
        -------
        str
            ``to_dict`` as TOML, led by the ``header`` comment lines and the files it was
            read from with their SHA-256.
        """
        lines = [f"# {line}" for line in (header or [])]
        for what, (path, digest) in self.files.items():
            lines.append(f"# {what}: {path} (sha256 {digest})")
        text = "\n".join(lines) + ("\n\n" if lines else "")
        return text + toml_document(self.to_dict())

    def provenance(self):
        """One line on what this description is and the files it came from.

        Returns
        -------
        str
            ``"Sensor: <name> (<lens> <w>x<h>, FL <px> px; targets ...; ILOAD ...)"``, then
            ``"; read from ..."`` with each file and the start of its SHA-256 (for a
            summary).
        """
        files = "; ".join(f"{w} {p} (sha256 {d[:12]})" for w, (p, d) in self.files.items())
        lens = self.camera.lensmodel.removeprefix("LENSMODEL_")
        w, h = self.camera.imagersize
        return (
            f"Sensor: {self.name} ({lens} {w}x{h}, FL {self.camera.fl:.1f} px; targets "
            f"{self.targets['srt'].target.name} and {self.targets['lrt'].target.name}; ILOAD "
            f"{self.iload.name!r}, {self.iload_origin})" + (f"; read from {files}" if files else "")
        )

    def write(self, out, header=None):
        """Write ``sensor.toml`` (``to_toml``) into a folder.

        Parameters
        ----------
        out : str or path-like
            The folder (a run's).
        header : iterable of str, optional
            Lines of the leading comment.
        """
        self.write_to(Path(out) / "sensor.toml", header)

    def write_to(self, path, header=None):
        """Write the self-contained description (``to_toml``) to a file, atomically.

        Parameters
        ----------
        path : str or path-like
            The file written.
        header : iterable of str, optional
            Lines of the leading comment.
        """

        write_text(path, self.to_toml(header))


def _band_key(band):
    return f"{float(band):g}"


# -- the schema ---------------------------------------------------------------------------------

# Each table's scalar keys (avgsim.validation.Field; read with read_table, which names an
# unknown key with the known ones) and the keys its code reads itself (``*_OTHERS``).
# Defaults are the models' own (CameraModel, ImagerModel, Laser, scenes.target).

_TOP = {
    "name": Field(str, "unnamed"),
    "description": Field(str, ""),
    "camera": Field(dict),
    "imager": Field(dict, None),
    "laser": Field(dict),
    "flight": Field(dict, None),
    "targets": Field(dict),
}
_POSITIVE = {"low": 0.0, "low_open": True}
_CAMERA = {
    "pixel_pitch_m": Field(
        float, dataclass_default(CameraModel, "pixel_pitch"), high=1e-3, unit="m", **_POSITIVE
    ),
    "f_number": Field(float, dataclass_default(CameraModel, "f_number"), low=0.5, high=64.0),
    "focus_distance_m": Field(
        float, dataclass_default(CameraModel, "focus_distance"), high=1e6, unit="m", **_POSITIVE
    ),
    "filter_bandwidth_nm": Field(float, FILTER_BANDWIDTH_NM, high=200.0, unit="nm", **_POSITIVE),
    "diffraction": Field(bool, dataclass_default(CameraModel, "diffraction")),
}
_CAMERA_OTHERS = (
    "pinhole", "cameramodel", "lensmodel", "intrinsics", "imagersize", "axes", "transmittance",
)  # fmt: skip
_PINHOLE = {
    "fl_px": Field(float, high=1e6, unit="px", **_POSITIVE),
    "cx_px": Field(float, low=-1e6, high=1e6, unit="px"),
    "cy_px": Field(float, low=-1e6, high=1e6, unit="px"),
}
# [imager] key -> (ImagerModel attribute, Field); "qe" apart, and "gain_dn_per_e", whose
# default (None) is the gain that puts the full well at 255 DN
_IMAGER = {
    key: (attr, Field(kind, dataclass_default(ImagerModel, attr), **bounds))
    for key, attr, kind, bounds in (
        ("full_well_e", "full_well", float, _POSITIVE),
        ("read_noise_e", "read_noise", float, {"low": 0.0}),
        ("dark_current_e_per_s", "dark_current", float, {"low": 0.0}),
        ("offset_dn", "offset", float, {"low": 0.0, "high": 255.0}),
        ("prnu", "prnu", float, {"low": 0.0, "high": 1.0}),
        ("dsnu_e", "dsnu", float, {"low": 0.0}),
        ("hot_pixel_fraction", "hot_pixel_fraction", float, {"low": 0.0, "high": 1.0}),
        ("hot_pixel_current_e_per_s", "hot_pixel_current", float, {"low": 0.0}),
        ("blooming", "blooming", bool, {}),
        ("psf", "psf", bool, {}),
        ("pattern_seed", "pattern_seed", int, {"low": 0, "high": 2**31 - 1}),
    )
}
_IMAGER_SCHEMA = {key: spec for key, (_, spec) in _IMAGER.items()} | {
    "gain_dn_per_e": Field(float, None, high=1e3, optional=True, unit="DN/e-", **_POSITIVE),
}
_LASER = {
    "radius_m": Field(float, dataclass_default(Laser, "radius_m"), high=0.1, **_POSITIVE),
    "divergence_rad": Field(
        float, dataclass_default(Laser, "divergence_rad"), high=math.pi / 2 - 1e-6, **_POSITIVE
    ),
    "max_power_w": Field(float, dataclass_default(Laser, "max_power_w"), high=1e3, **_POSITIVE),
    "min_power_w": Field(float, dataclass_default(Laser, "min_power_w"), high=1e3, **_POSITIVE),
    "max_gate_s": Field(
        float, dataclass_default(Laser, "max_gate_s"), high=1.0, unit="s", **_POSITIVE
    ),
    "max_duty": Field(float, dataclass_default(Laser, "max_duty"), high=1.0, **_POSITIVE),
}
_TARGET = {
    "lens": Field(bool, True),
    "plate_margin_m": Field(float, PLATE_MARGIN_M, low=0.0, high=2.0, unit="m"),
}
_TARGET_OTHERS = ("matrix", "divergence_rad", "filter")
#: ``plate_margin_m`` per side (``scenes.target.plate_extent``): top toward the target
#: frame's -Z (up), bottom toward +Z, sides along +-Y
_PLATE_SIDES = {
    side: Field(float, PLATE_MARGIN_M, low=0.0, high=2.0, unit="m")
    for side in ("sides", "top", "bottom")
}
#: The largest imager side, pixels: that of the frames the flight software reads.
_MAX_PIXELS = _frames.MAX_SIDE
#: The largest corner-cube aperture a target may be built with, metres.
MAX_REFLECTOR_DIAMETER_M = 1.0
#: How closely a generated ILOAD's eq 4 must follow the lens, pixels (at worst over the
#: imager): a tenth of the 0.1 px Az/El residual a lens calibration is held to. Where eq 4's
#: radial polynomial does not, the ILOAD flies a grid correction (GridCorrection).
MAX_CORRECTION_RESIDUAL_PX = 0.01
#: What a generated grid correction is fitted to, pixels at worst over the imager: the grid
#: is refined (cells doubled from GRID_CELLS[0]) until it follows the lens this closely.
GRID_TOLERANCE_PX = 0.001
GRID_CELLS = (4, 8, 16, 32, 64, 128)


def _tables(keys):
    """A schema of required tables (``[laser.850]``, ``[targets.srt]``)."""
    return {key: Field(dict) for key in keys}


def _read_toml(path, what, problems):
    """The parsed TOML file ``path`` and its SHA-256, or (None, None) with a problem."""
    try:
        data = read_input_file(path)
    except FileNotFoundError:
        problems.append(f"{what}: {path} does not exist")
        return None, None
    except IsADirectoryError:
        problems.append(f"{what}: {path} is a folder; expected a file")
        return None, None
    except (OSError, ValueError) as e:
        problems.append(f"{what}: cannot read {path}: {getattr(e, 'strerror', None) or e}")
        return None, None
    digest = hashlib.sha256(data).hexdigest()
    try:
        return tomllib.loads(data.decode("utf-8")), digest
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, ValueError) as e:
        problems.append(f"{what}: {path} is not TOML: {e}")
        return None, digest
    except RecursionError:
        problems.append(f"{what}: {path} is not TOML we read: nested too deeply")
        return None, digest


def _hash(path):
    return hashlib.sha256(read_input_file(path)).hexdigest()


def _path(base, text):
    try:
        p = Path(text).expanduser()
    except RuntimeError:  # ~user with no such user: the path as written (then not found)
        p = Path(text)
    return p if p.is_absolute() or base is None else Path(base) / p


def _camera(d, base, problems, files):

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import mrcal

    where = "camera"
    kw = read_table(_CAMERA, d, problems, where, others=_CAMERA_OTHERS)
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
            try:
                check_input_file(path)
            except FileNotFoundError:
                problems.append(f"{where}.cameramodel: {path} does not exist")
            except (OSError, ValueError) as e:
                problems.append(
                    f"{where}.cameramodel: cannot read {path}: {getattr(e, 'strerror', None) or e}"
                )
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
            ph = read_table(_PINHOLE, d["pinhole"], problems, f"{where}.pinhole")
            if ph is not None and len(ph) == len(_PINHOLE) and size is not None:
                fl, cx, cy = ph["fl_px"], ph["cx_px"], ph["cy_px"]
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
    bandwidth = kw.pop("filter_bandwidth_nm", None)
    tau = _per_band(
        f"{where}.transmittance", d.get("transmittance", {}), problems,
        defaults=dataclass_default(CameraModel, "transmittance"),
    )  # fmt: skip
    if lens is None or R is None or len(kw) != len(_CAMERA) - 1 or tau is None:
        return None, bandwidth
    kw = {
        "pixel_pitch": kw["pixel_pitch_m"],
        "f_number": kw["f_number"],
        "focus_distance": kw["focus_distance_m"],
        "diffraction": kw["diffraction"],
    }
    try:
        return CameraModel(
            lens[0], lens[1], imagersize=lens[2], R_camera_sensor=R, transmittance=tau, **kw
        ), bandwidth
    except ValueError as e:
        problems.append(f"{where}: {e}")
        return None, bandwidth


def _per_band(where, d, problems, *, low=0.0, low_open=True, defaults=None):
    """``{808.0: v, 850.0: v}`` from a table keyed by band ("808", "850"), each in
    (low, 1] ([low, 1] unless ``low_open``); a band left out takes ``defaults[band]``, or is
    missing without ``defaults``."""
    schema = {
        _band_key(b): Field(
            float, REQUIRED if defaults is None else defaults[b], low=low, low_open=low_open,
            high=1.0,
        )
        for b in BANDS_NM
    }  # fmt: skip
    values = read_table(schema, d, problems, where)
    if values is None or len(values) != len(schema):
        return None
    return dict(sorted((float(key), v) for key, v in values.items()))


def _imager(d, camera, problems):

    where = "imager"
    values = read_table(_IMAGER_SCHEMA, d, problems, where, others=("qe",))
    kw = {attr: values[key] for key, (attr, _) in _IMAGER.items() if key in values}
    full_well = kw.get("full_well")
    gain = values.get("gain_dn_per_e")  # None: from the full well (not in values: refused)
    if gain is not None:
        kw["gain"] = gain
    elif "gain_dn_per_e" in values and full_well is not None:
        kw["gain"] = 255.0 / full_well  # the full well at the 8-bit frame's top
        if kw["gain"] > 1e3:
            problems.append(
                f"{where}.full_well_e is {full_well!r}: its gain 255 / full_well_e is above "
                "1000 DN/e-; expected a full well of at least 0.255 e-"
            )
    q = d.get("qe", dataclass_default(ImagerModel, "qe_variant"))
    if isinstance(q, str):
        if q not in ("nir", "standard"):
            problems.append(f"{where}.qe is {q!r}; expected 'nir', 'standard' or {{808, 850}}")
        else:
            kw["qe_variant"] = q
    else:
        bands = _per_band(f"{where}.qe", q, problems)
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
    tables = read_table(_tables(bands), d, problems, where)
    out = {}
    for key, t in tables.items():
        w = f"{where}.{key}"
        kw = read_table(_LASER, t, problems, w, others=("offset_m",))
        offset = t.get("offset_m", list(dataclass_default(Laser, "offset_m")))
        problem = real_array_problem(offset, ndim=1)
        if problem is None and len(offset) != 3:
            problem = f"has {len(offset)} values; expected [x, y, z] in metres"
        if problem is None and max(abs(v) for v in offset) > 1.0:
            problem = f"is {offset}; expected a position within 1 m of the lens"
        if problem:
            problems.append(f"{w}.offset_m {problem}")
        if problem or len(kw) != len(_LASER):
            continue
        if kw["min_power_w"] > kw["max_power_w"]:
            problems.append(
                f"{w}: min_power_w {kw['min_power_w']:g} W is above max_power_w "
                f"{kw['max_power_w']:g} W"
            )
            continue
        gate_problem = _gate_problem(kw["max_gate_s"], kw["max_duty"])
        if gate_problem:
            problems.append(f"{w}: {gate_problem}")
            continue
        out[bands[key]] = Laser(offset_m=tuple(float(v) for v in offset), **kw)
    return out if len(out) == len(bands) else None


def _gate_problem(gate_s, duty):
    """Why a laser's longest gate does not fit the imaging period, or None. Track images a
    pair every ``PERIOD[TRACK]`` (0.1 s): the two exposures must fit in it, and each laser,
    lit once a period, for at most ``duty`` of it."""
    period = _PERIOD[_Mode.TRACK]
    if 2.0 * gate_s > period:
        return (
            f"max_gate_s {gate_s:g} s: the pair's two exposures need {2 * gate_s:g} s; Track "
            f"images a pair every {period:g} s (at most {period / 2:g} s each)"
        )
    if gate_s > duty * period * (1 + 1e-12):
        return (
            f"max_gate_s {gate_s:g} s is {gate_s / period:.3g} of the {period:g} s imaging "
            f"period; max_duty allows {duty:g} ({duty * period:g} s)"
        )
    return None


def _oct_limit_problems(iload, lasers):
    """What an ILOAD's OCT commands beyond its lasers (power above the peak, an exposure
    longer than the gate), sampled on a dense grid over the table's ranges."""
    oct_ = iload.oct
    r = np.geomspace(float(oct_.range_m[0]), float(oct_.range_m[-1]), 256)
    r = np.union1d(r, np.asarray(oct_.range_m, float))
    fg, bg = lasers[850.0], lasers[808.0]
    gate = min(fg.max_gate_s, bg.max_gate_s)
    out = []
    for column, limit, what in (
        ("exposure_s", gate, "the lasers' max_gate_s"),
        ("fg_power_w", fg.max_power_w, "laser.850's max_power_w"),
        ("bg_power_w", bg.max_power_w, "laser.808's max_power_w"),
    ):
        values = np.array([getattr(iload.settings(float(x)), column) for x in r])
        worst = int(np.argmax(values))
        if values[worst] > limit * (1 + 1e-6):
            out.append(
                f"flight.iload: the OCT's {column} reaches {values[worst]:.4g} at "
                f"{r[worst]:.4g} m, above {what} ({limit:g})"
            )
    return out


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
    for role, t in read_table(_tables(("srt", "lrt")), d, problems, "targets").items():
        where = f"targets.{role}"
        margin = t.get("plate_margin_m")
        if isinstance(margin, dict):  # per side
            t = {k: v for k, v in t.items() if k != "plate_margin_m"}
            margin = read_table(_PLATE_SIDES, margin, problems, f"{where}.plate_margin_m")
        values = read_table(_TARGET, t, problems, where, others=_TARGET_OTHERS)
        if isinstance(margin, dict):
            values["plate_margin_m"] = margin
        if "matrix" not in t:
            problems.append(
                f"{where}.matrix is missing; expected a shipped target name, a file or a table"
            )
            continue
        target = _matrix(role, t["matrix"], base, problems, files)
        if "lens" not in values:
            continue
        lens = values["lens"]
        design = None
        if "divergence_rad" in t:
            div = t["divergence_rad"]
            scalar = real_problem(div) is None
            problem = None if scalar else real_array_problem(div, ndim=1)
            angles = [div] if scalar else (div if problem is None else [])
            if problem is None and not all(1e-5 <= v <= 0.5 for v in angles):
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
            filt = _per_band(f"{where}.filter", t["filter"], problems, low_open=False)
            if filt is None:
                continue
        if target is not None and "plate_margin_m" in values:
            out[role] = TargetOptics(target, design, filt, values["plate_margin_m"])
    return out if len(out) == 2 else None


def _flight(d, base, camera, targets, problems, files, name="sensor"):
    """The flight software's ILOAD and where it came from."""

    where = "flight"
    read_table({}, d, problems, where, others=("iload", "oct"))  # both structured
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
        data = read_input_file(path)
    except (OSError, ValueError) as e:
        problems.append(f"{where}: cannot read {path}: {getattr(e, 'strerror', None) or e}")
        return None, None
    digest = hashlib.sha256(data).hexdigest()
    try:
        if data[:4] == b"AVIL":
            return Iload.from_bytes(data), digest
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as e:
            raise IloadError(str(path), [f"not UTF-8 text: {e.reason} at byte {e.start}"]) from None
        return Iload.from_toml_text(text, where=f"Iload.from_toml({str(path)!r})"), digest
    except IloadError as e:
        problems.extend(f"{where} ({path}): {p}" for p in e.problems)
        return None, None


def _correction_residual(camera, correction):
    """The largest distance (px) between ``correction`` and the lens's own eq 4, over the
    imager: at the pixel edges of its border and at points between the fit's samples."""
    w, h = camera.imagersize
    cx, cy = float(camera.intrinsics[2]), float(camera.intrinsics[3])
    edge_x, edge_y = np.linspace(-0.5, w - 0.5, 257), np.linspace(-0.5, h - 0.5, 257)
    inner = np.stack(np.meshgrid(edge_x[1::2] - 0.13, edge_y[1::2] + 0.29), -1).reshape(-1, 2)
    border = np.concatenate(
        [np.stack([edge_x, np.full_like(edge_x, v)], -1) for v in (-0.5, h - 0.5)]
        + [np.stack([np.full_like(edge_y, v), edge_y], -1) for v in (-0.5, w - 0.5)]
    )
    q = np.concatenate([inner, border])
    ideal = camera.ideal_from_measured(q) - (cx, cy)
    x_c, y_c = correction.apply(q[:, 0] - cx, q[:, 1] - cy)
    return float(np.max(np.hypot(x_c - ideal[:, 0], y_c - ideal[:, 1])))


def lens_correction(camera, problems=None):
    """Eq 4's correction of a lens, as a generated ILOAD flies it.

    The identity for a pinhole; eq 4's radial polynomial
    (``CameraModel.fit_radial_correction``) where it follows the lens within
    ``MAX_CORRECTION_RESIDUAL_PX`` at worst over the imager; otherwise a
    :class:`GridCorrection`, its cells doubled (``GRID_CELLS``) until it follows the lens
    within ``GRID_TOLERANCE_PX``, and within ``MAX_CORRECTION_RESIDUAL_PX`` at least.

    Parameters
    ----------
    camera : CameraModel
        The lens; its ``R_camera_sensor`` is not used (eqs 3-5's axes are checked apart).
    problems : list of str, optional
        Where a lens no correction follows is reported; without it, ValueError.

    Returns
    -------
    Correction or None
        The correction, in eq 3's coordinates (relative to the lens's centre); None with a
        problem appended.

    Raises
    ------
    ValueError
        Without ``problems``, for a lens no correction follows (one that does not invert
        over the imager).
    """

    def refuse(message):
        if problems is None:
            raise ValueError(f"lens_correction(): {message}")
        problems.append(f'flight.iload = "generate": {message}')

    if camera.lensmodel == "LENSMODEL_PINHOLE":
        return IdentityCorrection()
    fl = camera.fl
    try:
        (k1, k2, k3), _ = camera.fit_radial_correction()
        radial = RadialCorrection(k1, k2, k3, scale=fl)
        if _correction_residual(camera, radial) <= MAX_CORRECTION_RESIDUAL_PX:
            return radial
    except ValueError:  # eq 4's polynomial cannot be fitted: a grid may still follow
        pass
    w, h = camera.imagersize
    cx, cy = float(camera.intrinsics[2]), float(camera.intrinsics[3])

    def offset(x_m, y_m):
        ideal = camera.ideal_from_measured(np.stack([x_m + cx, y_m + cy], -1)) - (cx, cy)
        return ideal[:, 0] - x_m, ideal[:, 1] - y_m

    x_range, y_range = (-0.5 - cx, w - 0.5 - cx), (-0.5 - cy, h - 0.5 - cy)
    best = None
    for cells in GRID_CELLS:
        try:
            grid = GridCorrection.fit(offset, x_range, y_range, cells)
        except ValueError:
            refuse(
                f"the lens ({camera.lensmodel}) does not invert over the whole imager, so no "
                "correction of eq 4 follows it: give an ILOAD file with your correction"
            )
            return None
        residual = _correction_residual(camera, grid)
        if best is None or residual < best[1]:
            best = (grid, residual)
        if residual <= GRID_TOLERANCE_PX:
            break
    if best[1] > MAX_CORRECTION_RESIDUAL_PX:
        refuse(
            f"a grid of {GRID_CELLS[-1]} cells follows the lens ({camera.lensmodel}) to "
            f"{best[1]:.3g} px at worst; expected within {MAX_CORRECTION_RESIDUAL_PX:g} px: "
            "give an ILOAD file with your correction"
        )
        return None
    return best[0]


def _generate_iload(camera, targets, oct_, problems, name):
    """The ILOAD of a description: its Target Matrices, the imager calibration of its lens
    (eqs 3-5: the focal length, the centre, eq 4's correction fitted to the lens),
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
    correction = lens_correction(camera, problems)
    if correction is None:
        return None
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
    """A SensorDescription from the parsed TOML of a description.

    Parameters
    ----------
    data : dict
        The description's tables (the module docstring; docs/sensor.md), as parsed TOML or
        ``SensorDescription.to_dict`` writes them.
    where : str
        What is read, to start the error message (a file's path).
    base : str or path-like, optional
        The folder the description's file paths are relative to (None: the working
        folder).
    files : dict, optional
        ``{what: (path, sha256)}`` of files already read for it (the description's own).

    Returns
    -------
    SensorDescription
        The validated description, with every file it read in ``files``.

    Raises
    ------
    SensorDescriptionError
        Listing every problem found.
    """
    problems = []
    files = dict(files or {})
    if not isinstance(data, dict):
        raise SensorDescriptionError(
            where, [f"the description is {describe(data)}; expected a table"]
        )
    top = read_table(_TOP, data, problems)
    name, text = top.get("name", "unnamed"), top.get("description", "")
    cam_d = top.get("camera")
    camera, bandwidth = (None, None) if cam_d is None else _camera(cam_d, base, problems, files)
    imager = _imager(top.get("imager") or {}, camera, problems)
    if camera is not None and imager is not None and camera.diffraction and imager.psf:
        problems.append(
            "camera.diffraction and imager.psf are both true: each blurs the image by the "
            "lens's diffraction (the render's sub-pixel blur, and a sampled kernel on the "
            "electrons); expected at most one (camera.diffraction, docs/sensor.md)"
        )
    las_d = top.get("laser")
    lasers = None if las_d is None else _lasers(las_d, problems)
    tar_d = top.get("targets")
    targets = None if tar_d is None else _targets(tar_d, base, problems, files)
    iload, origin = _flight(
        top.get("flight") or {}, base, camera, targets, problems, files, str(name)
    )
    if iload is not None and camera is not None:
        w, h = camera.imagersize
        if (iload.cols, iload.rows) != (w, h):
            problems.append(
                f"flight.iload: the ILOAD's frame is {iload.cols}x{iload.rows}; the camera's is "
                f"{w}x{h}"
            )
    if iload is not None and lasers is not None:
        problems += _oct_limit_problems(iload, lasers)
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
    """Read a sensor description.

    Parameters
    ----------
    path : str or path-like
        A TOML file (its paths relative to its folder), or the name of a shipped
        description (``SHIPPED_SENSORS``: "oe", "oe-cw", "dart").

    Returns
    -------
    SensorDescription
        The validated description; ``files`` holds the SHA-256 of every file read.

    Raises
    ------
    SensorDescriptionError
        Naming the file and every problem.
    """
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
    """A description shipped with avgsim.

    Parameters
    ----------
    name : str
        "oe" (the default, the Orbital Express-like sensor every command simulates without
        ``--sensor``) or "dart" (the second example).

    Returns
    -------
    SensorDescription
        The description, read once and kept.

    Raises
    ------
    ValueError
        For a name not in ``SHIPPED_SENSORS``.
    """
    if name not in SHIPPED_SENSORS:
        raise ValueError(
            f"shipped_sensor(): no sensor {name!r}; shipped: {', '.join(SHIPPED_SENSORS)}"
        )
    return _shipped(name)


def shipped_text(name="oe"):
    """The shipped description's file text.

    Parameters
    ----------
    name : str
        A shipped description's name (``SHIPPED_SENSORS``).

    Returns
    -------
    str
        Its TOML, as written (what ``avgsim sensor show`` prints).
    """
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
    """The default sensor description.

    Returns
    -------
    SensorDescription
        ``shipped_sensor("oe")``.
    """
    return shipped_sensor("oe")


def iload_sensor(iload):
    """The sensor an ILOAD alone implies, for callers that give an ILOAD and no description.

    Parameters
    ----------
    iload : Iload
        The ILOAD flown.

    Returns
    -------
    SensorDescription
        Its Target Matrices built with their shipped designs, the pinhole of its imager
        calibration (``iload_camera``), the default imager of its frame and the default
        lasers; for the shipped default ILOAD, the default description.
    """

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
    """The description a sweep task simulates.

    Parameters
    ----------
    settings : dict or None
        The task's ``SensorDescription.to_dict()``; None: the default description.

    Returns
    -------
    SensorDescription
        The description (``sensor_from_dict``; SensorDescriptionError for one with
        problems).
    """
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

"""The ILOAD: the sensor's uploadable initial-load table (seed 002, Orbital Express).

An :class:`Iload` holds the Target Matrices of the SRT and LRT, the Optical Calibration
Table, the imager calibration (eqs 3-5), the Total Bearing and Angular Velocity (TBAV), the
range rules, range gate, confidence cycles, maximum spot count and the Track-mode ROI margin.

Two forms: a human-readable TOML file (:meth:`Iload.to_toml`, :meth:`Iload.from_toml`)
and a little-endian binary image with a CRC-32 for upload (:meth:`Iload.to_bytes`,
:meth:`Iload.from_bytes`). Loading either validates everything and raises
:class:`IloadError` listing every problem found, one message each: every field's type (a
string is a string, an integer an integer, a number a finite int or float, never a bool),
every array's shape, every value's range, and the binary image's field widths, so that an
ILOAD that loads can be written with ``to_bytes()`` and read back equal.
"""

import math
import os
import struct
import tomllib
import zlib
from dataclasses import dataclass, field
from importlib import resources

import numpy as np

from avgsim.files import toml_document
from avgsim.pipeline.azel import (
    GridCorrection,
    IdentityCorrection,
    ImagerCalibration,
    RadialCorrection,
)
from avgsim.pipeline.centroid import CentroidCorrection
from avgsim.pipeline.frames import MAX_SIDE
from avgsim.pipeline.oct import INTERPOLATIONS, OCT_COLUMNS, OpticalCalibrationTable
from avgsim.pipeline.targets import ROLES, Target, load_target
from avgsim.validation import (
    Field,
    ProblemsError,
    Replaceable,
    dataclass_default,
    describe,
    integer_problem,
    read_input_file,
    read_table,
    real_array_problem,
    real_problem,
    text_problem,
    value_problems,
)

__all__ = [
    "MAX_COORDINATE_M",
    "SRT_PREFERRED_BELOW_M",
    "Iload",
    "IloadError",
    "default_iload",
    "roi_margin_px",
    "target_from_dict",
]


class IloadError(ProblemsError):
    """An ILOAD (file, image or object) is invalid; ``problems`` lists every reason.

    Parameters
    ----------
    where : str
        What was being loaded or built, e.g. ``"Iload.from_toml('iload.toml')"``; it starts
        the message.
    problems : iterable of str
        One message per problem found; kept as the list ``problems``.
    """

    what = "ILOAD"


def roi_margin_px(fl_px, tbav_rad_s, cycle_s):
    """Track-mode ROI margin from the TBAV: how far a spot can move in one imaging cycle.

    ``margin = ceil(sqrt(2) * FL * tan(TBAV * cycle))``: the TBAV bounds the rate on each of
    azimuth and elevation, so in one cycle a spot moves at most ``FL tan(TBAV dt)`` pixels
    along each imager axis and ``sqrt(2)`` times that diagonally. Seed 002's 17 pixels at
    2 deg/s and 10 Hz follow from FL = 3440 px (a 16.9 deg field of view over 1024 pixels);
    the default 3643 px imager gives 18 (docs/flight-sensor.md).

    Parameters
    ----------
    fl_px : float
        Focal length FL, pixels.
    tbav_rad_s : float
        Total Bearing and Angular Velocity, per axis, radians per second.
    cycle_s : float
        Imaging cycle, seconds (Track mode: 0.1).

    Returns
    -------
    margin : int
        ROI margin, pixels.

    Examples
    --------
    >>> roi_margin_px(3440.0, np.radians(2.0), 0.1), roi_margin_px(3643.0, np.radians(2.0), 0.1)
    (17, 18)
    """
    return math.ceil(math.sqrt(2.0) * fl_px * math.tan(tbav_rad_s * cycle_s) - 1e-9)


# Field widths of the binary image (_BINARY): text lengths are uint16, reflector and triple
# counts uint8, the OCT's row count uint16, integer parameters int64.
_MAX_TEXT_BYTES = 2**16 - 1
_MAX_TRIPLES = 2**8 - 1
_MAX_OCT_ROWS = 2**16 - 1
_I64_MAX = 2**63 - 1
_DEFAULT_SPLIT_M = OpticalCalibrationTable.split_m  # the dataclass default, 100 m
#: Largest |coordinate| of a reflector in the target frame, metres: a target is metres across,
#: and the geometry checks of a Target must not overflow.
MAX_COORDINATE_M = 1.0e3
#: Below this range (m) the SRT's range is preferred to the LRT's when both are tracked
#: (seed 002: for Acquisition after a loss; the hosts navigate with the same preference).
SRT_PREFERRED_BELOW_M = 10.0

# The TOML form's tables as schemas (avgsim.validation.Field, read with read_table), their
# defaults the dataclasses' own; the scalar parameters (_SCALARS) follow the Iload class.
_TEXT = {"max_bytes": _MAX_TEXT_BYTES, "forbidden": "\0"}  # a target's labels
_TOP = {
    "name": Field(str, max_bytes=_MAX_TEXT_BYTES),
    "parameters": Field(dict),
    "imager": Field(dict),
    "targets": Field(dict),
    "oct": Field(dict),
    "centroid": Field(dict, None),  # None: no centroid correction
}
_IMAGER = {k: Field(float, dataclass_default(ImagerCalibration, k)) for k in ("fl", "x0", "y0")}
_IMAGER["theta"] = Field(float, dataclass_default(ImagerCalibration, "theta"), unit="rad")
_CORRECTION_KIND = Field(str, "identity", choices=("identity", "radial", "grid"))
#: The binary image's correction kinds, by their byte
_CORRECTION_KINDS = ("identity", "radial", "grid")
#: The most control points a grid correction has along a side (the image's uint16)
MAX_GRID_POINTS = 1024
_RADIAL = {"k1": Field(float)} | {
    k: Field(float, dataclass_default(RadialCorrection, k)) for k in ("k2", "k3", "scale")
}
_GRID = {
    "x_start": Field(float, unit="px"),
    "y_start": Field(float, unit="px"),
    "step": Field(float, unit="px", **{"low": 0.0, "low_open": True}),
}
_GRID_OTHERS = ("dx", "dy")  # (ny, nx) arrays of control points
#: [imager.correction]: its keys by kind
_CORRECTIONS = {
    "identity": {"kind": _CORRECTION_KIND},
    "radial": {"kind": _CORRECTION_KIND, **_RADIAL},
    "grid": {"kind": _CORRECTION_KIND, **_GRID},
}
_ROLES = {"srt": Field(dict), "lrt": Field(dict)}  # [targets.srt], [targets.lrt]
_TARGET = {
    "name": Field(str, None, **_TEXT),  # None: the target's role
    "description": Field(str, dataclass_default(Target, "description"), **_TEXT),
    "reflector_diameter": Field(float, dataclass_default(Target, "reflector_diameter")),
    "max_roll_deg": Field(float, dataclass_default(Target, "max_roll_deg")),
    "apparent_depth_m": Field(float, dataclass_default(Target, "apparent_depth_m")),
    "refractive_index": Field(float, dataclass_default(Target, "refractive_index")),
}
_TARGET_OTHERS = ("names", "roles", "p_target", "triples")  # arrays
_OCT = {
    "interpolation": Field(str, "linear", choices=INTERPOLATIONS),
    "split_m": Field(float, _DEFAULT_SPLIT_M),
}
_OCT_OTHERS = ("range_m", "polynomial", *OCT_COLUMNS)


def _coordinates_problem(p):
    """Why reflector positions ``p`` (a float array) lie too far out, or None."""
    far = float(np.max(np.abs(p), initial=0.0))
    if far > MAX_COORDINATE_M:
        return f"has a coordinate of {far} m; expected |coordinates| <= {MAX_COORDINATE_M} m"
    return None


def _target_problems(role, t):
    """What keeps Target ``t`` from the ILOAD's forms, one message each."""
    out = []
    problem = _coordinates_problem(t.p_target)
    if problem:
        out.append(f"{role}.p_target {problem}")
    out += value_problems({k: _TARGET[k] for k in ("name", "description")}, t, role)
    for i, label in enumerate(t.names):
        problem = text_problem(label, max_bytes=_MAX_TEXT_BYTES, forbidden="\0")
        if problem:
            out.append(f"{role}.names[{i}] {problem}")
    if not out:
        size = len("\0".join([t.name, t.description, *t.names]).encode("utf-8"))
        if size > _MAX_TEXT_BYTES:
            out.append(
                f"{role}: name, description and reflector names take {size} bytes of UTF-8; "
                f"the binary image holds at most {_MAX_TEXT_BYTES}"
            )
    if len(t.triples) > _MAX_TRIPLES:
        out.append(f"{role}.triples has {len(t.triples)} triples; expected at most {_MAX_TRIPLES}")
    return out + value_problems({"reflector_diameter": _TARGET["reflector_diameter"]}, t, role)


def _imager_problems(imager):
    """What keeps an ImagerCalibration from the ILOAD's forms, one message each."""
    out = value_problems(_IMAGER, imager, "imager")
    corr = imager.correction
    if isinstance(corr, RadialCorrection):
        out += value_problems(_RADIAL, corr, "imager.correction")
    elif isinstance(corr, GridCorrection):
        out += value_problems(_GRID, corr, "imager.correction")
        if max(corr.dx.shape) > MAX_GRID_POINTS:
            out.append(
                f"imager.correction has a grid of {corr.dx.shape} control points; expected at "
                f"most {MAX_GRID_POINTS} a side"
            )
    elif not isinstance(corr, IdentityCorrection):
        out.append(
            f"imager.correction is {type(corr).__name__}; expected IdentityCorrection, "
            f"RadialCorrection or GridCorrection (the corrections an ILOAD carries)"
        )
    return out


@dataclass(frozen=True, eq=False)
class Iload(Replaceable):
    """The sensor's initial load. Build with keywords, or load with from_toml / from_bytes.

    All quantities in SI (docs/conventions.md); :meth:`problems` runs on construction and
    any problem raises :class:`IloadError`.

    Parameters
    ----------
    name : str
        Name of this ILOAD.
    srt, lrt : Target
        Target Matrices of the short and long range targets, three or four reflectors each.
    oct : OpticalCalibrationTable
        Imaging settings as a function of range.
    imager : ImagerCalibration
        The imager calibration of eqs 3-5.
    rows, cols : int
        Imager rows and columns, pixels.
    tbav_rad_s : float
        Total Bearing and Angular Velocity, per axis, radians per second.
    lrt_only_above_m : float
        Only the LRT is searched above this range estimate, metres.
    srt_only_below_m : float
        Only the SRT is searched below this range estimate, metres; at most
        ``lrt_only_above_m``.
    srt_preferred_below_m : float
        The SRT's range is preferred for re-acquisition below this, metres.
    range_gate : float
        Target vectors outside this fraction of the range estimate are rejected; in (0, 1).
    confidence_cycles : int
        10 Hz cycles before Pattern Confidence is set.
    max_spots : int
        Spots reported in Spot mode.
    roi_margin_px : int
        Track-mode ROI margin, pixels (:func:`roi_margin_px`).
    max_tilt_rad : float
        Tilt envelope the pattern recognition accepts, radians.
    match_tolerance_rad : float
        Largest Spot Tolerance Angle accepted for a pattern, radians.
    centroid : dict of str to CentroidCorrection
        The centroid bias correction of each target it holds (``"srt"``, ``"lrt"``),
        applied to Track's centroids before eqs 3-5 (``pipeline.centroid``); empty: none.

    Raises
    ------
    IloadError
        Listing every problem :meth:`problems` finds.
    """

    name: str
    srt: Target
    lrt: Target
    oct: OpticalCalibrationTable
    imager: ImagerCalibration = field(default_factory=ImagerCalibration)
    rows: int = 1024
    cols: int = 1024
    tbav_rad_s: float = math.radians(2.0)
    lrt_only_above_m: float = 30.0
    srt_only_below_m: float = 8.0
    srt_preferred_below_m: float = SRT_PREFERRED_BELOW_M
    range_gate: float = 0.25
    confidence_cycles: int = 5
    max_spots: int = 20
    roi_margin_px: int = 18
    max_tilt_rad: float = math.radians(40.0)
    match_tolerance_rad: float = 2.0e-4
    centroid: dict = field(default_factory=dict)

    def __post_init__(self):
        problems = self.problems()
        if problems:
            raise IloadError(f"Iload({self.name!r})", problems)

    def __eq__(self, other):
        if not isinstance(other, Iload):
            return NotImplemented
        return all(
            getattr(self, f) == getattr(other, f)
            for f in ("name", "srt", "lrt", "oct", "imager", "centroid", *_SCALARS)
        )

    __hash__ = None

    def problems(self):
        """Every problem with this ILOAD, one message each (empty when valid).

        Returns
        -------
        problems : list of str
            Types, shapes, ranges and binary field widths checked (the module docstring).
        """
        out = value_problems({"name": _TOP["name"]}, self)
        for role in ("srt", "lrt"):
            t = getattr(self, role)
            if not isinstance(t, Target):
                out.append(f"{role}: expected a Target, got {type(t).__name__}")
            elif t.n_reflectors not in (3, 4):
                out.append(f"{role}: {t.n_reflectors} reflectors; expected 3 or 4")
            else:
                out += _target_problems(role, t)
        out += _oct_problems(self.oct)
        if not isinstance(self.imager, ImagerCalibration):
            out.append(f"imager: expected an ImagerCalibration, got {type(self.imager).__name__}")
        else:
            out += _imager_problems(self.imager)
        out += value_problems(_SCALARS, self)
        out += _centroid_problems(self.centroid)
        if not out and self.srt_only_below_m > self.lrt_only_above_m:
            out.append(
                f"srt_only_below_m ({self.srt_only_below_m}) is above lrt_only_above_m "
                f"({self.lrt_only_above_m}); expected SRT-only below LRT-only"
            )
        return out

    def settings(self, range_m):
        """OCT settings at a range estimate.

        Parameters
        ----------
        range_m : float
            The range estimate the sensor holds, m (clipped to the table's ranges).

        Returns
        -------
        OctSettings
            The OCT's settings there (:meth:`OpticalCalibrationTable.at`).
        """
        return self.oct.at(range_m)

    def targets_to_search(self, range_m):
        """Seed 002's range rules: ("lrt",) above 30 m, ("srt",) below 8 m, else both.

        The limits are ``lrt_only_above_m`` and ``srt_only_below_m`` (30 m and 8 m by
        default).

        Parameters
        ----------
        range_m : float
            Range estimate, metres.

        Returns
        -------
        roles : tuple of str
            ``("lrt",)``, ``("srt",)`` or ``("srt", "lrt")``.
        """
        if range_m > self.lrt_only_above_m:
            return ("lrt",)
        if range_m < self.srt_only_below_m:
            return ("srt",)
        return ("srt", "lrt")

    # -- TOML ------------------------------------------------------------------------------

    def to_dict(self):
        """The ILOAD as plain data: the TOML file's tables (:meth:`from_dict` reads it back).

        Returns
        -------
        dict
            Keys ``name``, ``parameters``, ``imager``, ``targets`` and ``oct``, and
            ``centroid`` when the ILOAD has a centroid correction; numbers as Python floats
            and ints, arrays as lists, in the units of the field names.

        Raises
        ------
        TypeError
            For an imager correction other than IdentityCorrection, RadialCorrection or
            GridCorrection.
        """
        correction = self.imager.correction
        if isinstance(correction, RadialCorrection):
            corr = {
                "kind": "radial",
                "k1": correction.k1,
                "k2": correction.k2,
                "k3": correction.k3,
                "scale": correction.scale,
            }
        elif isinstance(correction, GridCorrection):
            corr = {
                "kind": "grid",
                "x_start": correction.x_start,
                "y_start": correction.y_start,
                "step": correction.step,
                "dx": correction.dx.tolist(),
                "dy": correction.dy.tolist(),
            }
        elif isinstance(correction, IdentityCorrection):
            corr = {"kind": "identity"}
        else:
            raise TypeError(
                f"Iload.to_dict(): correction {type(correction).__name__} has no ILOAD form; "
                f"expected IdentityCorrection, RadialCorrection or GridCorrection"
            )
        oct_ = {"interpolation": self.oct.interpolation, "range_m": self.oct.range_m.tolist()}
        oct_ |= {k: self.oct.columns[k].tolist() for k in OCT_COLUMNS}
        poly = self.oct.interpolation == "piecewise_polynomial"
        if poly or self.oct.split_m != _DEFAULT_SPLIT_M:  # a linear table does not use it
            oct_["split_m"] = self.oct.split_m
        if poly:
            oct_["polynomial"] = {
                k: self.oct.polynomials[k].tolist()
                for k in OCT_COLUMNS
                if k in self.oct.polynomials
            }
        centroid = {
            role: {"range_m": c.range_m.tolist(), "x": c.x.tolist(), "y": c.y.tolist()}
            | ({"fit_width_px": c.fit_width_px.tolist()} if c.fits else {})
            for role, c in sorted(self.centroid.items())
        }
        return {
            "name": self.name,
            "parameters": {k: getattr(self, k) for k in _SCALARS},
            "imager": {
                "fl": self.imager.fl,
                "x0": self.imager.x0,
                "y0": self.imager.y0,
                "theta": self.imager.theta,
                "correction": corr,
            },
            "targets": {
                "srt": self.srt.to_dict() | {"name": self.srt.name},
                "lrt": self.lrt.to_dict() | {"name": self.lrt.name},
            },
            "oct": oct_,
        } | ({"centroid": centroid} if centroid else {})

    def to_toml(self):
        """The ILOAD as TOML text (every value at full precision).

        Returns
        -------
        str
            TOML text of :meth:`to_dict`.
        """
        return toml_document(self.to_dict())

    @classmethod
    def from_toml(cls, source):
        """Load from TOML text or a path; raises IloadError listing every problem.

        Parameters
        ----------
        source : str or os.PathLike
            TOML text, or the path of a TOML file (a string with no ``=`` and no ``[`` is
            taken for a path).

        Returns
        -------
        Iload
            The validated ILOAD.

        Raises
        ------
        IloadError
            For a file that cannot be read, text that is not TOML, or an invalid ILOAD.
        TypeError
            For a ``source`` that is neither text nor a path.
        """
        where = "Iload.from_toml()"
        if not isinstance(source, str | os.PathLike):
            raise TypeError(
                f"Iload.from_toml(): source is {describe(source)}; expected TOML text or a path"
            )
        text = source
        if isinstance(source, os.PathLike) or ("=" not in source and "[" not in source):
            where = f"Iload.from_toml({str(source)!r})"
            try:
                text = read_input_file(source).decode("utf-8")
            except (OSError, ValueError) as e:  # UnicodeDecodeError is a ValueError
                reason = getattr(e, "strerror", None) or e
                raise IloadError(where, [f"cannot read the file: {reason}"]) from None
        return cls.from_toml_text(text, where=where)

    @classmethod
    def from_toml_text(cls, text, *, where="Iload.from_toml_text()"):
        """Load from TOML text (never taken for a path); raises IloadError listing every
        problem.

        Parameters
        ----------
        text : str
            TOML text of :meth:`to_dict`.
        where : str
            What the error message names as the source.

        Returns
        -------
        Iload
            The validated ILOAD.
        """
        try:
            data = tomllib.loads(text)
        except ValueError as e:  # TOMLDecodeError, or an integer of too many digits
            raise IloadError(where, [f"not valid TOML: {e}"]) from None
        except RecursionError:
            raise IloadError(where, ["not valid TOML: nested too deeply"]) from None
        return cls.from_dict(data, where=where)

    @classmethod
    def from_dict(cls, data, *, where="Iload.from_dict()"):
        """Build from the plain-data form of :meth:`to_dict` (parsed TOML).

        Raises IloadError listing every problem (the module docstring: types, shapes,
        ranges, field widths).

        Parameters
        ----------
        data : dict
            Tables ``name``, ``parameters``, ``imager``, ``targets`` and ``oct``, as
            :meth:`to_dict` writes them.
        where : str
            What is being loaded, to start the error message.

        Returns
        -------
        Iload
            The validated ILOAD.
        """
        if not isinstance(data, dict):
            raise IloadError(where, [f"the ILOAD is {describe(data)}; expected a table"])
        problems = []
        top = read_table(_TOP, data, problems)
        read = {}  # each table that is one, read: (its value, its problems)
        for key, reader in (
            ("parameters", _parameters_from_dict),
            ("imager", _imager_from_dict),
            ("targets", _targets_from_dict),
            ("oct", _oct_from_dict),
            ("centroid", _centroid_from_dict),
        ):
            if top.get(key) is not None:
                read[key], p = reader(top[key])
                problems += p
        if problems:
            raise IloadError(where, problems)
        try:
            return cls(
                name=top["name"],
                srt=read["targets"]["srt"],
                lrt=read["targets"]["lrt"],
                oct=read["oct"],
                imager=read["imager"],
                centroid=read.get("centroid", {}),
                **read["parameters"],
            )
        except IloadError as e:
            raise IloadError(where, e.problems) from None

    # -- binary image ----------------------------------------------------------------------

    def to_bytes(self):
        """The ILOAD as a little-endian binary image ending in a CRC-32 (see _BINARY).

        Returns
        -------
        bytes
            The upload image; :meth:`from_bytes` reads it back equal.
        """
        out = bytearray()
        name = self.name.encode("utf-8")
        out += struct.pack("<4sHH", _MAGIC, _VERSION, len(name)) + name
        out += struct.pack(_SCALARS_FORMAT, *(getattr(self, k) for k in _SCALARS))
        corr = self.imager.correction
        radial = isinstance(corr, RadialCorrection)
        kind = _CORRECTION_KINDS.index(
            "radial" if radial else "grid" if isinstance(corr, GridCorrection) else "identity"
        )
        out += struct.pack(
            "<4dB4d",
            self.imager.fl,
            self.imager.x0,
            self.imager.y0,
            self.imager.theta,
            kind,
            *((corr.k1, corr.k2, corr.k3, corr.scale) if radial else (0,) * 4),
        )
        if kind == 2:  # the grid: its start, step, shape and control points
            out += struct.pack("<3d2H", corr.x_start, corr.y_start, corr.step, *corr.dx.shape)
            out += corr.dx.astype("<f8").tobytes() + corr.dy.astype("<f8").tobytes()
        for t in (self.srt, self.lrt):
            p = t.p_target
            out += struct.pack("<B", p.shape[0]) + p.astype("<f8").tobytes()
            out += struct.pack("<d", t.reflector_diameter)
            out += bytes(ROLES.index(r) for r in t.roles)
            labels = "\0".join([t.name, t.description, *t.names]).encode("utf-8")
            out += struct.pack("<H", len(labels)) + labels
            out += struct.pack("<B", len(t.triples)) + bytes(i for tri in t.triples for i in tri)
            out += struct.pack("<d", t.max_roll_deg)
            out += struct.pack("<2d", t.apparent_depth_m, t.refractive_index)
        o = self.oct
        poly = o.interpolation == "piecewise_polynomial"
        out += struct.pack("<BHd", poly, o.range_m.size, o.split_m)
        out += o.range_m.astype("<f8").tobytes()
        for k in OCT_COLUMNS:
            out += o.columns[k].astype("<f8").tobytes()
        if poly:  # a column without a polynomial (tabulated) is written as NaN
            for k in OCT_COLUMNS:
                out += o.polynomials.get(k, np.full((2, 3), np.nan)).astype("<f8").tobytes()
        out += struct.pack("<B", len(self.centroid))
        for role, c in sorted(self.centroid.items()):
            out += struct.pack("<BHB", _CENTROID_ROLES.index(role), *c.x.shape)
            for a in (c.range_m, c.x, c.y, c.fit_width_px):
                out += a.astype("<f8").tobytes()
        out += struct.pack("<I", zlib.crc32(out) & 0xFFFFFFFF)
        return bytes(out)

    @classmethod
    def from_bytes(cls, data):
        """Load a binary image; a bad CRC, wrong magic or truncation raises IloadError.

        Parameters
        ----------
        data : bytes-like
            An image written by :meth:`to_bytes` (format version 2 or 3).

        Returns
        -------
        Iload
            Validated as ``from_toml``'s, and equal to the ILOAD that wrote the image.

        Raises
        ------
        IloadError
            For a corrupt, truncated or malformed image, or one whose values are not a
            valid ILOAD.
        """
        where = "Iload.from_bytes()"
        data = bytes(data)
        if len(data) < 12:
            raise IloadError(where, [f"image of {len(data)} bytes is truncated"])
        body, (crc,) = data[:-4], struct.unpack("<I", data[-4:])
        if body[:4] != _MAGIC:
            raise IloadError(where, [f"magic is {body[:4]!r}; expected {_MAGIC!r}"])
        if zlib.crc32(body) & 0xFFFFFFFF != crc:
            raise IloadError(where, ["CRC-32 mismatch: the image is corrupt or truncated"])
        try:
            return _decode_binary(body, where)
        except IloadError as e:  # the values read are not a valid ILOAD
            raise IloadError(where, e.problems) from None
        except (struct.error, IndexError, UnicodeDecodeError, ValueError) as e:
            raise IloadError(where, [f"malformed image: {e}"]) from None


_POSITIVE = {"low": 0.0, "low_open": True}
_COUNT = {"low": 1, "high": _I64_MAX}  # the binary image's int64
#: The scalar parameters: name -> Field, its default Iload's. TOML keys and binary order
#: follow this.
_SCALARS = {
    name: Field(kind, dataclass_default(Iload, name), help=meaning, **bounds)
    for name, kind, bounds, meaning in (
        ("tbav_rad_s", float, _POSITIVE, "Total Bearing and Angular Velocity, per axis"),
        ("lrt_only_above_m", float, _POSITIVE, "only the LRT is searched above this range"),
        ("srt_only_below_m", float, _POSITIVE, "only the SRT is searched below this range"),
        ("srt_preferred_below_m", float, _POSITIVE, "SRT range preferred below this"),
        ("range_gate", float, {**_POSITIVE, "high": 1.0, "high_open": True},
         "target vectors outside this fraction of the estimate are rejected"),
        ("confidence_cycles", int, _COUNT, "10 Hz cycles before Pattern Confidence is set"),
        ("max_spots", int, _COUNT, "spots reported in Spot mode"),
        ("roi_margin_px", int, {**_COUNT, "low": 0}, "Track-mode ROI margin, pixels"),
        ("max_tilt_rad", float, _POSITIVE, "tilt envelope the pattern recognition accepts"),
        ("match_tolerance_rad", float, _POSITIVE, "largest Spot Tolerance Angle accepted"),
        ("rows", int, {"low": 1, "high": MAX_SIDE}, "imager rows"),
        ("cols", int, {"low": 1, "high": MAX_SIDE}, "imager columns"),
    )
}  # fmt: skip
_SCALARS_FORMAT = "<" + "".join("d" if f.kind is float else "q" for f in _SCALARS.values())

_MAGIC = b"AVIL"
_VERSION = 5  # 2: targets carry their solve triples and roll envelope; 3: and the
# corner-cube correction (apparent depth, glass index); 4: eq 4's correction may be a grid
# (its kind byte 2), and the centroid correction follows the OCT; 5: each centroid row
# carries its fixed-width fit's width. Images of versions 2 to 4 still load.
_READS = (2, 3, 4, 5)


def _decode_binary(body, where):
    pos = 4
    version, n_name = struct.unpack_from("<HH", body, pos)
    pos += 4
    if version not in _READS:
        raise IloadError(
            where, [f"format version {version}; this software reads {', '.join(map(str, _READS))}"]
        )
    name = body[pos : pos + n_name].decode("utf-8")
    pos += n_name
    values = struct.unpack_from(_SCALARS_FORMAT, body, pos)
    pos += struct.calcsize(_SCALARS_FORMAT)
    kwargs = {k: spec.load(v) for (k, spec), v in zip(_SCALARS.items(), values, strict=True)}
    fl, x0, y0, theta, kind, k1, k2, k3, scale = struct.unpack_from("<4dB4d", body, pos)
    pos += struct.calcsize("<4dB4d")
    if kind > (2 if version >= 4 else 1):
        raise IloadError(where, [f"correction kind byte {kind}; expected 0 (identity), 1 (radial) "
                                 f"or 2 (grid, format version 4)"])  # fmt: skip
    if kind == 2:
        x_start, y_start, step, ny, nx = struct.unpack_from("<3d2H", body, pos)
        pos += struct.calcsize("<3d2H")
        if len(body) - pos < 16 * ny * nx:
            raise IloadError(where, ["image is truncated inside the grid correction"])
        dx, dy = (
            np.frombuffer(body, "<f8", ny * nx, pos + k * 8 * ny * nx).reshape(ny, nx)
            for k in (0, 1)
        )
        pos += 16 * ny * nx
        corr = GridCorrection(x_start, y_start, step, dx.astype(np.float64), dy.astype(np.float64))
    else:
        corr = RadialCorrection(k1, k2, k3, scale) if kind == 1 else IdentityCorrection()
    imager = ImagerCalibration(fl=fl, x0=x0, y0=y0, theta=theta, correction=corr)
    targets = []
    for _ in range(2):
        (n,) = struct.unpack_from("<B", body, pos)
        pos += 1
        p = np.frombuffer(body, "<f8", 3 * n, pos).reshape(n, 3).astype(np.float64)
        pos += 24 * n
        problem = _coordinates_problem(p)  # before Target's geometry checks (NaN: Target's)
        if problem:
            raise IloadError(where, [f"a target's p_target {problem}"])
        (diameter,) = struct.unpack_from("<d", body, pos)
        pos += 8
        roles = tuple(ROLES[b] for b in body[pos : pos + n])
        pos += n
        (n_lab,) = struct.unpack_from("<H", body, pos)
        pos += 2
        labels = body[pos : pos + n_lab].decode("utf-8").split("\0")
        pos += n_lab
        (n_tri,) = struct.unpack_from("<B", body, pos)
        pos += 1
        flat = body[pos : pos + 3 * n_tri]
        if len(flat) != 3 * n_tri:
            raise IloadError(where, ["image is truncated inside a target's triples"])
        triples = tuple(tuple(flat[3 * k : 3 * k + 3]) for k in range(n_tri))
        pos += 3 * n_tri
        (max_roll,) = struct.unpack_from("<d", body, pos)
        pos += 8
        correction = {}
        if version >= 3:
            depth, index = struct.unpack_from("<2d", body, pos)
            pos += 16
            correction = {"apparent_depth_m": depth, "refractive_index": index}
        targets.append(
            Target(
                labels[0],
                p,
                roles=roles,
                names=tuple(labels[2:]),
                reflector_diameter=diameter,
                description=labels[1],
                triples=triples,
                max_roll_deg=max_roll,
                **correction,
            )
        )
    poly, n_oct, split = struct.unpack_from("<BHd", body, pos)
    pos += struct.calcsize("<BHd")
    rng = np.frombuffer(body, "<f8", n_oct, pos).astype(np.float64)
    pos += 8 * n_oct
    cols = {}
    for k in OCT_COLUMNS:
        cols[k] = np.frombuffer(body, "<f8", n_oct, pos).astype(np.float64)
        pos += 8 * n_oct
    polys = {}
    if poly:
        for k in OCT_COLUMNS:
            p = np.frombuffer(body, "<f8", 6, pos).reshape(2, 3).astype(np.float64)
            if not np.all(np.isnan(p)):
                polys[k] = p
            pos += 48
    centroid = {}
    if version >= 4:
        (n_roles,) = struct.unpack_from("<B", body, pos)
        pos += 1
        for _ in range(n_roles):
            role, n, width = struct.unpack_from("<BHB", body, pos)
            pos += 4
            size = n * (1 + 2 * width + (version >= 5))
            if role >= len(_CENTROID_ROLES) or len(body) - pos < 8 * size:
                raise IloadError(where, ["malformed or truncated centroid correction"])
            a = np.frombuffer(body, "<f8", size, pos).astype(np.float64)
            pos += 8 * a.size
            xy = a[n : n + 2 * n * width]
            x, y = xy[: n * width].reshape(n, width), xy[n * width :].reshape(n, width)
            fit = a[n + 2 * n * width :] if version >= 5 else None
            try:
                centroid[_CENTROID_ROLES[role]] = CentroidCorrection(a[:n], x, y, fit)
            except ValueError as e:
                raise IloadError(where, [f"centroid.{_CENTROID_ROLES[role]}: {e}"]) from None
    if pos != len(body):
        raise IloadError(where, [f"{len(body) - pos} unexpected bytes after the OCT"])
    oct_ = OpticalCalibrationTable(rng, cols, INTERPOLATIONS[poly], polys, split)
    return Iload(
        name=name,
        srt=targets[0],
        lrt=targets[1],
        oct=oct_,
        imager=imager,
        centroid=centroid,
        **kwargs,
    )


_CENTROID_ROLES = ("srt", "lrt")  # the binary image's role byte


def _centroid_problems(centroid):
    """What keeps a centroid correction mapping from the ILOAD's forms."""
    if not isinstance(centroid, dict):
        return [f"centroid is {describe(centroid)}; expected a dict of target to correction"]
    out = []
    for role, c in centroid.items():
        if role not in _CENTROID_ROLES:
            out.append(f"centroid has target {role!r}; expected 'srt' or 'lrt'")
        elif not isinstance(c, CentroidCorrection):
            out.append(f"centroid.{role} is {describe(c)}; expected a CentroidCorrection")
        elif c.range_m.size > _MAX_OCT_ROWS:
            out.append(f"centroid.{role} has {c.range_m.size} rows; expected <= {_MAX_OCT_ROWS}")
    return out


def _centroid_from_dict(d):
    """[centroid.srt], [centroid.lrt]: range_m, x, y as rows of coefficients, and
    optionally fit_width_px (one width per row, 0 where eqs 1-2 serve)."""
    problems = []
    out = {}
    schema = {role: Field(dict, None) for role in _CENTROID_ROLES}
    for role, table in read_table(schema, d, problems, "centroid").items():
        if table is None:
            continue
        where = f"centroid.{role}"
        read_table({}, table, problems, where, others=("range_m", "x", "y", "fit_width_px"))
        arrays = {}
        for key, ndim in (("range_m", 1), ("x", 2), ("y", 2), ("fit_width_px", 1)):
            if key not in table:
                if key != "fit_width_px":  # optional: no row fits
                    problems.append(f"{where}.{key} is missing")
                continue
            problem = real_array_problem(table[key], ndim=ndim)
            if problem:
                problems.append(f"{where}.{key} {problem}")
            else:
                arrays[key] = np.asarray(table[key], np.float64)
        if {"range_m", "x", "y"} <= arrays.keys():
            try:
                out[role] = CentroidCorrection(**arrays)
            except ValueError as e:
                problems.append(f"{where}: {e}")
    return out, problems


def _parameters_from_dict(d):
    problems = []
    return read_table(_SCALARS, d, problems, "parameters"), problems


def _imager_from_dict(d):
    problems = []
    schema = _IMAGER | {"correction": Field(dict, None)}  # None: the identity
    values = read_table(schema, d, problems, "imager")
    if "correction" not in values:
        return None, problems
    corr = values.pop("correction") or {}
    problem = _CORRECTION_KIND.problem(corr.get("kind", _CORRECTION_KIND.default))
    if problem:  # the kind says which keys the table has
        return None, [*problems, f"imager.correction.kind {problem}"]
    kind = corr.get("kind", _CORRECTION_KIND.default)
    others = _GRID_OTHERS if kind == "grid" else ()
    coefficients = read_table(
        _CORRECTIONS[kind], corr, problems, "imager.correction", others=others
    )
    for k in others:
        if k not in corr:
            problems.append(f"imager.correction.{k} is missing; expected (ny, nx) control points")
        else:
            problem = real_array_problem(corr[k], ndim=2)
            if problem:
                problems.append(f"imager.correction.{k} {problem}")
            else:
                coefficients[k] = np.asarray(corr[k], np.float64)
    if problems:
        return None, problems
    del coefficients["kind"]
    try:
        if kind == "grid":
            correction = GridCorrection(**coefficients)
        elif kind == "radial":
            correction = RadialCorrection(**coefficients)
        else:
            correction = IdentityCorrection()
        return ImagerCalibration(**values, correction=correction), []
    except ValueError as e:
        return None, [f"imager: {e}"]


def _targets_from_dict(d):
    problems = []
    targets = {}
    for role, entry in read_table(_ROLES, d, problems, "targets").items():
        target, p = target_from_dict(role, entry)
        problems += p
        if target is not None:
            targets[role] = target
    return targets, problems


def target_from_dict(role, d, table=None):
    """A Target Matrix from its plain-data form, and the problems found.

    Parameters
    ----------
    role : str
        The target's role, ``"srt"`` or ``"lrt"``; the name when ``d`` has none.
    d : dict
        ``Target.to_dict`` plus ``name``: coordinates in metres, the target frame.
    table : str, optional
        What each problem names (default ``targets.<role>``).

    Returns
    -------
    target : Target or None
        The target, or None when there are problems.
    problems : list of str
        One message each: ``(target, [])`` or ``(None, problems)``.
    """
    table = table or f"targets.{role}"
    problems = []
    kwargs = read_table(_TARGET, d, problems, table, others=_TARGET_OTHERS)
    if kwargs is None:
        return None, problems
    for k in ("names", "roles"):
        if k not in d:
            continue
        if not isinstance(d[k], list):
            problems.append(f"{table}.{k} is {describe(d[k])}; expected a list of strings")
            continue
        for i, text in enumerate(d[k]):
            problem = text_problem(text, max_bytes=_MAX_TEXT_BYTES, forbidden="\0")
            if problem:
                problems.append(f"{table}.{k}[{i}] {problem}")
        kwargs[k] = tuple(d[k])
    if "p_target" not in d:
        problems.append(f"{table}.p_target is missing; expected rows of [x, y, z] in metres")
    else:
        problem = real_array_problem(d["p_target"], ndim=2, width=3)
        p_target = None if problem else np.asarray(d["p_target"], np.float64)
        problem = problem or _coordinates_problem(p_target)
        if problem:
            problems.append(f"{table}.p_target {problem}")
        else:
            kwargs["p_target"] = p_target
    if "triples" in d:
        p = _triples_problems(table, d["triples"])
        problems += p
        if not p:
            kwargs["triples"] = tuple(tuple(tri) for tri in d["triples"])
    if problems:
        return None, problems
    try:
        name = kwargs.pop("name")
        return Target(name=role if name is None else name, **kwargs), []
    except ValueError as e:
        return None, [f"{table}: {e}"]


def _triples_problems(table, triples):
    if not isinstance(triples, list) or len(triples) > _MAX_TRIPLES:
        return [
            f"{table}.triples is {describe(triples)}; expected a list of at most "
            f"{_MAX_TRIPLES} triples of reflector indices"
        ]
    problems = []
    for i, tri in enumerate(triples):
        if not isinstance(tri, list) or len(tri) != 3:
            problems.append(
                f"{table}.triples[{i}] is {describe(tri)}; expected three reflector indices"
            )
            continue
        for j, index in enumerate(tri):
            problem = integer_problem(index, low=0, high=255)
            if problem:
                problems.append(f"{table}.triples[{i}][{j}] {problem}")
    return problems


def _oct_from_dict(d):
    problems = []
    values = read_table(_OCT, d, problems, "oct", others=_OCT_OTHERS)
    missing = [k for k in ("range_m", *OCT_COLUMNS) if k not in d]
    problems += [f"oct.{k} is missing; expected a list of numbers" for k in missing]
    interpolation = values.get("interpolation")
    if interpolation == "linear" and "polynomial" in d:
        problems.append(
            "oct.polynomial is given, but interpolation is 'linear'; polynomials apply to "
            "'piecewise_polynomial' only"
        )
    columns = {}
    for k in ("range_m", *OCT_COLUMNS):
        if k in d:
            problem = real_array_problem(d[k], ndim=1, finite=False)
            if problem:
                problems.append(f"oct.{k} {problem}")
            else:
                columns[k] = d[k]
    polynomials = d.get("polynomial", {})
    if not isinstance(polynomials, dict):
        problems.append(f"oct.polynomial is {describe(polynomials)}; expected a table")
    else:
        for k, v in polynomials.items():
            problem = real_array_problem(v, ndim=2, width=3, finite=False)
            if problem:
                problems.append(f"oct.polynomial.{k} {problem}")
    if problems:
        return None, problems
    oct_ = OpticalCalibrationTable(
        columns.pop("range_m"), columns, interpolation, polynomials, values["split_m"]
    )
    return oct_, _oct_problems(oct_)


def _oct_problems(o):
    if not isinstance(o, OpticalCalibrationTable):
        return [f"oct: expected an OpticalCalibrationTable, got {type(o).__name__}"]
    out = []
    r = o.range_m
    if o.interpolation not in INTERPOLATIONS:
        out.append(f"oct.interpolation is {o.interpolation!r}; expected one of {INTERPOLATIONS}")
    if r.ndim != 1 or r.size < 2:
        return [*out, f"oct.range_m has shape {r.shape}; expected at least two ranges"]
    if r.size > _MAX_OCT_ROWS:
        out.append(f"oct.range_m has {r.size} ranges; the binary image holds {_MAX_OCT_ROWS}")
    problem = real_problem(o.split_m)
    if problem:
        out.append(f"oct.split_m {problem}")
    out += [
        f"oct.{k}: not an OCT column; expected among {OCT_COLUMNS}"
        for k in sorted(set(o.columns) - set(OCT_COLUMNS))
    ]
    if o.interpolation == "linear" and o.polynomials:
        out.append(
            "oct.polynomial: a linear table carries no polynomials; expected "
            "interpolation 'piecewise_polynomial' or no polynomials"
        )
    if not np.all(np.isfinite(r)) or np.any(r <= 0):
        out.append("oct.range_m: ranges must be finite and > 0")
    if np.any(np.diff(r) <= 0):
        k = int(np.flatnonzero(np.diff(r) <= 0)[0])
        out.append(
            f"oct.range_m is not strictly increasing (entry {k + 1}: {r[k]} then {r[k + 1]})"
        )
    for k in OCT_COLUMNS:
        c = o.columns.get(k)
        if c is None:
            out.append(f"oct.{k} is missing")
            continue
        if c.shape != r.shape:
            out.append(f"oct.{k} has {c.size} entries; expected {r.size}, one per range")
            continue
        if not np.all(np.isfinite(c)):
            out.append(f"oct.{k} contains NaN or infinity")
        elif k in ("fg_power_w", "bg_power_w", "exposure_s") and np.any(c <= 0):
            out.append(f"oct.{k}: values must be > 0 (got min {c.min()})")
        elif k == "threshold_dn" and (np.any(c < 0) or np.any(c > 255)):
            out.append(f"oct.threshold_dn: values must be in 0-255 (got {c.min()}..{c.max()})")
        elif k.endswith("_min") and np.any(c < 1):
            out.append(f"oct.{k}: spot sizes must be >= 1 pixel")
    for t in ("srt", "lrt"):
        lo, hi = o.columns.get(f"{t}_spot_min"), o.columns.get(f"{t}_spot_max")
        if lo is not None and hi is not None and lo.shape == hi.shape and np.any(lo > hi):
            k = int(np.flatnonzero(lo > hi)[0])
            out.append(f"oct.{t}_spot_min > {t}_spot_max at {r[k]} m ({lo[k]} > {hi[k]})")
    if o.interpolation == "piecewise_polynomial":
        if not o.polynomials:
            out.append("oct.polynomial: piecewise_polynomial needs at least one column's")
        for k in sorted(set(o.polynomials) - set(OCT_COLUMNS)):
            out.append(f"oct.polynomial.{k}: not an OCT column; expected among {OCT_COLUMNS}")
        for k in OCT_COLUMNS:
            p = o.polynomials.get(k)
            if p is not None and (p.shape != (2, 3) or not np.all(np.isfinite(p))):
                out.append(f"oct.polynomial.{k}: expected two finite rows of 3 coefficients")
    return out


def default_iload():
    """The illustrative Orbital Express-like ILOAD shipped with avgsim (data/iload_oe.toml).

    Returns
    -------
    Iload
        Its targets, OCT, imager calibration and parameters, read and validated.
    """
    text = resources.files("avgsim.pipeline").joinpath("data/iload_oe.toml").read_text()
    return Iload.from_toml(text)


def spot_iload(target_set="oe"):
    """The ILOAD for drawn spots (``SpotFrameSource``: fixed totals and widths at every
    range; data/iload_spots.toml): the OE-like sensor with an OCT whose wide size gates and
    thresholds suit those spots. It tests and exercises the flight logic (unit tests, the
    sequence fault campaign), not the radiometry. ``target_set="dart"`` puts the published
    DART Target Matrices in it (three reflectors each, roll envelope 90 deg)."""

    text = resources.files("avgsim.pipeline").joinpath("data/iload_spots.toml").read_text()
    il = Iload.from_toml(text)
    if target_set == "oe":
        return il
    if target_set == "dart":
        return il.replace(
            name="dart-like, drawn spots", srt=load_target("dart_srt"), lrt=load_target("dart_lrt")
        )
    raise ValueError(f"spot_iload(): target_set is {target_set!r}; expected 'oe' or 'dart'")

"""Scenes as data: a TOML description with a validated schema, and the builders over it.

Example (every key optional except ``target``; docs/render.md)::

    target = "oe_lrt"                 # a Target Matrix shipped with the pipeline
    plate = "black"                   # mounting plate behind the cubes (a material)

    [cube]                            # the reflectors (avgsim.scenes.CornerCube)
    kind = "solid_metal"              # hollow | solid_tir | solid_metal
    aperture = "circular"             # circular | triangular | hexagonal
    metal = "Al"
    glass = "fused_silica"
    spread_alpha = 0.0               # roughness of lens-less cubes; 0: designed lenses

    [laser]                           # beside the lens, in the sensor frame
    offset_m = [0.0, 0.03, 0.0]
    radius_m = 0.005
    divergence_rad = 0.14

    [sun]
    direction = [0.3, -0.2, 1.0]      # where sunlight travels, target frame
    bandwidth_nm = 10.0

    [[panel]]                         # spacecraft panels, target frame
    material = "mli"                  # avgsim.scenes.MATERIALS
    centre_m = [0.3, 0.0, 0.0]
    normal = [-1.0, 0.0, 0.0]
    size_m = [3.0, 2.0]

    [[strut]]                         # cylindrical struts, target frame
    material = "paint_white"
    start_m = [0.3, -0.5, 0.5]
    end_m = [1.5, -0.5, 0.5]
    radius_m = 0.05

    [earth]                           # the Earth below, lit by the sun
    nadir = [0.0, 0.0, 1.0]           # toward the Earth's centre, target frame
    altitude_m = 400e3
    albedo = 0.3                      # default: avgsim.scenes.EARTH_ALBEDO at the band

Rules, all checked by ``load_scene``, which lists every problem at once:

- Only the keys above; an unknown key is named with the keys its table knows.
- ``cube``, ``laser``, ``sun`` and ``earth`` are tables, ``panel`` and ``strut`` arrays of
  tables (``[[panel]]``). Each panel needs all four keys, each strut all four, the Earth
  ``nadir`` and ``altitude_m``.
- Names are strings: ``target`` a shipped target, ``kind`` and ``aperture`` one of
  ``KINDS`` and ``APERTURES``, ``glass`` one of ``optics.spectra.GLASSES``, ``metal`` a
  metal Mitsuba has optical constants for at 808 and 850 nm, ``material`` and ``plate``
  one of ``MATERIALS``.
- Numbers are TOML integers or floats (not booleans), finite, and within float32
  (|x| <= 3.4e38: the renderer traces in float32).
- Points (``offset_m``, ``centre_m``, ``start_m``, ``end_m``) are 3 numbers; directions
  (``direction``, ``normal``, ``nadir``) 3 numbers, not all zero; ``size_m`` 2 numbers
  > 0; a strut's ends are distinct points.
- ``radius_m``, ``bandwidth_nm`` and ``altitude_m`` are > 0, ``spread_alpha`` >= 0,
  ``divergence_rad`` in (0, pi/2) (a half-angle), ``albedo`` in [0, 1].
"""

import dataclasses
import math
import os
import re
import tomllib
from dataclasses import dataclass, field

import numpy as np

from avgsim.optics.camera import FILTER_BANDWIDTH_NM
from avgsim.optics.spectra import GLASSES, filter_transmittance, metal_ior
from avgsim.pipeline.targets import load_target
from avgsim.scenes.cornercube import (
    APERTURES,
    KINDS,
    LASER_DIVERGENCE_RAD,
    LASER_OFFSET_M,
    LASER_RADIUS_M,
    CornerCube,
    Laser,
    cube_to_world,
)
from avgsim.scenes.spacecraft import MATERIALS, earth, panel, strut
from avgsim.scenes.target import target_meshes
from avgsim.validation import (
    Field,
    ProblemsError,
    dataclass_default,
    describe,
    key_path,
    read_input_file,
    read_table,
)

__all__ = ["SceneDescription", "SceneError", "load_scene", "single_reflector"]


class SceneError(ProblemsError):
    """A scene description with problems; ``problems`` lists each.

    Parameters
    ----------
    where : str
        What was loaded, the start of the message (``"load_scene('scene.toml')"``).
    problems : iterable of str
        One line per problem.
    """

    what = "scene"


_FLOAT32_MAX = float(np.finfo(np.float32).max)  # the renderer traces in float32
_BANDS_NM = (808.0, 850.0)  # the sensor's two bands, where MATERIALS are tabulated


def _show(value, depth=0):
    """``value`` as the scene file spells it, shortened to a line."""
    if depth > 3:
        return "..."
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, list):
        more = ", ..." if len(value) > 8 else ""
        text = "[" + ", ".join(_show(v, depth + 1) for v in value[:8]) + more + "]"
    elif isinstance(value, dict):
        more = ", ..." if len(value) > 8 else ""
        items = ", ".join(f"{k} = {_show(v, depth + 1)}" for k, v in list(value.items())[:8])
        text = "{" + items + more + "}"
    elif isinstance(value, str | int | float):
        text = repr(value)
    else:  # TOML dates and times
        text = value.isoformat()
    return text if len(text) <= 60 else text[:57] + "..."


def _real(value):
    """``value`` as a float when it is a TOML integer or float within float32, else None."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    if not abs(value) <= _FLOAT32_MAX:  # NaN, the infinities, beyond float32
        return None
    return float(value)


def _float32_note(value):
    """Why a number (or an array of numbers) was refused, when it was for its size alone."""

    def too_big(v):  # finite, but beyond float32
        if isinstance(v, bool) or not isinstance(v, int | float):
            return False
        return abs(v) > _FLOAT32_MAX and (isinstance(v, int) or math.isfinite(v))

    values = value if isinstance(value, list) else [value]
    if any(too_big(v) for v in values):
        return f" (|x| <= {_FLOAT32_MAX:.2g}: the renderer traces in float32)"
    return ""


def _is_direction(v):
    """Whether the 3-vector ``v`` (floats) normalises to a unit vector as the builders
    normalise it (``v / np.linalg.norm(v)``), in double precision."""
    v = np.asarray(v, float)
    length = np.linalg.norm(v)
    return bool(length > 0.0 and abs(np.linalg.norm(v / length) - 1.0) < 1e-12)


#: What each kind of vector is: n numbers, each finite and within float32.
_VECTORS = {
    "point": (3, "3 finite numbers (a point, metres)"),
    "direction": (3, "a non-zero 3-vector (a direction)"),
    "size": (2, "2 finite numbers > 0 (width, height, metres)"),
}


def _vector_problem(value, kind):
    """Why ``value`` is not a vector of ``kind`` (``_VECTORS``: a point, a direction, not
    all zero, or sizes, each > 0), or None."""
    n, what = _VECTORS[kind]
    if not isinstance(value, list):
        return f"is {_show(value)}; expected {what}"
    if len(value) != n:
        return f"needs {n} numbers, not {len(value)}: {_show(value)}; expected {what}"
    v = [_real(x) for x in value]
    if (
        None in v
        or (kind == "size" and min(v) <= 0.0)
        or (kind == "direction" and not _is_direction(v))
    ):
        return f"is {_show(value)}; expected {what}{_float32_note(value)}"
    return None


def _metal_problem(name):
    """Why the string ``name`` is not a metal Mitsuba has optical constants for at the
    sensor's bands, or None."""
    if not re.fullmatch(r"[A-Za-z0-9_-]+", name):
        return f"is {_show(name)}; expected the name of a metal such as 'Al'"
    for band in _BANDS_NM:
        try:
            metal_ior(name, band)
        except ValueError as e:
            return f"is {name!r}: {str(e).removeprefix('metal_ior(): ')}"
    return None


# The format as schemas (avgsim.validation.Field, read with read_table): each table's scalar
# keys with their defaults (the renderer's own: CornerCube, scenes.cornercube's LASER_*,
# optics.camera's FILTER_BANDWIDTH_NM) and its vectors, which _load_table checks. A number
# within float32 (the renderer traces in float32); "positive": > 0.
_FINITE32 = {"high": _FLOAT32_MAX}
_POSITIVE = {"low": 0.0, "low_open": True, **_FINITE32}
_MATERIALS = tuple(sorted(MATERIALS))
#: The reflector kind of a scene that names none (CornerCube's own default is "hollow").
_CUBE_KIND = "solid_metal"

#: table -> its scalar keys
_SCHEMAS = {
    "cube": {
        "kind": Field(str, _CUBE_KIND, choices=KINDS),
        "aperture": Field(str, dataclass_default(CornerCube, "aperture"), choices=APERTURES),
        "metal": Field(str, dataclass_default(CornerCube, "metal")),  # and _metal_problem
        "glass": Field(str, dataclass_default(CornerCube, "glass"), choices=sorted(GLASSES)),
        "spread_alpha": Field(
            float, dataclass_default(CornerCube, "spread_alpha"), low=0.0, **_FINITE32
        ),
    },
    "laser": {
        "radius_m": Field(float, LASER_RADIUS_M, unit="m", **_POSITIVE),
        "divergence_rad": Field(  # a half-angle
            float,
            LASER_DIVERGENCE_RAD,
            low=0.0,
            low_open=True,
            high=math.pi / 2,
            high_open=True,
            unit="rad",
        ),
    },
    "sun": {"bandwidth_nm": Field(float, FILTER_BANDWIDTH_NM, unit="nm", **_POSITIVE)},
    "earth": {
        "altitude_m": Field(float, unit="m", **_POSITIVE),
        "albedo": Field(float, None, low=0.0, high=1.0),  # None: EARTH_ALBEDO at the band
    },
    "panel": {"material": Field(str, choices=_MATERIALS)},
    "strut": {
        "material": Field(str, choices=_MATERIALS),
        "radius_m": Field(float, unit="m", **_POSITIVE),
    },
}
#: table -> its vector keys: (kind, whether it must be given)
_TABLE_VECTORS = {
    "cube": {},
    "laser": {"offset_m": ("point", False)},
    "sun": {"direction": ("direction", False)},
    "earth": {"nadir": ("direction", True)},
    "panel": {"centre_m": ("point", True), "normal": ("direction", True), "size_m": ("size", True)},
    "strut": {"start_m": ("point", True), "end_m": ("point", True)},
}
_TABLES = ("cube", "laser", "sun", "earth")  # [name]
_PARTS = ("panel", "strut")  # arrays of tables, [[name]]
_TOP = {
    "target": Field(str),  # and a shipped target
    "plate": Field(str, None, choices=_MATERIALS),
} | {name: Field(dict, None) for name in _TABLES}


@dataclass
class SceneDescription:
    """A validated scene: target, cube template, laser, sun, spacecraft and the Earth.

    ``load_scene`` builds one from a TOML description (the module docstring gives the keys).

    Parameters
    ----------
    target : str
        A shipped target's name (``avgsim.pipeline.targets.load_target``).
    cube : CornerCube
        The reflectors' template; ``geometry`` sets its radius, band and filter.
    laser : Laser
        The illuminator beside the lens (``scenes.Laser``: its aperture centre in the
        sensor frame and radius, metres; its half-angle, radians).
    sun_direction : (3,) tuple of float or None
        Direction the sunlight travels, target frame; None: no sun.
    sun_bandwidth_nm : float
        The sensor's optical bandwidth per band, nanometres.
    panels : list of dict
        Spacecraft panels, each with ``material``, ``centre_m``, ``normal`` and ``size_m``
        (target frame, metres).
    plate : str or None
        Material (``MATERIALS``) of the mounting plate behind the cubes; None: no plate.
    struts : list of dict
        Cylindrical struts, each with ``material``, ``start_m``, ``end_m`` and ``radius_m``
        (target frame, metres).
    earth : dict or None
        The Earth: ``nadir`` (target frame), ``altitude_m`` (metres) and optionally
        ``albedo``; None: no Earth.
    """

    target: str
    cube: CornerCube = field(default_factory=lambda: CornerCube(0.01, kind=_CUBE_KIND))
    laser: Laser = field(default_factory=Laser)
    sun_direction: tuple | None = None
    sun_bandwidth_nm: float = FILTER_BANDWIDTH_NM
    panels: list = field(default_factory=list)
    plate: str | None = None
    struts: list = field(default_factory=list)
    earth: dict | None = None

    def geometry(self, band_nm, R_world_target=None, t_world_target=None):
        """Mesh specifications of the scene at a band, world frame.

        Parameters
        ----------
        band_nm : float
            Band wavelength, nanometres: the optical constants, the materials and the
            cubes' filter transmittance are evaluated there.
        R_world_target : (3, 3) array_like or None
            Rotation from the target frame to the world; None: the identity.
        t_world_target : (3,) array_like or None
            World position of the target origin, metres; None: the origin.

        Returns
        -------
        list of MeshSpec and dict
            The target's cubes (filter at the band) and plate, the panels and the struts,
            as MeshSpecs, then the Earth's sphere (a Mitsuba shape dict) if the scene has
            one.
        """
        R = np.eye(3) if R_world_target is None else np.asarray(R_world_target, float)
        t = np.zeros(3) if t_world_target is None else np.asarray(t_world_target, float)
        cube = dataclasses.replace(
            self.cube,
            band_nm=float(band_nm),
            window_transmittance=float(filter_transmittance(band_nm)),
        )
        specs = target_meshes(load_target(self.target), cube, R, t, plate=self.plate)
        for k, p in enumerate(self.panels):
            specs.append(
                panel(
                    f"panel{k}",
                    p["material"],
                    R @ np.asarray(p["centre_m"]) + t,
                    R @ np.asarray(p["normal"], float),
                    tuple(p["size_m"]),
                    band_nm,
                )
            )
        for k, p in enumerate(self.struts):
            start, end = (R @ np.asarray(p[key], float) + t for key in ("start_m", "end_m"))
            specs.append(strut(f"strut{k}", start, end, p["radius_m"], p["material"], band_nm))
        if self.earth is not None:
            e = self.earth
            specs.append(
                earth(R @ np.asarray(e["nadir"], float), e["altitude_m"], band_nm, e.get("albedo"))
            )
        return specs

    def render_kwargs(self):
        """The laser and sun keywords of ``avgsim.render.render_layers`` (target frame = world).

        Returns
        -------
        dict
            ``lasers`` (the ``laser`` field), ``sun_direction`` and ``sun_bandwidth_nm``.
        """
        return {
            "lasers": self.laser,
            "sun_direction": self.sun_direction,
            "sun_bandwidth_nm": self.sun_bandwidth_nm,
        }


def _load_table(name, table, problems, where):
    """The checked values of a table of kind ``name`` (``_SCHEMAS``, ``_TABLE_VECTORS``) at
    the path ``where``: its scalar keys, defaults filled, and the vectors it gives, as
    lists of floats; each problem appended to ``problems``. None when it is no table."""
    vectors = _TABLE_VECTORS[name]
    values = read_table(_SCHEMAS[name], table, problems, where, others=vectors)
    if values is None:
        return None
    for key, (kind, required) in vectors.items():
        path = key_path(where, key)
        if key not in table:
            if required:
                problems.append(f"{path} is missing; expected {_VECTORS[kind][1]}")
            continue
        problem = _vector_problem(table[key], kind)
        if problem:
            problems.append(f"{path} {problem}")
        else:
            values[key] = [float(x) for x in table[key]]
    problem = "metal" in table and "metal" in values and _metal_problem(values["metal"])
    if problem:
        problems.append(f"{key_path(where, 'metal')} {problem}")
    return values


def _load_parts(name, data, problems):
    """The checked tables of the array of tables ``[[name]]`` (those that are tables)."""
    parts = data.get(name, [])
    if not isinstance(parts, list):
        problems.append(
            f"{name} is {describe(parts)}; expected an array of tables ([[{name}]] headers)"
        )
        return []
    loaded = (_load_table(name, p, problems, f"{name}[{k}]") for k, p in enumerate(parts))
    return [p for p in loaded if p is not None]


def _read(source):
    """``(where, text)`` of a scene given as TOML text or as the path of a file."""
    if isinstance(source, str) and ("=" in source or "\n" in source or not source.strip()):
        return "load_scene(<string>)", source
    if not isinstance(source, str | os.PathLike):
        raise TypeError(
            f"load_scene(): source is {type(source).__name__} {source!r}; expected TOML text "
            "(str) or the path of a scene file"
        )
    where = f"load_scene({os.fsdecode(source)!r})"
    try:
        raw = read_input_file(source)
    except OSError as e:
        raise SceneError(where, [f"cannot read the file: {e.strerror or e}"]) from None
    except ValueError:  # a NUL character in the path
        raise SceneError(where, ["cannot read the file: the path has a NUL character"]) from None
    try:
        return where, raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise SceneError(where, [f"not UTF-8 text: {e.reason} at byte {e.start}"]) from None


def load_scene(source):
    """A SceneDescription from TOML text or a path.

    Parameters
    ----------
    source : str or path-like
        TOML text (a string with ``=`` or a newline in it, or an empty one) or the path of
        a scene file.

    Returns
    -------
    SceneDescription
        The validated scene, with the defaults for every key it leaves out.

    Raises
    ------
    SceneError
        Listing every problem (the rules are in this module's docstring).
    TypeError
        For a source that is neither a string nor a path.
    """
    where, text = _read(source)
    try:
        data = tomllib.loads(text)
    except ValueError as e:  # TOMLDecodeError, or an integer of more than 4300 digits
        raise SceneError(where, [f"not valid TOML: {e}"]) from None
    except RecursionError:
        raise SceneError(where, ["not valid TOML: arrays or tables nested too deeply"]) from None
    problems = []
    top = read_table(_TOP, data, problems, others=_PARTS)
    target = top.get("target")
    if target is not None:
        try:
            load_target(target)
        except KeyError as e:
            problems.append(
                f"target is {target!r}: {str(e.args[0]).removeprefix('load_target(): ')}"
            )
    # a table left out reads as an empty one (its defaults); the Earth is there or not
    tables = {
        name: _load_table(name, top.get(name) or {}, problems, name)
        for name in _TABLES
        if name != "earth" or top.get("earth") is not None
    }
    panels = _load_parts("panel", data, problems)
    struts = _load_parts("strut", data, problems)
    for k, s in enumerate(struts):
        if "start_m" in s and "end_m" in s:
            run = np.subtract(s["end_m"], s["start_m"])
            if not _is_direction(run):
                problems.append(
                    f"strut[{k}]: start_m and end_m are the same point; expected a strut of "
                    "length > 0"
                )
    if problems:
        raise SceneError(where, problems)
    cube, laser, sun = (tables[name] for name in ("cube", "laser", "sun"))
    earth = tables.get("earth")
    return SceneDescription(
        target=target,
        cube=CornerCube(0.01, **cube),
        laser=Laser(
            offset_m=tuple(laser.get("offset_m", LASER_OFFSET_M)),
            radius_m=laser["radius_m"],
            divergence_rad=laser["divergence_rad"],
        ),
        sun_direction=tuple(sun["direction"]) if "direction" in sun else None,
        sun_bandwidth_nm=sun["bandwidth_nm"],
        panels=panels,
        plate=top["plate"],
        struts=struts,
        earth=None if earth is None else {k: v for k, v in earth.items() if v is not None},
    )


def single_reflector(cube, range_m, tilt, tilt_azimuth=0.0):
    """One cube for studies, and where to put the sensor.

    The cube's front-face centre is at the world origin; the sensor sits ``range_m`` along
    world +Z looking down -Z; the cube's axis is tilted from the line of sight by ``tilt``
    toward the azimuth ``tilt_azimuth`` (about the line of sight).

    Parameters
    ----------
    cube : CornerCube
        The reflector.
    range_m : float
        Distance from the cube's front-face centre to the sensor, metres.
    tilt : float
        Angle between the cube axis and the line of sight, radians.
    tilt_azimuth : float
        Direction of the tilt about the line of sight, radians from world +X toward +Y.

    Returns
    -------
    specs : list of MeshSpec
        The cube's meshes, world frame.
    R_world_sensor : (3, 3) ndarray
        Rotation from the sensor frame to the world (boresight along world -Z).
    t_world_sensor : (3,) ndarray
        The sensor's position in the world, metres.
    """
    axis = np.array(
        [np.sin(tilt) * np.cos(tilt_azimuth), np.sin(tilt) * np.sin(tilt_azimuth), np.cos(tilt)]
    )
    R_cube = cube_to_world(axis)
    specs = cube.meshes(R_cube, -axis * cube.depth)  # front-face centre at the origin
    R_world_sensor = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
    return specs, R_world_sensor, np.array([0.0, 0.0, float(range_m)])

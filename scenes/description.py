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
from pathlib import Path

import numpy as np

from avgsim.optics.spectra import GLASSES, filter_transmittance, metal_ior
from avgsim.pipeline.targets import load_target
from avgsim.scenes.cornercube import (
    APERTURES,
    KINDS,
    LASER_DIVERGENCE_RAD,
    LASER_OFFSET_M,
    LASER_RADIUS_M,
    CornerCube,
    cube_to_world,
)
from avgsim.scenes.spacecraft import MATERIALS, earth, panel, strut
from avgsim.scenes.target import target_meshes
from avgsim.validation import ProblemsError

__all__ = ["SceneDescription", "SceneError", "load_scene", "single_reflector"]


class SceneError(ProblemsError):
    """A scene description with problems; ``problems`` lists each."""

    what = "scene"


_FLOAT32_MAX = float(np.finfo(np.float32).max)  # the renderer traces in float32
_BANDS_NM = (808.0, 850.0)  # the sensor's two bands, where MATERIALS are tabulated


class _Invalid(Exception):
    """One field's problem, the text after its path (``is 3; expected ...``)."""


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


class _Number:
    """A number in an interval; loads as a float."""

    def __init__(self, low=-math.inf, high=math.inf, *, open_low=False, open_high=False, what=None):
        self.low, self.high, self.open_low, self.open_high = low, high, open_low, open_high
        if what is None and math.isinf(low) and math.isinf(high):
            what = "a finite number"
        elif what is None and math.isinf(high):
            what = f"a finite number {'>' if open_low else '>='} {low:g}"
        elif what is None:
            left, right = "(" if open_low else "[", ")" if open_high else "]"
            what = f"a number in {left}{low:g}, {high:g}{right}"
        self.what = what

    def load(self, value):
        x = _real(value)
        if x is None or not self._inside(x):
            raise _Invalid(f"is {_show(value)}; expected {self.what}{_float32_note(value)}")
        return x

    def _inside(self, x):
        above = x > self.low if self.open_low else x >= self.low
        below = x < self.high if self.open_high else x <= self.high
        return above and below


class _Vector:
    """``n`` numbers: a point, a direction (not all zero) or sizes (each > 0); loads as a
    list of floats."""

    def __init__(self, n, kind):
        self.n, self.kind = n, kind
        self.what = {
            "point": "3 finite numbers (a point, metres)",
            "direction": "a non-zero 3-vector (a direction)",
            "size": "2 finite numbers > 0 (width, height, metres)",
        }[kind]

    def load(self, value):
        if not isinstance(value, list):
            raise _Invalid(f"is {_show(value)}; expected {self.what}")
        if len(value) != self.n:
            raise _Invalid(
                f"needs {self.n} numbers, not {len(value)}: {_show(value)}; expected {self.what}"
            )
        v = [_real(x) for x in value]
        if (
            None in v
            or (self.kind == "size" and min(v) <= 0.0)
            or (self.kind == "direction" and not _is_direction(v))
        ):
            raise _Invalid(f"is {_show(value)}; expected {self.what}{_float32_note(value)}")
        return v


class _Name:
    """A string, one of ``choices``."""

    def __init__(self, choices, unknown="is {value}; expected one of {choices}"):
        self.choices, self.unknown = tuple(choices), unknown

    def load(self, value):
        if not isinstance(value, str):
            raise _Invalid(f"is {_show(value)}; expected a string, one of {self.choices}")
        if value not in self.choices:
            raise _Invalid(self.unknown.format(value=repr(value), choices=self.choices))
        return value


class _Metal:
    """The name of a metal Mitsuba has optical constants for at the sensor's bands."""

    def load(self, value):
        if not isinstance(value, str) or not re.fullmatch(r"[A-Za-z0-9_-]+", value):
            raise _Invalid(f"is {_show(value)}; expected the name of a metal such as 'Al'")
        for band in _BANDS_NM:
            try:
                metal_ior(value, band)
            except ValueError as e:
                raise _Invalid(f"is {value!r}: {str(e).removeprefix('metal_ior(): ')}") from None
        return value


_POINT, _DIRECTION, _POSITIVE = (
    _Vector(3, "point"),
    _Vector(3, "direction"),
    _Number(0.0, open_low=True),
)
_MATERIAL = _Name(sorted(MATERIALS), unknown="{value} is not a material; expected one of {choices}")
_PLATE = _Name(sorted(MATERIALS), unknown="is {value}; expected a material, one of {choices}")

#: table -> (its keys and how each is checked, the keys it must have)
_TABLES = {
    "cube": (
        {
            "kind": _Name(KINDS),
            "aperture": _Name(APERTURES),
            "metal": _Metal(),
            "glass": _Name(sorted(GLASSES)),
            "spread_alpha": _Number(0.0),
        },
        (),
    ),
    "laser": (
        {
            "offset_m": _POINT,
            "radius_m": _POSITIVE,
            "divergence_rad": _Number(
                0.0, math.pi / 2, open_low=True, open_high=True, what="a half-angle in (0, pi/2)"
            ),
        },
        (),
    ),
    "sun": ({"direction": _DIRECTION, "bandwidth_nm": _POSITIVE}, ()),
    "earth": (
        {"nadir": _DIRECTION, "altitude_m": _POSITIVE, "albedo": _Number(0.0, 1.0)},
        ("nadir", "altitude_m"),
    ),
}

#: array of tables -> (the keys of each table and how each is checked, the keys it must have)
_PARTS = {
    "panel": (
        {
            "material": _MATERIAL,
            "centre_m": _POINT,
            "normal": _DIRECTION,
            "size_m": _Vector(2, "size"),
        },
        ("material", "centre_m", "normal", "size_m"),
    ),
    "strut": (
        {"material": _MATERIAL, "start_m": _POINT, "end_m": _POINT, "radius_m": _POSITIVE},
        ("material", "start_m", "end_m", "radius_m"),
    ),
}

_TOP_LEVEL = ("target", "plate", *_TABLES, *_PARTS)


@dataclass
class SceneDescription:
    """A validated scene: target, cube template, laser, sun, spacecraft panels and struts,
    the target's mounting plate and the Earth."""

    target: str
    cube: CornerCube = field(default_factory=lambda: CornerCube(0.01, kind="solid_metal"))
    laser_offset: tuple = LASER_OFFSET_M
    laser_radius: float = LASER_RADIUS_M
    laser_divergence: float = LASER_DIVERGENCE_RAD
    sun_direction: tuple | None = None
    sun_bandwidth_nm: float = 10.0
    panels: list = field(default_factory=list)
    plate: str | None = None
    struts: list = field(default_factory=list)
    earth: dict | None = None

    def geometry(self, band_nm, R_world_target=None, t_world_target=None):
        """MeshSpecs of the target's cubes (filter at the band), plate, panels and struts,
        world frame, then the Earth's sphere (a Mitsuba shape dict) if the scene has one."""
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
        """The laser and sun keywords of ``avgsim.render.render_layers`` (target frame = world)."""
        return {
            "laser_offset": self.laser_offset,
            "laser_radius": self.laser_radius,
            "laser_divergence": self.laser_divergence,
            "sun_direction": self.sun_direction,
            "sun_bandwidth_nm": self.sun_bandwidth_nm,
        }


def _load_table(name, table, problems, index=None):
    """The checked values of the table ``[name]``, or of the ``index``-th table of the
    array ``[[name]]``, each problem appended to ``problems``; None when it is no table."""
    schema, required = (_TABLES if index is None else _PARTS)[name]
    path = name if index is None else f"{name} {index}"
    key_path = f"[{name}]." if index is None else f"{name} {index}: "
    if not isinstance(table, dict):
        header = f"[{name}]" if index is None else f"[[{name}]]"
        problems.append(
            f"{path} is {_show(table)}; expected a table ({header}) with keys from {sorted(schema)}"
        )
        return None
    loaded = {}
    for key, value in table.items():
        if key not in schema:
            problems.append(f"unknown key {key!r} in {path}; known: {sorted(schema)}")
            continue
        try:
            loaded[key] = schema[key].load(value)
        except _Invalid as bad:
            problems.append(f"{key_path}{key} {bad}")
    problems.extend(f"{key_path}{key} is missing" for key in required if key not in table)
    return loaded


def _load_parts(name, data, problems):
    """The checked tables of the array of tables ``[[name]]`` (those that are tables)."""
    parts = data.get(name, [])
    if not isinstance(parts, list):
        problems.append(
            f"{name} is {_show(parts)}; expected an array of tables ([[{name}]] headers)"
        )
        return []
    loaded = (_load_table(name, p, problems, index=k) for k, p in enumerate(parts))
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
        raw = Path(source).read_bytes()
    except OSError as e:
        raise SceneError(where, [f"cannot read the file: {e.strerror or e}"]) from None
    except ValueError:  # a NUL character in the path
        raise SceneError(where, ["cannot read the file: the path has a NUL character"]) from None
    try:
        return where, raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise SceneError(where, [f"not UTF-8 text: {e.reason} at byte {e.start}"]) from None


def load_scene(source):
    """A SceneDescription from TOML text or a path; raises SceneError listing every problem
    (the rules are in this module's docstring)."""
    where, text = _read(source)
    try:
        data = tomllib.loads(text)
    except ValueError as e:  # TOMLDecodeError, or an integer of more than 4300 digits
        raise SceneError(where, [f"not valid TOML: {e}"]) from None
    except RecursionError:
        raise SceneError(where, ["not valid TOML: arrays or tables nested too deeply"]) from None
    problems = [
        f"unknown key {key!r} at the top level; known: {list(_TOP_LEVEL)}"
        for key in data
        if key not in _TOP_LEVEL
    ]
    target = data.get("target")
    if "target" not in data:
        problems.append("target is missing; expected a shipped target name such as 'oe_lrt'")
    elif not isinstance(target, str):
        problems.append(
            f"target is {_show(target)}; expected a string, a shipped target name such as 'oe_lrt'"
        )
    else:
        try:
            load_target(target)
        except KeyError as e:
            problems.append(
                f"target is {target!r}: {str(e.args[0]).removeprefix('load_target(): ')}"
            )
    plate = data.get("plate")
    if plate is not None:
        try:
            plate = _PLATE.load(plate)
        except _Invalid as bad:
            problems.append(f"plate {bad}")
    tables = {name: _load_table(name, data[name], problems) for name in _TABLES if name in data}
    panels = _load_parts("panel", data, problems)
    struts = _load_parts("strut", data, problems)
    for k, s in enumerate(struts):
        if "start_m" in s and "end_m" in s:
            run = np.subtract(s["end_m"], s["start_m"])
            if not _is_direction(run):
                problems.append(
                    f"strut {k}: start_m and end_m are the same point; expected a strut of "
                    "length > 0"
                )
    if problems:
        raise SceneError(where, problems)
    cube, laser, sun = (tables.get(name, {}) for name in ("cube", "laser", "sun"))
    template = CornerCube(
        0.01,
        kind=cube.get("kind", "solid_metal"),
        aperture=cube.get("aperture", "circular"),
        metal=cube.get("metal", "Al"),
        glass=cube.get("glass", "fused_silica"),
        spread_alpha=cube.get("spread_alpha", 0.0),
    )
    return SceneDescription(
        target=target,
        cube=template,
        laser_offset=tuple(laser.get("offset_m", LASER_OFFSET_M)),
        laser_radius=laser.get("radius_m", LASER_RADIUS_M),
        laser_divergence=laser.get("divergence_rad", LASER_DIVERGENCE_RAD),
        sun_direction=tuple(sun["direction"]) if "direction" in sun else None,
        sun_bandwidth_nm=sun.get("bandwidth_nm", 10.0),
        panels=panels,
        plate=plate,
        struts=struts,
        earth=tables.get("earth"),
    )


def single_reflector(cube, range_m, tilt, tilt_azimuth=0.0):
    """One cube for studies, and where to put the sensor.

    The cube's front-face centre is at the world origin; the sensor sits ``range_m`` along
    world +Z looking down -Z; the cube's axis is tilted from the line of sight by ``tilt``
    (radians) toward the azimuth ``tilt_azimuth`` (radians, about the line of sight).

    Returns
    -------
    specs : list of MeshSpec
    R_world_sensor, t_world_sensor : ndarray
    """
    axis = np.array(
        [np.sin(tilt) * np.cos(tilt_azimuth), np.sin(tilt) * np.sin(tilt_azimuth), np.cos(tilt)]
    )
    R_cube = cube_to_world(axis)
    specs = cube.meshes(R_cube, -axis * cube.depth)  # front-face centre at the origin
    R_world_sensor = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
    return specs, R_world_sensor, np.array([0.0, 0.0, float(range_m)])

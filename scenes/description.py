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
"""

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from avgsim.optics.spectra import filter_transmittance
from avgsim.pipeline.targets import load_target
from avgsim.scenes.cornercube import APERTURES, KINDS, CornerCube, cube_to_world
from avgsim.scenes.spacecraft import MATERIALS, earth, panel, strut
from avgsim.scenes.target import target_meshes

__all__ = ["SceneDescription", "SceneError", "load_scene", "single_reflector"]


class SceneError(ValueError):
    """A scene description with problems; ``problems`` lists each."""

    def __init__(self, where, problems):
        self.problems = list(problems)
        super().__init__(
            f"{where}: invalid scene ({len(self.problems)} problems):\n"
            + "\n".join(f"  - {p}" for p in self.problems)
        )


_SCHEMA = {
    "cube": {"kind": str, "aperture": str, "metal": str, "glass": str, "spread_alpha": float},
    "laser": {"offset_m": list, "radius_m": float, "divergence_rad": float},
    "sun": {"direction": list, "bandwidth_nm": float},
    "panel": {"material": str, "centre_m": list, "normal": list, "size_m": list},
    "strut": {"material": str, "start_m": list, "end_m": list, "radius_m": float},
    "earth": {"nadir": list, "altitude_m": float, "albedo": float},
}


@dataclass
class SceneDescription:
    """A validated scene: target, cube template, laser, sun, spacecraft panels and struts,
    the target's mounting plate and the Earth."""

    target: str
    cube: CornerCube = field(default_factory=lambda: CornerCube(0.01, kind="solid_metal"))
    laser_offset: tuple = (0.0, 0.03, 0.0)
    laser_radius: float = 0.005
    laser_divergence: float = 0.14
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


def _check_table(name, table, problems):
    schema = _SCHEMA[name]
    for key, value in table.items():
        if key not in schema:
            problems.append(f"unknown key {key!r} in [{name}]; known: {sorted(schema)}")
        elif schema[key] is float and not (
            isinstance(value, int | float) and not isinstance(value, bool) and value > 0
        ):
            problems.append(f"[{name}].{key} is {value!r}; expected a number > 0")
        elif schema[key] is list and not (
            isinstance(value, list) and all(isinstance(v, int | float) for v in value)
        ):
            problems.append(f"[{name}].{key} is {value!r}; expected a list of numbers")
        elif schema[key] is str and not isinstance(value, str):
            problems.append(f"[{name}].{key} is {value!r}; expected a string")


def _check_parts(name, data, required, problems):
    """Check each ``[[name]]`` table: keys, material, and the required keys (with the
    number of components of each list; 0 for a scalar). Returns the list of tables."""
    parts = list(data.get(name, []))
    for k, p in enumerate(parts):
        _check_table(name, p, problems)
        if p.get("material") not in MATERIALS:
            problems.append(
                f"{name} {k}: material {p.get('material')!r}; known: {sorted(MATERIALS)}"
            )
        for key, n in required.items():
            if key not in p:
                problems.append(f"{name} {k}: {key} is missing")
            elif n and len(p[key]) != n:
                problems.append(f"{name} {k}: {key} needs {n} numbers")
    return parts


def load_scene(source):
    """A SceneDescription from TOML text or a path; raises SceneError listing every problem."""
    where = "load_scene()"
    text = source
    if isinstance(source, Path) or ("=" not in str(source)):
        where = f"load_scene({str(source)!r})"
        try:
            text = Path(source).read_text()
        except OSError as e:
            raise SceneError(where, [f"cannot read the file: {e.strerror}"]) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SceneError(where, [f"not valid TOML: {e}"]) from None
    problems = []
    for key in data:
        if key not in ("target", "plate", *_SCHEMA):
            problems.append(f"unknown key {key!r} at the top level")
    target = data.get("target")
    if not isinstance(target, str):
        problems.append("target is missing; expected a shipped target name such as 'oe_lrt'")
    else:
        try:
            load_target(target)
        except KeyError as e:
            problems.append(str(e).strip("'\""))
    cube = dict(data.get("cube", {}))
    _check_table("cube", cube, problems)
    if cube.get("kind", "solid_metal") not in KINDS:
        problems.append(f"[cube].kind is {cube['kind']!r}; expected one of {KINDS}")
    if cube.get("aperture", "circular") not in APERTURES:
        problems.append(f"[cube].aperture is {cube['aperture']!r}; expected one of {APERTURES}")
    laser = dict(data.get("laser", {}))
    _check_table("laser", laser, problems)
    sun = dict(data.get("sun", {}))
    _check_table("sun", sun, problems)
    panels = _check_parts("panel", data, {"centre_m": 3, "normal": 3, "size_m": 2}, problems)
    plate = data.get("plate")
    if plate is not None and plate not in MATERIALS:
        problems.append(f"plate is {plate!r}; expected a material, one of {sorted(MATERIALS)}")
    struts = _check_parts("strut", data, {"start_m": 3, "end_m": 3, "radius_m": 0}, problems)
    for k, p in enumerate(struts):
        if all(k_ in p for k_ in ("start_m", "end_m")) and p["start_m"] == p["end_m"]:
            problems.append(f"strut {k}: start_m and end_m are the same point")
    earth_ = data.get("earth")
    if earth_ is not None:
        earth_ = dict(earth_)
        _check_table("earth", earth_, problems)
        if len(earth_.get("nadir", [])) != 3:
            problems.append("[earth].nadir needs 3 numbers (toward the Earth's centre)")
        if "altitude_m" not in earth_:
            problems.append("[earth].altitude_m is missing")
        albedo = earth_.get("albedo", 0.0)
        if isinstance(albedo, int | float) and albedo > 1.0:
            problems.append(f"[earth].albedo is {earth_['albedo']!r}; expected 0-1")
    if problems:
        raise SceneError(where, problems)
    template = CornerCube(
        0.01,
        kind=cube.get("kind", "solid_metal"),
        aperture=cube.get("aperture", "circular"),
        metal=cube.get("metal", "Al"),
        glass=cube.get("glass", "fused_silica"),
        spread_alpha=float(cube.get("spread_alpha", 0.0)),
    )
    return SceneDescription(
        target=target,
        cube=template,
        laser_offset=tuple(laser.get("offset_m", (0.0, 0.03, 0.0))),
        laser_radius=float(laser.get("radius_m", 0.005)),
        laser_divergence=float(laser.get("divergence_rad", 0.14)),
        sun_direction=tuple(sun["direction"]) if "direction" in sun else None,
        sun_bandwidth_nm=float(sun.get("bandwidth_nm", 10.0)),
        panels=panels,
        plate=plate,
        struts=struts,
        earth=earth_,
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

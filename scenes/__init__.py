"""Scenes: what is out there (targets, reflectors, spacecraft, sun), as plain data.

Builders return :class:`MeshSpec` lists (vertices, triangles and a BSDF description) that
``avgsim.render`` turns into Mitsuba objects; this subpackage itself never imports Mitsuba.
Every optical constant is evaluated at the band by ``avgsim.optics.spectra``.
"""

from avgsim.scenes.cornercube import (
    APERTURES,
    KINDS,
    CornerCube,
    Laser,
    MeshSpec,
    cube_to_world,
    disc_emitter,
    effective_area_fraction,
    laser_radiance,
    tir_holds,
)
from avgsim.scenes.description import SceneDescription, SceneError, load_scene, single_reflector
from avgsim.scenes.spacecraft import (
    EARTH_ALBEDO,
    EARTH_RADIUS,
    MATERIALS,
    earth,
    material_bsdf,
    panel,
    strut,
    sun_emitter,
)
from avgsim.scenes.target import designed_cubes, spacecraft_face, target_design, target_meshes

__all__ = [
    "APERTURES",
    "EARTH_ALBEDO",
    "EARTH_RADIUS",
    "KINDS",
    "MATERIALS",
    "CornerCube",
    "Laser",
    "MeshSpec",
    "SceneDescription",
    "SceneError",
    "cube_to_world",
    "designed_cubes",
    "disc_emitter",
    "earth",
    "effective_area_fraction",
    "laser_radiance",
    "load_scene",
    "material_bsdf",
    "panel",
    "single_reflector",
    "spacecraft_face",
    "strut",
    "sun_emitter",
    "target_design",
    "target_meshes",
    "tir_holds",
]

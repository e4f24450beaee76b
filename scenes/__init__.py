"""Scenes: what is out there (targets, reflectors, spacecraft, sun), as plain data.

Builders return :class:`MeshSpec` lists (vertices, triangles and a BSDF description) that
``avgsim.render`` turns into Mitsuba objects; this subpackage itself never imports Mitsuba.
Every optical constant is evaluated at the band by ``avgsim.optics.spectra``.
"""

from avgsim._lazy import lazy_exports

# imported on first use (avgsim._lazy): the package's import costs nothing
__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "cornercube": (
            "APERTURES",
            "KINDS",
            "CornerCube",
            "Laser",
            "MeshSpec",
            "cube_to_world",
            "disc_emitter",
            "effective_area_fraction",
            "laser_radiance",
            "tir_holds",
        ),
        "description": (
            "SceneDescription",
            "SceneError",
            "load_scene",
            "single_reflector",
        ),
        "spacecraft": (
            "EARTH_ALBEDO",
            "EARTH_RADIUS",
            "MATERIALS",
            "earth",
            "material_bsdf",
            "panel",
            "strut",
            "sun_emitter",
        ),
        "target": (
            "designed_cubes",
            "spacecraft_face",
            "target_design",
            "target_meshes",
        ),
    },
)

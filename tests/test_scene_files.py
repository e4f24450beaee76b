"""Scene descriptions in TOML, and the single-reflector study scene."""

import numpy as np
import pytest

from avgsim.scenes import (
    EARTH_ALBEDO,
    EARTH_RADIUS,
    CornerCube,
    SceneError,
    load_scene,
    single_reflector,
)

GOOD = """
target = "oe_lrt"
plate = "black"

[cube]
kind = "solid_metal"
spread_alpha = 0.05

[laser]
offset_m = [0.0, 0.04, 0.0]

[sun]
direction = [0.3, -0.2, 1.0]

[[panel]]
material = "mli"
centre_m = [0.4, -0.8, 0.0]
normal = [-1.0, 0.0, 0.0]
size_m = [3.0, 2.0]

[[strut]]
material = "paint_white"
start_m = [0.3, -0.5, 0.5]
end_m = [1.5, -0.5, 0.5]
radius_m = 0.05

[earth]
nadir = [0.0, 0.0, 1.0]
altitude_m = 400e3
"""


def test_a_scene_file_builds_its_geometry(tmp_path):
    path = tmp_path / "scene.toml"
    path.write_text(GOOD)
    scene = load_scene(path)
    assert scene.target == "oe_lrt" and scene.cube.spread_alpha == 0.05
    assert scene.laser.offset_m == (0.0, 0.04, 0.0) and scene.sun_direction == (0.3, -0.2, 1.0)
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # 90 deg about z
    t = np.array([0.0, 0.0, 0.2])
    specs = scene.geometry(850.0, R, t)
    sphere = specs.pop()  # the Earth, a shape dict, comes last
    names = {s.name.split("_")[0] for s in specs}
    assert {"LRT1", "LRT2", "LRT3", "LRT4", "panel0", "plate", "strut0"} <= names
    np.testing.assert_allclose(  # the Earth's centre below the target, in the world
        sphere["center"], R @ [0.0, 0.0, EARTH_RADIUS + 400e3], rtol=1e-12
    )
    assert sphere["bsdf"]["reflectance"] == EARTH_ALBEDO[850.0]
    s0 = next(s for s in specs if s.name == "strut0")
    axis = R @ [1.2, 0.0, 0.0]  # the strut's run in the world
    along = (s0.vertices - (R @ [0.3, -0.5, 0.5] + t)) @ axis / 1.2**2
    assert set(np.round(along, 9)) == {0.0, 1.0}
    # the filter is evaluated at the band: the 808 nm window blocks
    front850 = next(s for s in specs if s.name == "LRT1_front")
    front808 = next(s for s in scene.geometry(808.0) if s.name == "LRT1_front")
    assert front850.bsdf["specular_transmittance"] > 0.9
    assert front808.bsdf["specular_transmittance"] < 0.01
    kw = scene.render_kwargs()
    assert kw["sun_direction"] == (0.3, -0.2, 1.0) and kw["lasers"].offset_m == (0.0, 0.04, 0.0)


def test_every_problem_is_listed():
    bad = GOOD.replace('kind = "solid_metal"', 'kind = "prism"\ncolour = "red"')
    bad = bad.replace('material = "mli"', 'material = "gold leaf"').replace(
        "size_m = [3.0, 2.0]", "size_m = [3.0]"
    )
    bad = bad.replace('target = "oe_lrt"', 'target = "death_star"\nwarp = 9')
    bad = bad.replace('plate = "black"', 'plate = "velvet"').replace("radius_m = 0.05", "")
    bad = bad.replace("altitude_m = 400e3", "albedo = 1.5")
    with pytest.raises(SceneError) as info:
        load_scene(bad)
    text = "\n".join(info.value.problems)
    for expected in (
        "kind is 'prism'",
        "unknown key 'colour'",
        "material is 'gold leaf'",
        "size_m needs 2 numbers",
        "no target 'death_star'",
        "unknown key 'warp'",
        "plate is 'velvet'",
        "strut[0].radius_m is missing",
        "earth.altitude_m is missing",
        "earth.albedo is 1.5",
    ):
        assert expected in text, expected
    with pytest.raises(SceneError, match="not valid TOML"):
        load_scene("target = [")
    with pytest.raises(SceneError, match="cannot read"):
        load_scene("/nonexistent/scene.toml")


@pytest.mark.parametrize(("tilt_deg", "azimuth_deg"), [(0.0, 0.0), (20.0, 35.0)])
def test_single_reflector_geometry(tilt_deg, azimuth_deg):
    cube = CornerCube(0.0127 / 2, kind="hollow", metal="Al")
    specs, R_ws, t_ws = single_reflector(cube, 25.0, np.radians(tilt_deg), np.radians(azimuth_deg))
    faces = [s for s in specs if s.name.startswith("face")]
    vertex = faces[0].vertices[0]  # the cube vertex is every face's first corner
    axis = -vertex / np.linalg.norm(vertex)  # from the vertex to the front-face centre (origin)
    line_of_sight = t_ws / np.linalg.norm(t_ws)
    assert np.degrees(np.arccos(axis @ line_of_sight)) == pytest.approx(tilt_deg, abs=1e-9)
    assert np.linalg.norm(vertex) == pytest.approx(cube.depth)
    assert R_ws @ [1.0, 0.0, 0.0] == pytest.approx([0.0, 0.0, -1.0])  # looking at the cube

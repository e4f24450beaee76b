"""The mounting plate behind a target's cubes: its place, and its sunlit radiance."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from avgsim.optics.camera import CameraModel
from avgsim.pipeline import load_target
from avgsim.render import render_pixels
from avgsim.render.build import scene_from_specs
from avgsim.scenes import MATERIALS, CornerCube, target_meshes
from helpers import TOL

R_WT = Rotation.from_euler("zyx", [20.0, -10.0, 5.0], degrees=True).as_matrix()
T_WT = np.array([0.1, -0.2, 0.05])


def meshes(target, band=850.0):
    cube = CornerCube(0.01, kind="hollow", band_nm=band)
    return target_meshes(target, cube, R_WT, T_WT, plate="black"), cube


def test_plate_lies_behind_every_cube_and_faces_the_sensor():
    target = load_target("oe_lrt")
    specs, _ = meshes(target)
    plate = next(m for m in specs if m.name == "plate")
    p_t = (plate.vertices - T_WT) @ R_WT  # back to the target frame
    cubes = np.concatenate([m.vertices for m in specs if m.name != "plate"])
    deepest = ((cubes - T_WT) @ R_WT)[:, 0].max()  # vertex of the deepest cube
    assert np.all(p_t[:, 0] > deepest) and np.all(p_t[:, 0] < deepest + 1e-3)
    a, b, c = plate.vertices[plate.faces[0]]
    n = np.cross(b - a, c - a)
    assert n @ (R_WT @ [-1.0, 0.0, 0.0]) > 0  # faces -X_target, toward the sensor
    lo, hi = p_t[:, 1:].min(axis=0), p_t[:, 1:].max(axis=0)
    r = target.reflector_diameter  # the front triangle's circumradius is twice its inradius
    assert np.all(target.p_target[:, 1:] > lo + r)
    assert np.all(target.p_target[:, 1:] < hi - r)


def test_sunlit_plate_is_lambertian_at_its_band_reflectance():
    """Sun straight onto the plate: L = rho E / pi, whatever the view angle."""
    target = load_target("oe_lrt")
    specs, _ = meshes(target)
    e_sun = 9.66
    x_t = R_WT @ [1.0, 0.0, 0.0]
    scene = scene_from_specs(
        specs,
        emitters={"sun": {"type": "directional", "direction": x_t.tolist(), "irradiance": e_sun}},
        integrator={"type": "path", "max_depth": 3},
    )
    # a camera 5 m out, looking down the target's +X at a patch of plate between cubes
    plate = next(m for m in specs if m.name == "plate")
    corner = plate.vertices[0] + 0.2 * (plate.vertices[2] - plate.vertices[0]) * 0.1
    R_ws = R_WT @ np.column_stack([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    cam = CameraModel.pinhole(3643.0)
    t_ws = corner - 5.0 * x_t
    L = render_pixels(
        scene,
        cam,
        np.array([[511.5, 511.5]] * 16),
        R_world_sensor=R_ws,
        t_world_sensor=t_ws,
        spp=64,
        seed=1,
    )
    rho = MATERIALS["black"][850.0]
    assert L.mean() == pytest.approx(rho * e_sun / np.pi, rel=TOL["sunlit_plate_rel"])

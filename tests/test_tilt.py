"""Tilt-angle limits: the TIR prediction against a ray trace, and a small study on renders."""

import math

import numpy as np
import pytest

from avgsim.calibration.tasks import tilted_pose
from avgsim.calibration.tilt import cube_limits, tilt_limits, tilt_study, tir_limit
from avgsim.render.build import scene_from_specs
from avgsim.render.specular import trace_specular
from avgsim.scenes import CornerCube, cube_to_world
from helpers import TOL

N_FUSED_SILICA_850 = 1.4525


def one_pass_fractions(poses, n_rays=20_000):
    """Fractions of parallel beams from the sensor's direction at ``poses`` ((tilt deg,
    azimuth deg) each) that a perfect-geometry, uncoated solid cube (oriented as on the
    targets) returns after exactly one pass: two front-face crossings and three face
    reflections, by Mitsuba's specular tracer, every beam in one call (its cost is mostly
    the kernels' compilation, the same for one beam or four)."""
    cube = CornerCube(0.01, kind="solid_tir", metal=None, aperture="circular")
    R_cube = cube_to_world(np.array([-1.0, 0.0, 0.0]))
    scene = scene_from_specs(cube.meshes(R_cube, np.zeros(3)))
    centre = R_cube @ (np.ones(3) / np.sqrt(3) * cube.depth)
    origins, directions = [], []
    for tilt_deg, azimuth_deg in poses:
        R, t = tilted_pose(1.0, tilt_deg, azimuth_deg)
        d = R.T @ t  # from the sensor toward the target, target frame
        d /= np.linalg.norm(d)
        e1 = np.cross(d, [0.0, 0.0, 1.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(d, e1)
        rng = np.random.default_rng(1)
        r = 0.8 * cube.radius * np.sqrt(rng.random(n_rays))
        a = 2 * np.pi * rng.random(n_rays)
        origins.append(
            centre + (r * np.cos(a))[:, None] * e1 + (r * np.sin(a))[:, None] * e2 - 0.05 * d
        )
        directions.append(np.broadcast_to(d, (n_rays, 3)))
    # six interactions: the pass's five and the one in which the ray leaves (a longer path
    # is never counted; each further bounce costs a larger compiled kernel)
    _, d_out, w, bounces = trace_specular(
        scene, np.concatenate(origins), np.concatenate(directions), max_bounces=6, seed=2
    )
    out = []
    for k, d in enumerate(directions):
        s = slice(k * n_rays, (k + 1) * n_rays)
        # straight back to float32 precision (TOL["retro_cos_float32"]: 64 roundoffs of
        # angle; trace_specular's directions are unit, so the cosine measures the angle alone)
        retro = (d_out[s] @ -d[0] > 1 - TOL["retro_cos_float32"]) & (bounces[s] == 5)
        out.append(float(np.mean(w[s] * retro)))
    return out


TIR_AZIMUTHS = (0.0, 90.0)


@pytest.fixture(scope="module")
def across_the_tir_limit():
    """{azimuth: (fraction 1 deg before the TIR limit, 1 deg after it)}, one trace."""
    poses = [
        (tir_limit(az, N_FUSED_SILICA_850) + step, az) for az in TIR_AZIMUTHS for step in (-1, 1)
    ]
    f = one_pass_fractions(poses)
    return {az: (f[2 * k], f[2 * k + 1]) for k, az in enumerate(TIR_AZIMUTHS)}


@pytest.mark.slow
@pytest.mark.xdist_group("tilt_tir_beams")
@pytest.mark.parametrize("azimuth", TIR_AZIMUTHS)
def test_tir_limit_is_where_the_traced_return_collapses(across_the_tir_limit, azimuth):
    limit = tir_limit(azimuth, N_FUSED_SILICA_850)
    assert 15.0 < limit < 30.0
    before, after = across_the_tir_limit[azimuth]
    assert before > 0.3  # still mostly total internal reflection
    # one face now leaks: the return collapses, by over 40% within 2 deg (measured: to 0.38
    # of itself at 0 deg azimuth, 0.48 at 90 deg, each fraction within ~0.003 for 20,000
    # rays; "below half" was met at 90 deg by 4%, three of those sigma)
    assert after < 0.6 * before


def test_predicted_limits():
    hollow = cube_limits("hollow", (0.0,))
    assert hollow["geometric"] == pytest.approx(math.degrees(math.atan(1 / math.sqrt(2))))
    solid = cube_limits("solid_metal", (0.0,))
    expected = math.degrees(math.asin(N_FUSED_SILICA_850 * math.sin(math.atan(2**-0.5))))
    assert solid["geometric"] == pytest.approx(expected, abs=TOL["cube_limit_deg"])
    assert solid["tir"] == {0.0: None}  # coated faces: no TIR limit
    tir = cube_limits("solid_tir", (0.0, 45.0, 90.0))["tir"]
    assert min(tir.values()) < 20.0 < max(tir.values())  # it depends on the azimuth


@pytest.mark.slow
def test_small_study_on_renders(tmp_path):
    from avgsim.sim.config import ApproachConfig

    # the optics alone (no sun, no face, one ray per pixel away from the spots, spot totals
    # to 8%): what the limits depend on, in a fraction of the render time. At 10 m, where
    # the LRT sets the laser energy and the SRT's peak stays far below full scale: at 5 m
    # the OCT puts the metal-backed SRT at 80% of it, and the uncoated cube, which loses
    # nothing to the coating, saturates on both sides of its TIR limit.
    res = tilt_study(
        tmp_path,
        ranges=(10.0,),
        cubes=("hollow", "solid_tir"),
        tilts_deg=(0.0, 22.5, 30.0, 40.0),
        tilt_azimuths_deg=(90.0,),
        config=ApproachConfig(sun=False, face="none", spp=1),
        spot_rel_error=0.08,
        workers=0,
    )
    lim, ds = res.limits, res.dataset
    sel = {"range_m": 10.0, "tilt_azimuth_deg": 90.0}
    # the hollow cube is lost before its active area vanishes at 35.26 deg
    assert float(lim.sel(cube="hollow", **sel)) < 35.26
    assert int(ds["success"].sel(cube="hollow", tilt_deg=40.0, **sel)) == 0
    # the uncoated cube's spot collapses across the TIR limit (26.2 deg at this azimuth)
    tir = res.predictions["solid_tir"]["tir"][90.0]
    assert 22.5 < tir < 30.0
    peak = ds["srt_peak_min_dn"].sel(cube="solid_tir", **sel)
    assert float(peak.sel(tilt_deg=30.0)) < 0.5 * float(peak.sel(tilt_deg=22.5))
    assert int(ds["success"].sel(tilt_deg=0.0).sum()) == 2
    for name in ("tilt.nc", "tilt.png", "signal.png", "summary.md"):
        assert (tmp_path / name).is_file()
    # the limit is read from the grid: the last tilt before the first failure
    ds = ds.copy(deep=True)
    ds["success"].loc[{"cube": "hollow", "tilt_deg": 22.5}] = 0
    assert float(tilt_limits(ds).sel(cube="hollow", **sel)) == 0.0


@pytest.mark.slow
def test_corner_cube_distortion_model_and_correction(tmp_path):
    """Solid metal-backed SRT cubes at 3 m: the rendered spots sit where the apparent-point
    model (Eckhardt 1971's lateral offset L cos(theta) tan(theta_r)) puts them, the fitted
    scale is 1 within 10%, and solving the pose from the apparent points instead of the
    face centres removes most of the range error at 20-30 deg tilt. (At 0 deg the model's
    offset is zero: such a pose adds nothing to the fitted scale, so the grid has none.)"""
    from avgsim.calibration.cube_distortion import distortion_study

    res = distortion_study(
        tmp_path, ranges=(3.0,), tilts_deg=(20.0, 30.0), tilt_azimuths_deg=(90.0,), workers=0
    )
    ds = res.dataset.sel(range_m=3.0, tilt_azimuth_deg=90.0)
    assert res.scale == pytest.approx(1.0, abs=TOL["distortion_scale_abs"])
    tilted = ds.sel(tilt_deg=[20.0, 30.0])
    assert np.all(tilted["offset_measured_mm"] > 1.5)  # millimetres: ~2 px at 3 m
    face = np.abs(tilted["range_error_face_rel"]).mean()
    corrected = np.abs(tilted["range_error_corrected_rel"]).mean()
    assert corrected < 0.5 * face
    for name in ("cornercube.nc", "cornercube.png", "summary.md"):
        assert (tmp_path / name).is_file()

"""Layer sets under the sun and the laser: band ratios and differencing of sunlit surfaces."""

import numpy as np
import pytest

from avgsim.optics import solar_irradiance
from avgsim.optics.camera import CameraModel
from avgsim.optics.imager import ImagerModel
from avgsim.pipeline import line_segments
from avgsim.render import read_layers, render_layers, write_layers
from avgsim.scenes import MATERIALS, panel
from helpers import TOL

R_LOOK_DOWN = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
CAM = CameraModel.default()
T_SENSOR = np.array([0.0, 0.0, 12.0])


def box(centre_world, half=20):
    """A pixel box around the image of a world point."""
    x, y = CAM.project(R_LOOK_DOWN.T @ (np.asarray(centre_world, float) - T_SENSOR))
    return (
        round(float(x)) - half,
        round(float(y)) - half,
        round(float(x)) + half,
        round(float(y)) + half,
    )


PAINT, MLI = box([-0.6, 0.0, 0.0]), box([0.6, 0.0, 0.0])


def region(b):
    return slice(b[1], b[3] + 1), slice(b[0], b[2] + 1)


def spacecraft(band):
    return [
        panel("paint", "paint_white", [-0.6, 0.0, 0.0], [0, 0, 1], (1.0, 2.0), band, up=(0, 1, 0)),
        panel("mli", "mli", [0.6, 0.0, 0.0], [0, 0, 1], (1.0, 2.0), band, up=(0, 1, 0)),
    ]


@pytest.fixture(scope="module")
def layers():
    sun = np.array([0.3, -0.2, -1.0])  # sunlight from above the panels, 18 deg off normal
    return render_layers(
        spacecraft,
        CAM,
        R_world_sensor=R_LOOK_DOWN,
        t_world_sensor=T_SENSOR,
        sun_direction=sun,
        spp=16,
        seed=2,
        rois=[PAINT, MLI],
    )


@pytest.mark.xdist_group("layers_sunlit_panels")
@pytest.mark.slow
def test_layer_set_is_linear_per_source_and_band(layers):
    assert set(layers) == {"laser.850", "laser.808", "sun.850", "sun.808"}
    for arr in layers.values():
        assert arr.shape == (1024, 1024) and arr.dtype == np.float32 and (arr >= 0).all()


@pytest.mark.xdist_group("layers_sunlit_panels")
@pytest.mark.slow
def test_sunlit_paint_follows_the_band_ratio_of_sun_and_reflectance(layers):
    # Paint is Lambertian: its sun radiance ratio between the bands is E850 rho850 /
    # (E808 rho808), with the E490 irradiance and the material's reflectances.
    paint = region(PAINT)
    ratio = layers["sun.850"][paint].mean() / layers["sun.808"][paint].mean()
    m = MATERIALS["paint_white"]
    expected = solar_irradiance(850.0) * m[850.0] / (solar_irradiance(808.0) * m[808.0])
    assert ratio == pytest.approx(expected, rel=TOL["band_ratio_rel"])


@pytest.mark.xdist_group("layers_sunlit_panels")
@pytest.mark.slow
def test_differencing_removes_the_sunlit_spacecraft(layers):
    """Composed into a pair with a strong sun and equal laser powers, the sunlit paint and
    MLI give no lit pixel at the Pixel Intensity Threshold: one camera behind one filter
    takes both exposures, so both see the same sunlight (through both bands) and fg - bg
    is at noise level, while the background laser nulls the laser light they scatter."""
    im = ImagerModel()
    # Exposure so that the brightest sunlit pixel (both bands) reaches half of full well.
    sun = sum(im.signal_electrons(layers[f"sun.{b}"], float(b), 1.0, CAM) for b in (808, 850))
    exposure = 0.5 * im.full_well / sun.max()
    fg, bg = im.frame_pair(layers, CAM, fg_power_w=1.0, bg_power_w=1.0, exposure_s=exposure, seed=3)
    for b in (PAINT, MLI):
        assert 20 < fg[region(b)].mean() < 250  # sunlit well above the noise, not saturated
        # the same sunlight in both frames: means equal to 1% of the signal
        signal = fg[region(b)].mean() - im.offset
        assert abs(fg[region(b)].mean() - bg[region(b)].mean()) < 0.01 * signal + 0.5
    assert line_segments(fg, bg, 12, rois=[PAINT, MLI]).size == 0


@pytest.mark.xdist_group("layers_sunlit_panels")
@pytest.mark.slow
def test_layers_round_trip_through_exr_with_their_provenance(layers, tmp_path):
    from avgsim.optics.camera import CameraModel as CM
    from avgsim.render import render_metadata, use_variant

    meta_in = render_metadata(
        camera=CAM,
        R_world_sensor=R_LOOK_DOWN,
        t_world_sensor=T_SENSOR,
        spp=16,
        seed=2,
        variant=use_variant(),
    )
    write_layers(tmp_path / "layers.exr", layers, metadata=meta_in)
    back, meta = read_layers(tmp_path / "layers.exr")
    for k in layers:
        np.testing.assert_array_equal(back[k], layers[k])
    assert meta["spp"] == 16 and meta["seed"] == 2 and meta["variant"] == "llvm_ad_mono"
    np.testing.assert_array_equal(meta["R_world_sensor"].reshape(3, 3), R_LOOK_DOWN)
    # the camera model can be rebuilt from the file alone
    cam = CM(
        meta["lensmodel"],
        meta["intrinsics"],
        imagersize=tuple(int(v) for v in meta["imagersize"]),
        R_camera_sensor=meta["R_camera_sensor"].reshape(3, 3),
        f_number=meta["f_number"],
        focus_distance=meta["focus_distance"],
        pixel_pitch=meta["pixel_pitch"],
    )
    q = np.array([[10.0, 900.0]])
    np.testing.assert_allclose(cam.unproject(q), CAM.unproject(q), atol=TOL["roundoff_long"])
    assert meta["avgsim_version"] != "not installed"


@pytest.mark.slow
def test_scenes_reused_across_poses_render_what_fresh_scenes_do():
    """LayerScenes keeps one scene per band and moves the laser (its disc and the windows'
    near-field aim) to each new pose: at a second pose, the reused scenes must render what
    scenes built there render, for both lasers' layers, the spots' adaptive sampling and the
    sun's layers (bit for bit: the same rays meet the same triangles); and the first pose's
    scene, left where it was, must not."""
    from avgsim.calibration.tasks import tilted_pose
    from avgsim.pipeline.attitude import invert_pose
    from avgsim.pipeline.iload import default_iload
    from avgsim.render.layers import LayerScenes
    from avgsim.render.trace import render_image
    from avgsim.sim.config import ApproachConfig
    from avgsim.sim.description import iload_camera
    from avgsim.sim.truth import spot_boxes

    il = default_iload()
    geometry = ApproachConfig(face="none").geometry()
    cam = iload_camera(il)
    sun = np.array([0.2, -0.5, 0.8])
    first, second = tilted_pose(6.0, 4.0, 30.0, 10.0), tilted_pose(3.0, 9.0, 200.0, -25.0)

    def render(scenes, pose):
        R_ws, t_ws = invert_pose(*pose)
        boxes = spot_boxes(il, *pose)
        kw = dict(R_world_sensor=R_ws, t_world_sensor=t_ws, spp=4, seed=11, rois=boxes)
        return render_layers(geometry, cam, sun_direction=sun, spots=boxes, scenes=scenes, **kw), kw

    reused = LayerScenes(geometry, sun_direction=sun)
    render(reused, first)
    stale_scene = reused._laser[850.0][0]
    again, kw = render(reused, second)
    fresh, _ = render(LayerScenes(geometry, sun_direction=sun), second)
    assert set(again) == set(fresh) == {"laser.850", "laser.808", "sun.850", "sun.808"}
    for name in fresh:
        assert fresh[name].max() > 0
        np.testing.assert_array_equal(again[name], fresh[name])  # the same rays and hits
    # the control: the laser's scene of the first pose (moved back there), at the second
    reused.laser(850.0, *invert_pose(*first))
    stale = render_image(stale_scene, cam, **kw)
    lit = fresh["laser.850"] > 0.1 * fresh["laser.850"].max()
    assert (
        np.abs(stale[lit] - fresh["laser.850"][lit]).mean() > 0.05 * fresh["laser.850"][lit].mean()
    )

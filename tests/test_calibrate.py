"""The calibration campaign (calibration.calibrate, `avgsim calibrate`): every stage's
product in one ILOAD, its read-backs, resuming, and what it refuses (docs/calibrate.md).

One small campaign (drawn board, one range per corner-cube study, a three-range OCT, no sun)
serves the module; the figures are checked against truths of their own: the lens the
description renders with, the cubes as built (apparent depth L / n), and each stage's own
product file."""

import dataclasses
import json
import zlib

import numpy as np
import pytest

from avgsim.calibration.calibrate import STAGES, CalibrationError, CalibrationPlan, calibrate
from avgsim.pipeline.iload import Iload
from avgsim.sim.config import ApproachConfig
from avgsim.sim.description import default_sensor, load_sensor
from helpers import TOL

SENSOR = default_sensor()
CONFIG = ApproachConfig(sun=False, face="none", spp=1, spot_rel_error=0.08)
PLAN = CalibrationPlan(
    lens_board="drawn",
    lens_frames=8,
    oct_ranges=(5.0, 20.0, 60.0),
    oct_validation_poses=2,
    oct_size_tilt_azimuths_deg=(45.0,),
    oct_sun_phases_deg=(),  # the scene's sun alone (no sun here: a phase would not matter)
    oct_signal_rel_error=0.08,
    srt_ranges=(3.0,),
    lrt_ranges=(20.0,),
    cube_tilts_deg=(20.0,),
    cube_tilt_azimuths_deg=(90.0,),
    centroid_ranges=(40.0,),  # the LRT alone (the SRT is searched below 30 m)
    centroid_draws=4,
    centroid_renders=1,
)


# The checks on one small campaign share it (a module fixture); their xdist_group keeps
# them on one worker, so that it runs once (--dist loadgroup).
on_the_campaign = pytest.mark.xdist_group("calibrate_campaign")


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """One small campaign: (its folder, the CalibrationResult, the progress messages)."""
    return run_campaign(tmp_path_factory.mktemp("calibrate") / "campaign")


def run_campaign(out):
    messages = []
    result = calibrate(
        out,
        sensor=SENSOR,
        config=CONFIG,
        plan=PLAN,
        workers=0,
        progress=lambda stage, m: messages.append((stage, m)),
    )
    return out, result, messages


@pytest.mark.slow
@on_the_campaign
def test_the_calibrated_iload_carries_every_stage(campaign):
    out, result, messages = campaign
    il = result.iload
    assert [s for s, m in messages if m == "running"] == list(STAGES) and result.resumed == ()
    stage = {s: Iload.from_toml(out / s / name) for s, name in _PRODUCTS.items()}
    assert il.imager == stage["lens"].imager
    assert il.oct == stage["oct"].oct
    for role in ("srt", "lrt"):
        made = getattr(stage[f"cornercube-{role}"], role)
        assert getattr(il, role).apparent_depth_m == made.apparent_depth_m
        assert getattr(il, role).refractive_index == made.refractive_index
        # the rest of the target is the description's (its Target Matrix, limits, triples)
        plain = {"apparent_depth_m": 0.0, "refractive_index": 1.5}
        assert dataclasses.replace(getattr(il, role), **plain) == dataclasses.replace(
            getattr(SENSOR.iload, role), **plain
        )
    assert il.range_gate == SENSOR.iload.range_gate and il.rows == SENSOR.iload.rows
    # the centroid stage's correction: the LRT measured at 40 m, the SRT not searched there
    assert il.centroid == stage["centroid"].centroid and il.centroid
    assert sorted(il.centroid) == ["lrt"] and il.centroid["lrt"].range_m.tolist() == [40.0]


@pytest.mark.slow
@on_the_campaign
def test_its_figures_against_the_truths_behind_them(campaign):
    """The lens fit against the pinhole the description renders with (FL 3643 px, centre
    511.5: 0.05% and 0.05 px), each target's apparent depth against its cubes as built
    (L / n of the description's cube: the study's scale k within 3% of 1)."""
    from avgsim.scenes import CornerCube

    il = campaign[1].iload
    assert il.imager.fl == pytest.approx(SENSOR.camera.fl, rel=TOL["campaign_fl_rel"])
    assert il.imager.x0 == pytest.approx(511.5, abs=TOL["campaign_centre_px"])
    assert il.imager.y0 == pytest.approx(511.5, abs=TOL["campaign_centre_px"])
    for role in ("srt", "lrt"):
        built = SENSOR.targets[role].target
        cube = CornerCube(0.5 * built.reflector_diameter, kind=CONFIG.cube)
        k = getattr(il, role).apparent_depth_m / cube.depth
        assert k == pytest.approx(1.0, abs=TOL["campaign_depth_scale_abs"]), (role, k)


@pytest.mark.slow
@on_the_campaign
def test_the_products_read_back_and_upload(campaign):
    """TOML and binary read back to the ILOAD; the self-contained sensor.toml flies it; the
    binary uploads through Maintenance and activates on reset."""
    from avgsim.pipeline import messages as msg
    from avgsim.pipeline.sensor import Sensor

    out, result, _ = campaign
    il = result.iload
    assert Iload.from_toml(out / "iload_calibrated.toml") == il
    image = (out / "iload_calibrated.bin").read_bytes()
    assert Iload.from_bytes(image) == il
    assert load_sensor(str(out / "sensor.toml")).iload == il
    header = (out / "iload_calibrated.toml").read_text().split("\n[", 1)[0]
    for what in ("lens/", "oct/", "cornercube-srt/", "cornercube-lrt/", "versions:"):
        assert what in header
    s = Sensor(SENSOR.iload)
    s.command(msg.MaintenanceCommand())
    for off in range(0, len(image), 256):
        s.command(msg.UploadChunkCommand(offset=off, data=image[off : off + 256]))
    end = s.command(msg.UploadEndCommand(length=len(image), crc32=zlib.crc32(image)))
    assert isinstance(end, msg.AckResponse)
    assert isinstance(s.command(msg.ResetCommand(scope=0)), msg.AckResponse)
    assert s.iload == il


@pytest.mark.slow
@on_the_campaign
def test_a_finished_campaign_resumes_and_a_changed_one_is_refused(campaign, tmp_path):
    out, result, _ = campaign
    again = calibrate(out, sensor=SENSOR, config=CONFIG, plan=PLAN, workers=0)
    assert again.resumed == STAGES and again.iload == result.iload
    changed = CalibrationPlan(**{**_fields(PLAN), "lrt_ranges": (25.0,)})
    before = (out / "cornercube-lrt" / "stage.json").read_text()
    with pytest.raises(CalibrationError, match=r"cornercube-lrt was made with other settings"):
        calibrate(out, sensor=SENSOR, config=CONFIG, plan=changed, workers=0)
    assert (out / "cornercube-lrt" / "stage.json").read_text() == before  # nothing lost
    # a folder that is not a campaign's stage is not written into
    (tmp_path / "lens").mkdir()
    (tmp_path / "lens" / "notes.txt").write_text("mine")
    with pytest.raises(CalibrationError, match=r"lens holds files but no stage.json"):
        calibrate(tmp_path, sensor=SENSOR, config=CONFIG, plan=PLAN, workers=0)
    assert (tmp_path / "lens" / "notes.txt").read_text() == "mine"


@pytest.mark.slow
@on_the_campaign
def test_a_damaged_stage_product_is_named(campaign, tmp_path):
    """A stage whose product no longer reads is refused with the file and the ILOAD's
    problem, and the campaign's own products are not rewritten."""
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(campaign[0], out)
    product = out / "oct" / "iload_oct.toml"
    product.write_text(product.read_text().replace("[oct]", "[oct]\nrange_m = 3", 1))
    before = (out / "iload_calibrated.toml").read_text()
    with pytest.raises(CalibrationError, match=r"the oct stage's .*iload_oct.toml"):
        calibrate(out, sensor=SENSOR, config=CONFIG, plan=PLAN, workers=0)
    assert (out / "iload_calibrated.toml").read_text() == before


@pytest.mark.slow
@on_the_campaign
def test_an_interrupted_stage_runs_again_and_a_stranger_record_is_refused(campaign, tmp_path):
    """A stage recorded as not done (the run stopped inside it) is run again, not read
    back; a stage.json that is not a stage record is refused with what is expected."""
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(campaign[0], out)
    record = out / "cornercube-lrt" / "stage.json"
    data = json.loads(record.read_text())
    record.write_text(json.dumps({**data, "done": False}))
    messages = []
    again = calibrate(
        out, sensor=SENSOR, config=CONFIG, plan=PLAN, workers=0,
        progress=lambda stage, m: messages.append((stage, m)),
    )  # fmt: skip
    assert [s for s, m in messages if m == "running"] == ["cornercube-lrt"]
    assert again.iload == campaign[1].iload  # the same seeds, the same fit
    assert json.loads(record.read_text())["done"] is True
    record.write_text("[1, 2]")
    with pytest.raises(CalibrationError, match=r"stage.json is not a stage record.*remove"):
        calibrate(out, sensor=SENSOR, config=CONFIG, plan=PLAN, workers=0)


def test_hollow_cubes_and_the_order_of_a_grid():
    with pytest.raises(CalibrationError, match=r"calibrate\(\): the scene's cubes are hollow"):
        calibrate("unused", sensor=SENSOR, config=ApproachConfig(cube="hollow"), plan=PLAN)
    a = CalibrationPlan(**{**_fields(PLAN), "oct_ranges": (60.0, 5.0, 20.0)})
    assert a.stage_settings("oct") == PLAN.stage_settings("oct")


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"lens_board": "painted"}, "lens_board is 'painted'"),
        ({"lens_frames": 2}, "lens_frames is int 2"),
        ({"oct_ranges": (5.0, 20.0)}, "at least three"),
        ({"srt_ranges": (3.0, -1.0)}, "srt_ranges is"),
        ({"oct_max_tilt_deg": 75.0}, "oct_max_tilt_deg is 75.0"),
        ({"cube_tilts_deg": ()}, "cube_tilts_deg is"),
        ({"cube_tilts_deg": (95.0,)}, "tilts from 0 to below 90"),
        ({"seed": -1}, "seed is int -1"),
        ({"lrt_ranges": (float("inf"),)}, "lrt_ranges is"),
    ],
)
def test_a_bad_plan_is_refused_whole(change, message):
    with pytest.raises(CalibrationError, match=r"CalibrationPlan\(\): .*" + message):
        CalibrationPlan(**{**_fields(PLAN), **change})


def test_stage_settings_are_plain_data():
    for stage in STAGES:
        assert json.loads(json.dumps(PLAN.stage_settings(stage))) == PLAN.stage_settings(stage)
    assert np.all(np.diff(CalibrationPlan().oct_ranges) > 0)  # the default table's ranges


_PRODUCTS = {
    "centroid": "iload_centroid.toml",
    "lens": "iload_lens.toml",
    "oct": "iload_oct.toml",
    "cornercube-srt": "iload_cornercube.toml",
    "cornercube-lrt": "iload_cornercube.toml",
}


def _fields(plan):
    return {f.name: getattr(plan, f.name) for f in dataclasses.fields(plan)}

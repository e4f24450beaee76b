"""ILOAD: TOML and binary round trips, validation, OCT interpolation, ROI margin."""

import dataclasses
import math
import re
import zlib

import numpy as np
import pytest

from avgsim.pipeline import load_target
from avgsim.pipeline.iload import Iload, IloadError, default_iload, roi_margin_px
from avgsim.pipeline.oct import OCT_COLUMNS, OpticalCalibrationTable


def test_default_iload_round_trips_through_toml_and_binary(tmp_path):
    il = default_iload()
    assert Iload.from_toml(il.to_toml()) == il
    path = tmp_path / "iload.toml"
    path.write_text(il.to_toml())
    assert Iload.from_toml(path) == il
    image = il.to_bytes()
    assert Iload.from_bytes(image) == il
    # the shipped matrices, flown with their corner-cube correction (docs/distortion.md)
    for role in ("srt", "lrt"):
        t = getattr(il, role)
        plain = dataclasses.replace(t, apparent_depth_m=0.0, refractive_index=1.0)
        assert plain == load_target(f"oe_{role}") and t.apparent_depth_m > 0


def test_binary_image_rejects_corruption_and_truncation():
    image = bytearray(default_iload().to_bytes())
    with pytest.raises(IloadError, match="CRC-32 mismatch"):
        Iload.from_bytes(image[:-10] + image[-4:])
    flipped = bytearray(image)
    flipped[40] ^= 0xFF
    with pytest.raises(IloadError, match="CRC-32 mismatch"):
        Iload.from_bytes(flipped)
    with pytest.raises(IloadError, match="truncated"):
        Iload.from_bytes(image[:6])
    bad_magic = b"XXXX" + bytes(image[4:-4])
    with pytest.raises(IloadError, match="magic"):
        Iload.from_bytes(bad_magic + zlib.crc32(bad_magic).to_bytes(4, "little"))


def _table(**changes):
    r = [1.0, 10.0, 100.0]
    cols = {k: [1.0, 2.0, 3.0] for k in OCT_COLUMNS}
    cols |= {
        "threshold_dn": [10.0, 12.0, 14.0],
        "srt_spot_max": [50.0, 50, 50],
        "lrt_spot_max": [80.0, 80, 80],
    }
    cols |= {k: v for k, v in changes.items() if k in OCT_COLUMNS}
    return OpticalCalibrationTable(changes.get("range_m", r), cols)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"range_m": [1.0, 10.0, 10.0]}, "not strictly increasing"),
        ({"fg_power_w": [1.0, 0.0, 3.0]}, "fg_power_w: values must be > 0"),
        ({"exposure_s": [1.0, -2.0, 3.0]}, "exposure_s: values must be > 0"),
        ({"threshold_dn": [10.0, 300.0, 14.0]}, "threshold_dn: values must be in 0-255"),
        ({"srt_spot_min": [1.0, 60.0, 1.0]}, r"srt_spot_min > srt_spot_max at 10.0 m"),
        ({"bg_power_w": [1.0, 2.0]}, "bg_power_w has 2 entries; expected 3"),
    ],
)
def test_each_problem_gets_its_own_message(changes, message):
    with pytest.raises(IloadError, match=message):
        default_iload().replace(oct=_table(**changes))


def test_all_problems_are_listed_at_once():
    text = default_iload().to_toml()
    text = text.replace("range_gate = 0.25", "range_gate = 0.25\nwarp_drive = 9")
    # the first entries of two OCT columns made invalid, whatever the shipped values
    text = re.sub(r"threshold_dn = \[[0-9.e+-]+", "threshold_dn = [-5.0", text)
    text = re.sub(r"fg_power_w = \[[0-9.e+-]+", "fg_power_w = [0.0", text)
    text = text.replace("p_target = [[0.1, 0.0, -0.075]", "p_target = [[0.1, 0.0, 0.0]", 1)
    text = text.replace(
        "[0.1, -0.065, 0.045], [0.1, 0.08, 0.04], [0.0, 0.0, 0.0]]",
        "[0.1, 0.0, 0.1], [0.1, 0.0, 0.2], [0.1, 0.0, 0.3]]",
    )
    with pytest.raises(IloadError) as info:
        Iload.from_toml(text)
    problems = info.value.problems
    assert any("unknown key 'warp_drive'" in p for p in problems)
    assert any("threshold_dn" in p for p in problems)
    assert any("fg_power_w" in p for p in problems)
    assert any("collinear" in p for p in problems)
    assert len(problems) == 4


def test_unreadable_sources_are_named(tmp_path):
    with pytest.raises(IloadError, match="cannot read the file"):
        Iload.from_toml(tmp_path / "missing.toml")
    with pytest.raises(IloadError, match="not valid TOML"):
        Iload.from_toml("name = [unclosed\n")


def test_linear_oct_interpolates_like_np_interp_and_clamps():
    il = default_iload()
    o = il.oct
    r = np.array([0.5, 1.0, 2.0, 7.5, 60.0, 300.0, 400.0])
    for k in OCT_COLUMNS:
        np.testing.assert_allclose(o.column(k, r), np.interp(r, o.range_m, o.columns[k]))
    s = il.settings(2.0)
    assert s.threshold_dn == round(np.interp(2.0, o.range_m, o.columns["threshold_dn"]))
    assert isinstance(s.srt_spot_min, int)


def test_dart_style_piecewise_polynomial_oct():
    # Two second-order pieces split at 100 m (seed 002, DART).
    lo, hi = [1e-4, 0.01, 0.5], [2e-5, 0.02, 1.0]
    polys = {k: np.array([lo, hi]) for k in OCT_COLUMNS}
    cols = {k: np.ones(3) for k in OCT_COLUMNS}
    o = OpticalCalibrationTable([1.0, 100.0, 300.0], cols, "piecewise_polynomial", polys, 100.0)
    assert o.column("exposure_s", 50.0) == pytest.approx(1e-4 * 2500 + 0.5 + 0.5)
    assert o.column("exposure_s", 200.0) == pytest.approx(2e-5 * 40000 + 4.0 + 1.0)
    il = default_iload().replace(oct=o)
    assert Iload.from_toml(il.to_toml()) == il
    assert Iload.from_bytes(il.to_bytes()) == il


def test_columns_without_a_polynomial_stay_tabulated():
    polys = {"exposure_s": np.array([[0.0, 1e-4, 0.0], [0.0, 1e-4, 0.0]])}
    cols = {k: np.array([10.0, 20.0, 40.0]) for k in OCT_COLUMNS}
    o = OpticalCalibrationTable([1.0, 100.0, 300.0], cols, "piecewise_polynomial", polys, 100.0)
    assert o.column("exposure_s", 50.0) == pytest.approx(5e-3)
    assert o.column("srt_spot_max", 50.0) == pytest.approx(10.0 + 10.0 * 49.0 / 99.0)
    il = default_iload().replace(oct=o)
    assert Iload.from_toml(il.to_toml()) == il
    assert Iload.from_bytes(il.to_bytes()) == il  # NaN rows mark the tabulated columns
    with pytest.raises(IloadError, match="needs at least one"):
        default_iload().replace(oct=OpticalCalibrationTable(
            [1.0, 100.0], {k: np.ones(2) for k in OCT_COLUMNS}, "piecewise_polynomial", {}
        ))  # fmt: skip


def test_roi_margin_derivation():
    tbav = math.radians(2.0)
    # sqrt(2) FL tan(TBAV dt): 17 px for seed 002's value needs FL <= 3443 px at 10 Hz.
    assert roi_margin_px(3440.0, tbav, 0.1) == 17
    assert roi_margin_px(3643.0, tbav, 0.1) == 18
    assert roi_margin_px(3643.0, tbav, 0.2) == 36
    assert default_iload().roi_margin_px == roi_margin_px(3643.0, tbav, 0.1)


def test_range_rules():
    il = default_iload()
    assert il.targets_to_search(50.0) == ("lrt",)
    assert il.targets_to_search(5.0) == ("srt",)
    assert il.targets_to_search(15.0) == ("srt", "lrt")

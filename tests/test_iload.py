"""ILOAD: TOML and binary round trips, validation, OCT interpolation, ROI margin, and the
hardened loaders.

A bad ILOAD gets an IloadError naming what was wrong and what is expected: TOML types and
binary widths are checked at load time. The property tests mutate the shipped ILOADs (their
TOML and their binary image) and judge each outcome by the rules restated here (the type
classes of the shipped ILOAD's values), not by the loaders themselves.
"""

import dataclasses
import math
import re
import struct
import tomllib
import zlib
from importlib import resources

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from avgsim.pipeline import CentroidCorrection, GridCorrection, load_target
from avgsim.pipeline.iload import Iload, IloadError, default_iload, roi_margin_px
from avgsim.pipeline.oct import OCT_COLUMNS, OpticalCalibrationTable
from helpers import PROPERTY, at_path, is_integer, mangle, nested, toml_text

SHIPPED = {
    name: resources.files("avgsim.pipeline").joinpath(f"data/{name}").read_text()
    for name in ("iload_oe.toml", "iload_spots.toml")
}


def grid_iload(shape=(6, 7), seed=0):
    """The default ILOAD flying a grid correction (eq 4) of random control points."""
    il = default_iload()
    dx, dy = np.random.default_rng(seed).normal(0.0, 0.3, (2, *shape))
    grid = GridCorrection(-512.0, -512.0, 1024.0 / (shape[1] - 3), dx, dy)
    return il.replace(imager=dataclasses.replace(il.imager, correction=grid))


def centroid_iload(seed=0):
    """The default ILOAD with centroid corrections of random coefficients for both targets."""
    rng = np.random.default_rng(seed)
    corrections = {
        "srt": CentroidCorrection([1.5, 5.0, 10.0], *rng.normal(0, 0.02, (2, 3, 5))),
        "lrt": CentroidCorrection([10.0, 300.0], *rng.normal(0, 0.02, (2, 2, 3)), [0.0, 0.3]),
    }
    return default_iload().replace(centroid=corrections)


#: The images the mangling tests start from: the shipped ILOADs, one with a grid and one
#: with centroid corrections
IMAGES = {name: Iload.from_toml(text) for name, text in SHIPPED.items()} | {
    "grid": grid_iload((5, 5)),
    "centroid": centroid_iload(),
}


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


def test_grid_correction_round_trips_through_toml_and_binary(tmp_path):
    il = grid_iload()
    assert Iload.from_toml(il.to_toml()) == il
    assert Iload.from_bytes(il.to_bytes()) == il
    assert il != default_iload() and il != grid_iload(seed=1)
    # the image carries every control point once per axis, as float64, after its header
    assert len(il.to_bytes()) == len(default_iload().to_bytes()) + 3 * 8 + 2 * 2 + 2 * 6 * 7 * 8
    # the corrections are what eqs 3-5 fly: identical Az/El from either form
    from avgsim.pipeline import xy_to_azel

    back = Iload.from_bytes(il.to_bytes())
    q = np.random.default_rng(2).uniform(0, 1023, (2, 100))
    np.testing.assert_array_equal(xy_to_azel(*q, back.imager), xy_to_azel(*q, il.imager))


def test_centroid_correction_round_trips_through_toml_and_binary():
    il = centroid_iload()
    assert Iload.from_toml(il.to_toml()) == il and Iload.from_bytes(il.to_bytes()) == il
    assert il != default_iload() and il != centroid_iload(seed=1)
    one = default_iload().replace(centroid={"lrt": il.centroid["lrt"]})
    assert Iload.from_bytes(one.to_bytes()) == one and one != il
    # the image: a count byte, then per target its role, shape and float64 rows (range,
    # coefficients, fit width)
    n = len(default_iload().replace(centroid={}).to_bytes())
    assert len(il.to_bytes()) == n + 2 * 4 + 8 * (3 * 12 + 2 * 8)
    assert Iload.from_toml(il.to_toml()).centroid["lrt"].fit_width_px.tolist() == [0.0, 0.3]
    # a table without fit widths writes none: eqs 1-2 at every row
    assert (
        "fit_width_px" in il.to_toml()
        and "fit_width_px" not in one.replace(centroid={"srt": il.centroid["srt"]}).to_toml()
    )


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda c: c["lrt"].pop("x"), "centroid.lrt.x is missing"),
        (lambda c: c["lrt"].update(range_m=[300.0, 10.0]), "not strictly increasing"),
        (lambda c: c["srt"].update(y=[[0.0] * 5] * 2), "y has shape \\(2, 5\\); expected \\(3"),
        (lambda c: c["srt"].update(x=[[0.0, 1.5, 0, 0, 0]] * 3), "above 1.0 px"),
        (lambda c: c.update(pole={}), "unknown key 'pole' in \\[centroid\\]"),
        (lambda c: c["lrt"].update(z=1), "unknown key 'z' in \\[centroid.lrt\\]"),
        (lambda c: c["lrt"].update(x="table"), "centroid.lrt.x is str"),
        (lambda c: c["lrt"].update(fit_width_px=[0.3]), "fit_width_px has shape \\(1,\\)"),
        (lambda c: c["lrt"].update(fit_width_px=[0.3, -0.1]), "widths of 0 \\(eqs 1-2\\)"),
        (lambda c: c["lrt"].update(fit_width_px=[0.3, 5.0]), "up to 2.0 px"),
    ],
)
def test_a_bad_centroid_correction_is_refused_with_its_reason(change, message):
    data = centroid_iload().to_dict()
    change(data["centroid"])
    with pytest.raises(IloadError, match=message):
        Iload.from_dict(data)


def test_older_images_still_load():
    # versions 2 and 3 differ from 4 only where 4 adds: a version-3 image of an ILOAD with
    # no grid and no centroid correction is the version-4 image with its version field
    # changed and the corrections' count byte left out
    for il in (default_iload().replace(centroid={}), IMAGES["iload_spots.toml"]):
        body = bytearray(il.to_bytes()[:-5])  # less the centroid corrections' count (0)
        body[4:6] = struct.pack("<H", 3)
        assert Iload.from_bytes(bytes(body) + struct.pack("<I", zlib.crc32(body))) == il
    # version 4 has the centroid rows without their fit widths: eqs 1-2 at every row
    il = centroid_iload().replace(centroid={"srt": centroid_iload().centroid["srt"]})
    c = il.centroid["srt"]
    body = bytearray(il.to_bytes()[:-4])
    body[4:6] = struct.pack("<H", 4)
    body = body[: len(body) - 8 * c.range_m.size]  # the widths are the image's last rows
    back = Iload.from_bytes(bytes(body) + struct.pack("<I", zlib.crc32(body)))
    assert back == il and not back.centroid["srt"].fits
    body = bytearray(grid_iload().to_bytes()[:-4])  # a grid needs version 4
    body[4:6] = struct.pack("<H", 3)
    with pytest.raises(IloadError, match="correction kind byte 2"):
        Iload.from_bytes(bytes(body) + struct.pack("<I", zlib.crc32(body)))


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda c: c.pop("dy"), "imager.correction.dy is missing"),
        (lambda c: c.update(dx=[[0.0] * 7] * 5 + [[0.0] * 6]), "dx has rows of different"),
        (lambda c: c.update(dx=[[0.0] * 3] * 3, dy=[[0.0] * 3] * 3), "at least 4 x 4"),
        (lambda c: c.update(dx=[[0.0] * 6] * 6), "expected the same grid"),
        (lambda c: c.update(dx=[[float("nan")] * 7] * 6), "dx has an entry at \\[0, 0\\]"),
        (lambda c: c.update(step=0.0), "imager.correction.step is 0.0; expected > 0"),
        (lambda c: c.update(k1=0.1), "unknown key 'k1' in \\[imager.correction\\]"),
        (lambda c: c.update(dx="grid.bin"), "dx is str"),
    ],
)
def test_a_bad_grid_correction_is_refused_with_its_reason(change, message):
    data = grid_iload().to_dict()
    change(data["imager"]["correction"])
    with pytest.raises(IloadError, match=message):
        Iload.from_dict(data)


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


# -- defect 3: ILOAD TOML types and binary widths checked at load time -----------------------------


def _mutated(path, value, name="iload_spots.toml"):
    data = tomllib.loads(SHIPPED[name])
    at_path(data, path[:-1])[path[-1]] = value
    return toml_text(data)


def test_the_test_writer_writes_the_shipped_iloads():
    for text in SHIPPED.values():
        assert Iload.from_toml(toml_text(tomllib.loads(text))) == Iload.from_toml(text)


TOML_DEFECTS = [
    (("name",), 5, r"name is int 5; expected a string"),
    (("parameters", "rows"), 2**63, r"parameters\.rows is int 9223372036854775808; expected an "
                                    r"integer in \[1, 8192\]"),
    (("parameters", "cols"), 8193, r"parameters\.cols is int 8193; expected an integer in "
                                   r"\[1, 8192\]"),
    (("parameters", "max_spots"), -(2**70), r"parameters\.max_spots is int -11805916207174113034"),
    (("parameters", "tbav_rad_s"), True, r"parameters\.tbav_rad_s is bool True; expected a finite"),
    (("parameters", "confidence_cycles"), 5.0, r"parameters\.confidence_cycles is float 5\.0; exp"),
    (("parameters", "range_gate"), math.nan, r"parameters\.range_gate is nan; expected a finite n"),
    (("parameters",), [1, 2], r"parameters is list \[1, 2\]; expected a table"),
    (("imager", "fl"), "3643", r"imager\.fl is str '3643'; expected a finite number"),
    (("imager", "x0"), [511.5], r"imager\.x0 is list \[511\.5\]; expected a finite number"),
    (("imager", "correction"), 5, r"imager\.correction is int 5; expected a table"),
    (("imager", "correction", "kind"), ["radial"], r"imager\.correction\.kind is list \['radial'"),
    (("imager", "correction", "k1"), 0.1, r"unknown key 'k1' in \[imager\.correction\]"),
    (("targets", "srt", "name"), 7, r"targets\.srt\.name is int 7; expected a string"),
    (("targets", "srt", "description"), "a\0b", r"targets\.srt\.description contains '\\x00'; e"),
    (("targets", "srt", "names"), "ABCD", r"targets\.srt\.names is str 'ABCD'; expected a list o"),
    (("targets", "srt", "names", 2), 3, r"targets\.srt\.names\[2\] is int 3; expected a string"),
    (("targets", "srt", "reflector_diameter"), "0.0127", r"targets\.srt\.reflector_diameter is s"),
    (("targets", "srt", "p_target", 1, 2), "0.045", r"targets\.srt\.p_target has an entry at \[1,"
                                                    r" 2\] that is str '0\.045'; expected a fini"),
    (("targets", "srt", "p_target", 3), [0.0, 0.0], r"targets\.srt\.p_target has rows of differe"),
    (("targets", "srt", "p_target", 3, 0), 1e300, r"targets\.srt\.p_target has a coordinate of 1e"),
    (("targets", "lrt", "triples", 0, 2), 1.5, r"targets\.lrt\.triples\[0\]\[2\] is float 1\.5; e"),
    (("targets", "lrt", "triples", 0), 3, r"targets\.lrt\.triples\[0\] is int 3; expected three r"),
    (("targets", "spare"), {"name": "x"}, r"unknown key 'spare' in \[targets\]"),
    (("oct", "range_m", 0), "1.5", r"oct\.range_m has an entry at \[0\] that is str '1\.5'; expe"),
    (("oct", "range_m", 0), 10**400, r"oct\.range_m has an entry at \[0\] that is int of 1329 bi"),
    (("oct", "exposure_s"), [[1e-3]], r"oct\.exposure_s has an entry at \[0\] that is list \[0"),
    (("oct", "polynomial"), {"exposure_s": [[0, 0, 1e-3], [0, 0, 1e-3]]}, r"oct\.polynomial is gi"),
    (("oct", "interpolation"), "cubic", r"oct\.interpolation is 'cubic'; expected one of"),
]  # fmt: skip


@pytest.mark.parametrize(
    ("path", "value", "match"),
    TOML_DEFECTS,
    ids=[".".join(map(str, path)) for path, _, _ in TOML_DEFECTS],
)
def test_iload_toml_types_and_widths_are_checked_at_load(tmp_path, path, value, match):
    file = tmp_path / "bad.toml"
    file.write_text(_mutated(path, value))
    with pytest.raises(IloadError, match=match) as info:
        Iload.from_toml(file)
    assert str(file) in str(info.value)


def test_an_integer_too_long_for_the_interpreter_is_named():
    text = SHIPPED["iload_spots.toml"].replace("rows = 1024", "rows = 1" + "0" * 5000)
    with pytest.raises(IloadError, match="not valid TOML: Exceeds the limit"):
        Iload.from_toml(text)


def test_a_number_for_a_float_may_be_an_integer_and_loads_as_a_float():
    il = Iload.from_toml(_mutated(("parameters", "lrt_only_above_m"), 31))
    assert type(il.lrt_only_above_m) is float and il.lrt_only_above_m == 31.0
    assert Iload.from_bytes(il.to_bytes()) == il


def test_a_linear_table_keeps_its_split_in_both_forms():
    # the binary image always carries split_m; TOML carries it where it is not the default
    il = Iload.from_toml(SHIPPED["iload_oe.toml"])
    il = il.replace(oct=type(il.oct)(il.oct.range_m, il.oct.columns, "linear", {}, 50.0))
    assert Iload.from_toml(il.to_toml()).oct.split_m == 50.0
    assert Iload.from_bytes(il.to_bytes()) == il


# -- property: ILOAD TOML mutations ----------------------------------------------------------------


def _paths(d, prefix=()):
    """Every path into parsed TOML: tables, arrays, their entries."""
    for k, v in d.items() if isinstance(d, dict) else enumerate(d):
        yield (*prefix, k)
        if isinstance(v, dict | list):
            yield from _paths(v, (*prefix, k))


#: The ILOAD's integer fields; every other number is a float, whatever the TOML writes (the
#: shipped OCT has entries like ``2``).
_INTEGER_PARAMETERS = {"confidence_cycles", "max_spots", "roi_margin_px", "rows", "cols"}


def _integer_field(path):
    return (path[0] == "parameters" and path[1] in _INTEGER_PARAMETERS) or (
        path[0] == "targets" and len(path) == 5 and path[2] == "triples"
    )


def _type_class(v, path=None):
    """What may replace value ``v`` (at ``path`` of the ILOAD): an integer field takes only an
    integer, a float field any number."""
    if isinstance(v, bool):
        return "bool"
    if isinstance(v, int | float):
        return "int" if path is not None and _integer_field(path) else "number"
    return {str: "str", list: "list", dict: "table"}[type(v)]


def _accepts(cls, v):
    if cls == "int":
        return is_integer(v)
    return _type_class(v) == cls


def _required(path):
    """Whether deleting ``path`` of a shipped ILOAD must fail: a section (but the optional
    centroid correction), a target, an OCT column or entry, a p_target, a reflector's entry
    of names/roles/p_target, one index of a triple. (Parameters, imager values, a target's
    other keys and a whole triple have defaults, or are one of several.)"""
    if path[0] == "centroid":
        # a table's rows or one entry of them; the fit widths as a whole are optional
        return len(path) >= 4 or (len(path) == 3 and path[2] != "fit_width_px")
    if len(path) == 1 or (path[0] == "targets" and len(path) == 2):
        return True
    if path[0] == "oct":
        return path[1] != "interpolation"
    if path[0] == "targets":
        key = path[2]
        return (
            (key == "p_target")
            or (len(path) >= 4 and key in ("names", "roles", "p_target"))
            or (key == "triples" and len(path) == 5)
        )
    return False


toml_scalars = st.one_of(
    st.integers(-(2**70), 2**70),
    st.sampled_from([0, 1, 3, 255, 256, 2**16, 2**63 - 1, 2**63, -(2**63) - 1, 10**400]),
    st.floats(),
    st.floats(1e-6, 1e6),
    st.booleans(),
    st.text(max_size=8),
    st.sampled_from(["radial", "identity", "plane", "pole", "piecewise_polynomial", "a\0b"]),
)
toml_values = nested(toml_scalars, key_size=5, table_size=3, max_leaves=8)


@st.composite
def iload_mutations(draw):
    name = draw(st.sampled_from(sorted(SHIPPED)))
    data = tomllib.loads(SHIPPED[name])
    path = draw(st.sampled_from(list(_paths(data))))
    parent, key = at_path(data, path[:-1]), path[-1]
    op = draw(st.sampled_from(["replace", "replace", "delete", "add"]))
    old = parent[key]
    value = None
    if op == "replace":
        like = {"int": st.integers(-5, 2**64), "number": st.floats() | st.integers(-5, 2**64),
                "str": st.text(max_size=8)}.get(_type_class(old, path), toml_values)  # fmt: skip
        value = draw(st.one_of(like, toml_values))
        parent[key] = value
    elif op == "delete":
        del parent[key]
    else:
        table = old if isinstance(old, dict) else parent if isinstance(parent, dict) else None
        if table is None:
            parent.append(draw(toml_values))
            op = "append"
        else:
            extra = draw(st.text(max_size=6).filter(lambda k, t=table: k not in t))
            table[extra] = draw(toml_values)
    return toml_text(data), op, path, old, value


@PROPERTY
@given(iload_mutations())
def test_mutated_iload_loads_and_round_trips_or_is_refused(mutation):
    text, op, path, old, value = mutation
    try:
        il = Iload.from_toml(text)
    except IloadError as e:
        assert e.problems and all(isinstance(p, str) and p for p in e.problems)
        return
    # it loaded: the rules say it could
    assert op != "add", "an unknown key was accepted"
    assert not (op == "delete" and _required(path)), f"deleting {path} was accepted"
    if op == "replace":
        expected = _type_class(old, path)
        assert _accepts(expected, value), f"{path} = {value!r} was accepted"
        if not isinstance(value, list | dict):
            got = at_path(il.to_dict(), path)
            if expected == "number":  # an integer is read as the nearest float
                assert type(got) is float and got == float(value)
            else:
                assert type(got) is type(value) and got == value
    # and it writes, and reads back equal, in both forms
    assert Iload.from_bytes(il.to_bytes()) == il
    assert Iload.from_toml(il.to_toml()) == il


@PROPERTY
@given(st.sampled_from(sorted(SHIPPED)), st.data())
def test_mangled_iload_text_is_loaded_or_refused(name, data):
    text = SHIPPED[name]
    start = data.draw(st.integers(0, len(text)))
    cut = data.draw(st.integers(0, 12))
    insert = data.draw(st.text(max_size=6) | st.sampled_from(["]", "[", "=", '"', "\n[x]\n"]))
    mangled = text[:start] + insert + text[start + cut :]
    try:
        il = Iload.from_toml(mangled)
    except IloadError:
        return
    assert Iload.from_bytes(il.to_bytes()) == il


@st.composite
def mangled_images(draw):
    """A shipped ILOAD's binary image with bytes flipped, cut or inserted, and its CRC-32 made
    good again: only the loader's own checks stand between it and the sensor."""
    body = bytearray(IMAGES[draw(st.sampled_from(sorted(IMAGES)))].to_bytes())
    del body[-4:]
    mangle(draw, body, ["flip", "flip", "cut", "insert"], start=4)  # the magic comes before the CRC
    return bytes(body) + struct.pack("<I", zlib.crc32(body))


@PROPERTY
@given(mangled_images())
def test_mangled_iload_image_loads_and_round_trips_or_is_refused(image):
    try:
        il = Iload.from_bytes(image)
    except IloadError as e:
        assert str(e).startswith("Iload.from_bytes(): invalid ILOAD")
        return
    assert Iload.from_bytes(il.to_bytes()) == il
    assert Iload.from_toml(il.to_toml()) == il

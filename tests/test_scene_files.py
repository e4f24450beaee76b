"""Scene descriptions in TOML, and the single-reflector study scene; bad scene files raise
SceneError, naming the field, the value and what is expected.

Every bad-file case starts from the scene of ``avgsim.scenes.description``'s docstring (which
has every key of the format) and changes one field; the property test mutates values, types
and keys of that scene and of the one this module renders (GOOD).
"""

import copy
import math
import textwrap
import tomllib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avgsim.pipeline.targets import load_target
from avgsim.scenes import (
    APERTURES,
    EARTH_ALBEDO,
    EARTH_RADIUS,
    KINDS,
    MATERIALS,
    CornerCube,
    SceneError,
    description,
    load_scene,
    single_reflector,
)
from helpers import TOL, at_path, toml_text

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
        sphere["center"], R @ [0.0, 0.0, EARTH_RADIUS + 400e3], rtol=TOL["roundoff_long"]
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
    assert np.degrees(np.arccos(axis @ line_of_sight)) == pytest.approx(
        tilt_deg, abs=TOL["roundoff_amplified"]
    )
    assert np.linalg.norm(vertex) == pytest.approx(cube.depth)
    assert R_ws @ [1.0, 0.0, 0.0] == pytest.approx([0.0, 0.0, -1.0])  # looking at the cube


# -- bad scene files: one field changed from the documented example --------------------------


def _example_text():
    """The TOML of the module docstring's example scene."""
    block = description.__doc__.split("::\n", 1)[1].split("\nRules", 1)[0]
    return textwrap.dedent(block)


EXAMPLE = tomllib.loads(_example_text())

# The fields of the format by what they hold: (table, key); table None is the top level,
# "panel" and "strut" the first table of their array.
SCALARS = [
    ("cube", "spread_alpha"),
    ("laser", "radius_m"),
    ("laser", "divergence_rad"),
    ("sun", "bandwidth_nm"),
    ("strut", "radius_m"),
    ("earth", "altitude_m"),
    ("earth", "albedo"),
]
POINTS = [("laser", "offset_m"), ("panel", "centre_m"), ("strut", "start_m"), ("strut", "end_m")]
DIRECTIONS = [("sun", "direction"), ("panel", "normal"), ("earth", "nadir")]
SIZES = [("panel", "size_m")]
VECTORS = POINTS + DIRECTIONS + SIZES
NAMES = [
    (None, "target"),
    (None, "plate"),
    ("cube", "kind"),
    ("cube", "aperture"),
    ("cube", "metal"),
    ("cube", "glass"),
    ("panel", "material"),
    ("strut", "material"),
]


def _with(table, key, value, doc=EXAMPLE):
    """A copy of ``doc`` with one field set to ``value``."""
    doc = copy.deepcopy(doc)
    where = doc if table is None else doc[table]
    (where[0] if isinstance(where, list) else where)[key] = value
    return doc


def _path(table, key):
    """A field as the problems name it."""
    if table is None:
        return key
    return f"{table}[0].{key}" if table in ("panel", "strut") else f"{table}.{key}"


def _problem(doc):
    """The one problem SceneError lists for ``doc``."""
    with pytest.raises(SceneError) as info:
        load_scene(toml_text(doc))
    assert len(info.value.problems) == 1, info.value.problems
    return info.value.problems[0]


def _ids(cases):
    """Test ids: the fields and values of each case."""
    return ["-".join(str(x) for x in case if x is not None) for case in cases]


def test_the_documented_example_loads():
    # spread_alpha = 0.0 (a designed lens) was refused as "expected a number > 0"
    scene = load_scene(_example_text())
    assert scene.cube.spread_alpha == 0.0 and scene.earth["albedo"] == 0.3
    assert repr(tomllib.loads(toml_text(EXAMPLE))) == repr(EXAMPLE)  # the test's TOML writer


NON_FINITE = [
    (table, key, value) for table, key in SCALARS + VECTORS for value in ("nan", "inf", "-inf")
]


@pytest.mark.parametrize(("table", "key", "value"), NON_FINITE, ids=_ids(NON_FINITE))
def test_non_finite_numbers_are_refused(table, key, value):
    x = float(value)
    field = EXAMPLE[table][0][key] if table in ("panel", "strut") else EXAMPLE[table][key]
    bad = [x, *field[1:]] if isinstance(field, list) else x
    problem = _problem(_with(table, key, bad))
    assert problem.startswith(f"{_path(table, key)} is ") and "expected" in problem


ZERO_DIRECTIONS = [
    (table, key, value)
    for table, key in DIRECTIONS
    for value in ([0, 0, 0], [0.0, -0.0, 0.0], [1e-200, 0.0, 0.0])  # the last squares to 0
]


@pytest.mark.parametrize(("table", "key", "value"), ZERO_DIRECTIONS, ids=_ids(ZERO_DIRECTIONS))
def test_zero_directions_are_refused(table, key, value):
    problem = _problem(_with(table, key, value))
    assert problem.startswith(f"{_path(table, key)} is [")
    assert problem.endswith("expected a non-zero 3-vector (a direction)")


@pytest.mark.parametrize("end", [[0, 0, 0], [0.0, -0.0, 0.0], [1e-200, 0.0, 0.0]])
def test_a_strut_needs_two_distinct_ends(end):
    doc = _with("strut", "start_m", [0.0, 0.0, 0.0], _with("strut", "end_m", end))
    problem = _problem(doc)
    assert problem.startswith("strut[0]: start_m and end_m are the same point")


OUT_OF_RANGE = [
    ("cube", "spread_alpha", -0.01),
    ("laser", "radius_m", 0.0),
    ("laser", "radius_m", -0.005),
    ("laser", "divergence_rad", 0.0),
    ("laser", "divergence_rad", math.pi / 2),  # a half-angle
    ("laser", "divergence_rad", 7.0),
    ("sun", "bandwidth_nm", 0),
    ("sun", "bandwidth_nm", -10.0),
    ("strut", "radius_m", 0.0),
    ("earth", "altitude_m", 0.0),
    ("earth", "altitude_m", -400e3),
    ("earth", "albedo", -0.1),
    ("earth", "albedo", 1.01),
    ("panel", "size_m", [0.0, 2.0]),
    ("panel", "size_m", [3.0, -2.0]),
    ("laser", "radius_m", 1e39),  # beyond float32, which the renderer traces in
    ("panel", "centre_m", [1e39, 0.0, 0.0]),
    ("earth", "altitude_m", 10**400),
]


@pytest.mark.parametrize(("table", "key", "value"), OUT_OF_RANGE, ids=_ids(OUT_OF_RANGE))
def test_numbers_out_of_their_range_are_refused(table, key, value):
    problem = _problem(_with(table, key, value))
    assert problem.startswith(f"{_path(table, key)} is ") and "expected" in problem


AT_THE_LIMITS = [
    ("cube", "spread_alpha", 0.0),
    ("cube", "spread_alpha", 0),
    ("earth", "albedo", 0.0),
    ("earth", "albedo", 1),
    ("laser", "divergence_rad", 1.5),
    ("laser", "offset_m", [0, 0, 0]),
    ("panel", "centre_m", [-3e38, 0.0, 0.0]),
]


@pytest.mark.parametrize(("table", "key", "value"), AT_THE_LIMITS, ids=_ids(AT_THE_LIMITS))
def test_numbers_at_their_limits_load(table, key, value):
    scene = load_scene(toml_text(_with(table, key, value)))
    _check_valid(scene)


WRONG_TYPES = (
    [
        (table, key, value)
        for table, key in SCALARS
        for value in ("0.1", True, [0.1], {"value": 0.1})
    ]
    + [
        (table, key, value)
        for table, key in VECTORS
        for value in (1.0, "1, 0, 0", {"x": 1.0}, [True, 1.0, 1.0][: 3 - (key == "size_m")])
    ]
    + [(table, key, ["1.0", 1.0, 1.0][: 3 - (key == "size_m")]) for table, key in VECTORS]
    + [(table, key, [1.0, 1.0, 1.0, 1.0]) for table, key in VECTORS]  # wrong length
    + [(table, key, [[1.0], 1.0, 1.0][: 3 - (key == "size_m")]) for table, key in VECTORS]
    + [(table, key, value) for table, key in NAMES for value in (1, ["mli"], {"name": "x"})]
)


@pytest.mark.parametrize(("table", "key", "value"), WRONG_TYPES, ids=_ids(WRONG_TYPES))
def test_wrong_types_are_refused(table, key, value):
    problem = _problem(_with(table, key, value))
    assert problem.startswith(f"{_path(table, key)} ") and "expected" in problem


WRONG_TABLES = [
    (name, value)
    for name in ("cube", "laser", "sun", "earth", "panel", "strut")
    for value in (3, "x", [1])
] + [
    ("cube", [{"kind": "hollow"}]),  # [[cube]]
    ("sun", [{"direction": [0.0, 0.0, 1.0], "bandwidth_nm": 10.0}]),  # [[sun]], two keys
    ("panel", {"material": "mli"}),  # [panel]
    ("strut", [EXAMPLE["strut"][0], 3]),
]


@pytest.mark.parametrize(("name", "value"), WRONG_TABLES, ids=_ids(WRONG_TABLES))
def test_tables_of_the_wrong_kind_are_refused(name, value):
    problem = _problem(_with(None, name, value))
    assert problem.startswith(name)
    assert "expected a table" in problem or "expected an array of tables" in problem


UNKNOWN_NAMES = [
    (None, "target", "death_star", "no target 'death_star'"),
    (None, "plate", "velvet", "expected one of"),
    ("cube", "kind", "prism", "expected one of"),
    ("cube", "aperture", "square", "expected one of"),
    ("cube", "metal", "Unobtainium", "no optical constants"),
    ("cube", "metal", "../Al", "expected the name of a metal"),
    ("cube", "glass", "jelly", "expected one of"),
    ("panel", "material", "gold leaf", "expected one of"),
    ("strut", "material", "", "expected one of"),
]


@pytest.mark.parametrize(
    ("table", "key", "value", "expected"), UNKNOWN_NAMES, ids=_ids(UNKNOWN_NAMES)
)
def test_unknown_names_are_refused(table, key, value, expected):
    # a metal or glass without optical constants used to load and fail in geometry()
    problem = _problem(_with(table, key, value))
    assert problem.startswith(_path(table, key)) and expected in problem


UNKNOWN_KEYS = [
    (None, "warp"),
    ("cube", "colour"),
    ("sun", "radius_m"),
    ("panel", "up"),
    ("strut", "normal"),
]


@pytest.mark.parametrize(("table", "key"), UNKNOWN_KEYS, ids=_ids(UNKNOWN_KEYS))
def test_unknown_keys_are_named_with_the_known_ones(table, key):
    problem = _problem(_with(table, key, 1.0))
    assert problem.startswith(f"unknown key {key!r}") and "known: [" in problem


MISSING = (
    [("panel", key) for key in EXAMPLE["panel"][0]]
    + [("strut", key) for key in EXAMPLE["strut"][0]]
    + [("earth", "nadir"), ("earth", "altitude_m"), (None, "target")]
)


@pytest.mark.parametrize(("table", "key"), MISSING, ids=_ids(MISSING))
def test_required_keys_are_named_when_missing(table, key):
    doc = copy.deepcopy(EXAMPLE)
    where = doc if table is None else doc[table]
    del (where[0] if isinstance(where, list) else where)[key]
    assert _problem(doc).startswith(f"{_path(table, key)} is missing")


def test_the_error_names_the_file_the_field_and_what_is_expected(tmp_path):
    path = tmp_path / "scene.toml"
    path.write_text(toml_text(_with("sun", "direction", [0, 0, 0])))
    with pytest.raises(SceneError) as info:
        load_scene(path)
    text = str(info.value)
    assert f"load_scene({str(path)!r}): invalid scene (1 problem):" in text
    assert "sun.direction is [0, 0, 0]; expected a non-zero 3-vector" in text
    with pytest.raises(SceneError, match=r"load_scene\(<string>\): invalid scene"):
        load_scene(toml_text(_with("sun", "direction", [0, 0, 0])))


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        (b'target = "oe_lrt"\nplate = "\xff"\n', "not UTF-8 text"),
        (b"x = " + b"[" * 3000 + b"]" * 3000, "nested too deeply"),
        (b"[cube\n", "not valid TOML"),
        (b'target = "oe_lrt"\n[earth]\naltitude_m = ' + b"4" * 5000, "not valid TOML"),
    ],
    ids=["not-utf8", "nesting", "syntax", "long-integer"],
)
def test_unreadable_files_are_refused(tmp_path, content, expected):
    path = tmp_path / "scene.toml"
    path.write_bytes(content)
    with pytest.raises(SceneError, match=expected):
        load_scene(path)


def _check_unit(v):
    v = np.asarray(v, float)
    assert v.shape == (3,) and np.all(np.isfinite(v))
    length = np.linalg.norm(v)
    assert length > 0 and abs(np.linalg.norm(v / length) - 1.0) < 1e-9


def _check_point(p, n=3):
    p = np.asarray(p, float)
    assert p.shape == (n,) and np.all(np.isfinite(p))


def _check_positive(x):
    assert math.isfinite(x) and x > 0


def _check_valid(scene):
    """What holds for any scene load_scene accepts."""
    load_target(scene.target)
    assert isinstance(scene.cube, CornerCube)
    assert scene.cube.kind in KINDS and scene.cube.aperture in APERTURES
    assert math.isfinite(scene.cube.spread_alpha) and scene.cube.spread_alpha >= 0
    _check_point(scene.laser.offset_m)
    _check_positive(scene.laser.radius_m)
    assert 0 < scene.laser.divergence_rad < math.pi / 2
    _check_positive(scene.sun_bandwidth_nm)
    if scene.sun_direction is not None:
        _check_unit(scene.sun_direction)
    assert scene.plate is None or scene.plate in MATERIALS
    for p in scene.panels:
        assert p["material"] in MATERIALS
        _check_point(p["centre_m"])
        _check_unit(p["normal"])
        _check_point(p["size_m"], 2)
        assert min(p["size_m"]) > 0
    for s in scene.struts:
        assert s["material"] in MATERIALS
        _check_point(s["start_m"])
        _check_point(s["end_m"])
        _check_unit(np.subtract(s["end_m"], s["start_m"]))
        _check_positive(s["radius_m"])
    if scene.earth is not None:
        _check_unit(scene.earth["nadir"])
        _check_positive(scene.earth["altitude_m"])
        assert 0 <= scene.earth.get("albedo", 0.0) <= 1


# -- the property: any mutation loads into a valid scene or raises SceneError ----------------

SEEDS = [EXAMPLE, tomllib.loads(GOOD), {"target": "oe_lrt"}]
KEYS = sorted(
    {"target", "plate", "cube", "laser", "sun", "panel", "strut", "earth"}
    | {key for _, key in SCALARS + VECTORS + NAMES}
)
TEXT = st.text(st.characters(codec="utf-8", exclude_categories=("Cs", "Cc")), max_size=6)
NUMBERS = st.one_of(
    st.floats(-1e3, 1e3),  # mostly fine where the number was
    st.floats(),  # also NaN, the infinities, subnormals and 1e308
    st.integers(),
    st.sampled_from([0, 0.0, -0.0, -1.0, 1e-200, 1e39, math.pi / 2, 10**400]),
)
VALUES = st.one_of(
    NUMBERS,
    st.booleans(),
    st.sampled_from(["oe_lrt", "mli", "black", "hollow", "hexagonal", "Al", "n-bk7", "nan"]),
    TEXT,
    st.lists(NUMBERS, max_size=4),
    st.sampled_from([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 2.0], [True, 0, 1]]),
    st.dictionaries(TEXT, NUMBERS, max_size=2),
    st.lists(st.dictionaries(st.sampled_from(KEYS), NUMBERS, max_size=2), max_size=2),
    st.dates(),
)
# How a scene is changed: a number replaced by a number, any value by any value, a key
# deleted, a key (known somewhere in the format, or not) added to a table.
OPERATIONS = ["number", "number", "number", "set", "delete", "add"]


def _paths(node, prefix=()):
    """Every path (keys and indices) into a parsed scene, the root first."""
    yield prefix
    children = (
        node.items()
        if isinstance(node, dict)
        else enumerate(node)
        if isinstance(node, list)
        else ()
    )
    for k, child in children:
        yield from _paths(child, (*prefix, k))


@st.composite
def mutated_scenes(draw):
    doc = copy.deepcopy(draw(st.sampled_from(SEEDS)))
    for _ in range(draw(st.integers(1, 2))):
        operation = draw(st.sampled_from(OPERATIONS))
        paths = list(_paths(doc))
        if operation == "add":
            table = at_path(
                doc, draw(st.sampled_from([p for p in paths if isinstance(at_path(doc, p), dict)]))
            )
            # copies: sampled values are shared objects that later mutations would change
            table[draw(st.sampled_from(KEYS) | TEXT)] = copy.deepcopy(draw(VALUES))
            continue
        if operation == "number":
            paths = [p for p in paths if type(at_path(doc, p)) in (int, float)]
        paths = [p for p in paths if p]  # not the root
        if not paths:
            continue
        path = draw(st.sampled_from(paths))
        parent = at_path(doc, path[:-1])
        if operation == "delete":
            del parent[path[-1]]
        else:
            parent[path[-1]] = copy.deepcopy(draw(NUMBERS if operation == "number" else VALUES))
    return doc


@settings(max_examples=200, deadline=None)
@given(doc=mutated_scenes())
def test_a_mutated_scene_loads_valid_or_raises_scene_error(doc):
    text = toml_text(doc)
    assert repr(tomllib.loads(text)) == repr(doc)  # the test's TOML writer is faithful
    try:
        scene = load_scene(text)
    except SceneError as e:
        assert e.problems and all(isinstance(p, str) and p for p in e.problems)
        return
    _check_valid(scene)

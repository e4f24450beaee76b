"""The approach configuration: TOML round trips, validation, the sun's geometry, and a
property test: whatever the text, it either gives a valid configuration or raises
ConfigError, never anything else."""

import dataclasses
import json
import math
import tomllib

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from avgsim.sim.config import ApproachConfig, ConfigError, load_config
from helpers import FORMAT_SETTINGS, TOL


def test_defaults_are_valid_and_round_trip_through_toml(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(ApproachConfig().to_toml())
    assert load_config(path) == ApproachConfig()


def test_every_field_round_trips_including_optional_ones(tmp_path):
    cfg = ApproachConfig(
        start_range=80.5,
        trajectory='runs/a path with "quotes".csv',
        range_estimate=70.0,
        cube="hollow",
        face="none",
        sun=False,
        sun_phase_deg=120.0,
        max_cycles=7,
        seed=42,
    )
    path = tmp_path / "c.toml"
    path.write_text(cfg.to_toml(table="config") + '\n[run]\niload = "x"\n')
    assert load_config(path) == cfg
    # the file is plain TOML: every non-None field is a key under [config]
    data = tomllib.loads(path.read_text())["config"]
    expected = {f.name for f in dataclasses.fields(cfg) if getattr(cfg, f.name) is not None}
    assert set(data) == expected


def test_a_file_keeps_the_values_it_leaves_out(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("seed = 9\n")
    base = ApproachConfig(spp=2)
    assert load_config(path, base) == base.replace(seed=9)


def test_every_problem_is_listed_at_once(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(
        'start_range = "far"\nend_range = 0.5\ncube = "prism"\nspeed = 3\nspp = 1.5\n'
        "sun_phase_deg = 200.0\n"
    )
    with pytest.raises(ConfigError) as e:
        load_config(path)
    text = str(e.value)
    assert str(path) in text and "6 problems" in text
    for needle in (
        "unknown key 'speed'",
        "start_range is str 'far'; expected a finite number",
        "end_range is 0.5; expected >= 1.5",
        "cube is 'prism'; expected one of hollow, solid_tir, solid_metal",
        "spp is float 1.5; expected an integer",
        "sun_phase_deg is 200.0; expected at most 180",
    ):
        assert needle in text, needle


@pytest.mark.parametrize("text", ["start_range = = 3\n", b"\xff\xfe\x00"])
def test_a_file_that_is_not_toml_is_refused(tmp_path, text):
    path = tmp_path / "bad.toml"
    (path.write_bytes if isinstance(text, bytes) else path.write_text)(text)
    with pytest.raises(ConfigError, match="not TOML"):
        load_config(path)
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "missing.toml")


def test_validated_refuses_values_set_in_code():
    with pytest.raises(ConfigError, match=r"seed is float 1\.0; expected an integer"):
        ApproachConfig(seed=1.0).validated()
    with pytest.raises(ConfigError, match="duration is nan"):
        ApproachConfig(duration=math.nan).validated()
    # the adaptive batches share pupil points in antithetic pairs: an even count, 2 or more
    with pytest.raises(ConfigError, match=r"spot_batch_spp is int 1; expected an integer in \[2,"):
        ApproachConfig(spot_batch_spp=1).validated()
    with pytest.raises(ConfigError, match="spot_batch_spp is 7; expected an even number"):
        ApproachConfig(spot_batch_spp=7).validated()
    assert ApproachConfig(spot_batch_spp=2).validated().spot_batch_spp == 2


@pytest.mark.parametrize("phase", [0.0, 30.0, 90.0, 150.0])
def test_sun_phase_is_the_angle_between_sun_and_sensor_at_the_target(phase):
    d = np.array(ApproachConfig(sun_phase_deg=phase).sun_direction())
    to_sun = -d  # sunlight travels along d
    to_sensor = np.array([-1.0, 0.0, 0.0])  # target frame: the sensor is toward -X
    angle = math.degrees(math.acos(np.dot(to_sun, to_sensor)))
    assert angle == pytest.approx(phase, abs=TOL["roundoff_long"])
    assert np.linalg.norm(d) == pytest.approx(1.0)
    if 0 < phase < 180:
        assert to_sun[2] < 0  # above the target (-Z is up)
    assert ApproachConfig(sun=False).sun_direction() is None


# -- property: any configuration text loads valid or raises ConfigError ----------------------

FIELDS = [f.name for f in dataclasses.fields(ApproachConfig)]


def toml_float(x):
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return repr(x)


scalars = st.one_of(
    st.integers(-(2**70), 2**70).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(toml_float),
    st.booleans().map(lambda b: "true" if b else "false"),
    st.text(max_size=12).map(json.dumps),  # a JSON string is a TOML basic string
    st.sampled_from(['"hollow"', '"solid_metal"', '"black"', '"mli"', '"none"', '"x.csv"']),
)
values = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=3).map(lambda v: "[" + ", ".join(v) + "]"),
        st.dictionaries(st.sampled_from("abc"), inner, max_size=2).map(
            lambda d: "{" + ", ".join(f"{k} = {v}" for k, v in d.items()) + "}"
        ),
    ),
    max_leaves=4,
)
keys = st.one_of(st.sampled_from(FIELDS), st.from_regex(r"[a-z_]{1,12}", fullmatch=True))


def check_valid(cfg):
    """Invariants of any configuration load_config returns."""
    assert cfg.problems() == []
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if isinstance(v, float):
            assert math.isfinite(v)
        m = f.metadata
        if v is not None and m["low"] is not None and not isinstance(v, str):
            assert v >= m["low"]
        if v is not None and m["high"] is not None and not isinstance(v, str):
            assert v <= m["high"]


@FORMAT_SETTINGS
@given(
    entries=st.lists(st.tuples(keys, values), max_size=6),
    table=st.sampled_from(["", "[config]\n", "[run]\n", "[config]\n[run]\n"]),
)
def test_any_config_text_loads_valid_or_raises_config_error(tmp_path, entries, table):
    path = tmp_path / "c.toml"
    lines = [f"{k} = {v}" for k, v in entries]
    if table == "[config]\n[run]\n":
        text = "[config]\n" + "\n".join(lines[:3]) + "\n[run]\n" + "\n".join(lines[3:]) + "\n"
    else:
        text = table + "\n".join(lines) + "\n"
    path.write_text(text)
    try:
        cfg = load_config(path)
    except ConfigError as e:
        assert str(path) in str(e) and e.problems
        return
    check_valid(cfg)
    # what loads is written back by to_toml and read again to the same configuration
    path.write_text(cfg.to_toml(table="config"))
    assert load_config(path) == cfg


@FORMAT_SETTINGS
@given(
    field=st.sampled_from(FIELDS),
    value=values,
)
def test_one_changed_key_of_the_defaults(tmp_path, field, value):
    """Each key of `avgsim config show` replaced by an arbitrary value."""
    text = ApproachConfig().to_toml()
    lines = [
        f"{field} = {value}" if line.startswith((f"{field} =", f"# {field} =")) else line
        for line in text.splitlines()
    ]
    path = tmp_path / "c.toml"
    path.write_text("\n".join(lines) + "\n")
    try:
        check_valid(load_config(path))
    except ConfigError as e:
        assert any(field in p or "TOML" in p for p in e.problems), e.problems

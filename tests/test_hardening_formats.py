"""Property tests for the text formats of a run: the approach configuration (TOML) and the
trajectory (CSV). Whatever the text, it either gives a valid object or raises the format's
own error (ConfigError, TrajectoryError), never anything else."""

import dataclasses
import json
import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from avgsim.sim.config import ApproachConfig, ConfigError, load_config
from avgsim.sim.trajectory import COLUMNS, TrajectoryError, load_trajectory

FIELDS = [f.name for f in dataclasses.fields(ApproachConfig)]
SETTINGS = settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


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


@SETTINGS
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


@SETTINGS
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


cells = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.floats(-400, 400).map(repr),
    st.integers(-5, 500).map(str),
    st.text(max_size=6),
    st.just(""),
)


@SETTINGS
@given(
    header=st.permutations(list(COLUMNS) + ["extra"]).map(
        lambda h: h[: len(h) - 1] if len(h) else h
    ),
    drop=st.sets(st.sampled_from(COLUMNS), max_size=1),
    rows=st.lists(st.lists(cells, min_size=6, max_size=9), max_size=6),
    good=st.integers(0, 6),
)
def test_any_trajectory_csv_loads_valid_or_raises_trajectory_error(header, drop, rows, good):
    header = [h for h in header if h not in drop]
    lines = [",".join(header)]
    # some rows a valid trajectory would have (time increasing, target in front)
    for k in range(good):
        cell = {"time_s": str(0.5 * k), "x_m": str(30.0 - k)}
        lines.append(",".join(cell.get(h, "1.5") for h in header))
    lines += [",".join(r) for r in rows]
    text = "\n".join(lines) + "\n"
    try:
        tr = load_trajectory(text)
    except TrajectoryError as e:
        assert str(e).startswith("load_trajectory()")
        return
    assert np.all(np.diff(tr.time) > 0) and np.all(tr.t_sensor[:, 0] > 0)
    assert np.all(np.isfinite(tr.R_sensor_target))
    R = tr.R_sensor_target
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-9)
    # the approach command then checks it against the configuration's bounds
    problems = ApproachConfig().trajectory_problems(tr)
    r = np.linalg.norm(tr.t_sensor, axis=-1)
    assert (problems == []) == (r.min() >= 1.5 and r.max() <= 300.0 and tr.end - tr.start <= 3600)

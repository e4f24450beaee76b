"""The avgsim command line: its commands and what they write, and its behaviour against bad
input, signals and used folders (docs/validation.md).

Every bad input ends with exit status 2 and a message naming the option, file or field,
never a traceback and never a hang; SIGINT and SIGTERM leave a complete run; a command that
writes a folder refuses an existing run unless told to replace it.
"""

import contextlib
import csv
import dataclasses
import json
import os
import re
import signal
import tomllib

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from avgsim.calibration import sweep
from avgsim.cli import app
from avgsim.pipeline import messages
from avgsim.pipeline.attitude import matrix_from_euler_pyr
from avgsim.pipeline.frames import read_frame
from avgsim.pipeline.synthetic import SpotFrameSource
from avgsim.render.exr import camera_from_metadata, read_layers
from avgsim.sim.config import SEED_MAX, ApproachConfig, ConfigError, load_config
from helpers import TOL

runner = CliRunner()


def test_cycle_prints_the_spot_table():
    result = runner.invoke(app, ["cycle", "--seed", "3", "--spots", "6"])
    assert result.exit_code == 0, result.output
    rows = [line for line in result.output.splitlines() if re.match(r"^\s+\d+\s+\d+\s+\d+\s", line)]
    assert len(rows) == 6
    # Every reported spot lies within 0.2 px of a generated reflector (last column).
    assert all(float(row.split()[-1]) < 0.2 for row in rows)
    table = np.array([row.split()[:7] for row in rows], float)  # #, N, sum I, X, Y, Az, El
    n, sum_i, x, y = table[:, 1], table[:, 2], table[:, 3], table[:, 4]
    # each row's Az/El is eqs 3-5 of its X, Y (identity correction, no roll, the default
    # calibration FL = 3643 px, centre 511.5): printed to 4 decimals from 3-decimal pixels
    fl, c0 = 3643.0, 511.5
    az = np.degrees(np.arctan(-(y - c0) / fl))
    el = np.degrees(np.arctan((x - c0) / np.hypot(y - c0, fl)))
    np.testing.assert_allclose(table[:, 5], az, atol=TOL["printed_angle_deg"])
    np.testing.assert_allclose(table[:, 6], el, atol=TOL["printed_angle_deg"])
    # the Spot Cluster Centroid (eqs 6-12) from the table's own spots: lit pixels summed,
    # mean intensity sum I / N, X and Y the sum-I-weighted means of the spots' centroids
    line = next(s for s in result.output.splitlines() if s.startswith("Spot Cluster Centroid"))
    values = [float(v) for v in re.findall(r"-?\d+\.?\d*", line.split(":", 1)[1])]
    c_n, c_mean, c_x, c_y, c_az, c_el = values
    assert c_n == n.sum()
    assert c_mean == pytest.approx(sum_i.sum() / n.sum(), abs=TOL["printed_mean_dn"])  # to 0.1 DN
    # the table's X, Y are rounded to 0.0005 px, the cluster's too
    assert c_x == pytest.approx((sum_i * x).sum() / sum_i.sum(), abs=TOL["printed_centroid_px"])
    assert c_y == pytest.approx((sum_i * y).sum() / sum_i.sum(), abs=TOL["printed_centroid_px"])
    assert c_az == pytest.approx(
        np.degrees(np.arctan(-(c_y - c0) / fl)), abs=TOL["printed_angle_deg"]
    )
    assert c_el == pytest.approx(
        np.degrees(np.arctan((c_x - c0) / np.hypot(c_y - c0, fl))), abs=TOL["printed_angle_deg"]
    )


def test_cycle_is_deterministic():
    a = runner.invoke(app, ["cycle", "--seed", "5"]).output
    b = runner.invoke(app, ["cycle", "--seed", "5"]).output
    strip = lambda s: re.sub(r"in [\d.]+ ms", "", s)  # noqa: E731
    assert strip(a) == strip(b)


def test_bad_arguments_give_clear_errors():
    result = runner.invoke(app, ["cycle", "--threshold", "300"])
    assert result.exit_code != 0
    assert "--threshold" in result.output
    result = runner.invoke(app, ["nonsense"])
    assert result.exit_code != 0


def test_info_reports_llvm():
    result = runner.invoke(app, ["info"])
    assert result.exit_code == 0, result.output
    assert "DRJIT_LIBLLVM_PATH" in result.output


@pytest.mark.slow
def test_approach_writes_its_output_folder(tmp_path):
    """Range from a config file, duration and frames from the command line (which wins)."""
    cfg = tmp_path / "run.toml"
    cfg.write_text("start_range = 30.0\nend_range = 28.0\nduration = 5.0\nsave_every = 0\n")
    out = tmp_path / "run"
    args = ["approach", "--config", str(cfg), "--out", str(out)]
    result = runner.invoke(app, [*args, "--duration", "0.4", "--save-every", "2"])
    assert result.exit_code == 0, result.output
    for name in ("cycles.csv", "cycles.parquet", "summary.md", "config.toml", "trajectory.csv"):
        assert (out / name).is_file(), name
    for name in ("timing.json", "range.png", "errors.png", "modes.png", "spots.png"):
        assert (out / name).is_file(), name
    assert (out / "frames" / "cycle00000_fg.png").is_file()
    assert (out / "frames" / "cycle00002.exr").is_file()
    assert "| range band (m) |" in result.output and "Per cycle: render" in result.output
    lines = (out / "cycles.csv").read_text().splitlines()
    assert len(lines) == 1 + 4  # header + acquisition (0.2 s) + three track cycles
    # the run's config.toml is a configuration file that reproduces it
    used = load_config(out / "config.toml")
    assert used == ApproachConfig(start_range=30.0, end_range=28.0, duration=0.4, save_every=2)
    assert tomllib.loads((out / "config.toml").read_text())["versions"]["avgsim"]


def test_approach_refuses_bad_arguments_and_keeps_the_folder(tmp_path):
    out = tmp_path / "kept"
    out.mkdir()
    (out / "precious.txt").write_text("keep me")
    result = runner.invoke(app, ["approach", "--out", str(out), "--duration", "0.4"])
    assert result.exit_code == 2 and "exists and is not empty" in result.output
    assert sorted(p.name for p in out.iterdir()) == ["precious.txt"]
    fresh = tmp_path / "fresh"
    result = runner.invoke(app, ["approach", "--out", str(fresh), "--cube", "prism"])
    assert result.exit_code == 2 and "cube is 'prism'" in result.output
    result = runner.invoke(
        app, ["approach", "--out", str(fresh), "--spp", "0", "--sun-phase-deg", "-1"]
    )
    assert result.exit_code == 2 and "2 problems" in result.output
    bad = tmp_path / "bad.csv"
    bad.write_text("time_s,x_m\n0,1\n")
    result = runner.invoke(app, ["approach", "--out", str(fresh), "--trajectory", str(bad)])
    assert result.exit_code == 2 and "columns" in result.output
    cfg = tmp_path / "bad.toml"
    cfg.write_text("start_range = 500.0\nwarp = 9\n")
    result = runner.invoke(app, ["approach", "--out", str(fresh), "--config", str(cfg)])
    assert result.exit_code == 2 and "unknown key 'warp'" in result.output
    assert "start_range is 500.0; expected at most 300" in result.output
    assert not fresh.exists()  # nothing written for a refused run


def test_config_show_prints_every_default_as_a_file_approach_reads(tmp_path):
    result = runner.invoke(app, ["config", "show"])
    assert result.exit_code == 0, result.output
    path = tmp_path / "shown.toml"
    path.write_text(result.output)
    assert load_config(path) == ApproachConfig()
    for f in dataclasses.fields(ApproachConfig):
        assert f.name in result.output and f.metadata["help"] in result.output
    path.write_text("seed = 3\n")
    shown = runner.invoke(app, ["config", "show", "--config", str(path)]).output
    assert "seed = 3" in shown
    path.write_text("seed = 'x'\n")
    result = runner.invoke(app, ["config", "show", "--config", str(path)])
    assert result.exit_code == 2 and "seed is str 'x'; expected an integer" in result.output


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    out = tmp_path_factory.mktemp("render") / "r"
    args = ["render", "--out", str(out), "--range", "12", "--pitch", "4", "--yaw", "-3"]
    result = runner.invoke(app, [*args, "--spp", "2"])
    return out, result


@pytest.mark.xdist_group("cli_rendered")
@pytest.mark.slow
def test_render_writes_layers_frames_and_preview(rendered):
    out, result = rendered
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir()) == [
        "bg.png",
        "fg.png",
        "layers.exr",
        "preview.png",
        "sensor.toml",
    ]
    layers, meta = read_layers(out / "layers.exr")
    assert set(layers) == {"laser.850", "laser.808", "sun.850", "sun.808"}
    # the header holds the pose asked for: the sensor 12 m from the target origin
    R_ws = meta["R_world_sensor"].reshape(3, 3)
    R_st = matrix_from_euler_pyr(*np.radians([4.0, -3.0, 0.0]))
    np.testing.assert_allclose(R_ws, R_st.T, atol=TOL["roundoff_long"])
    assert np.linalg.norm(meta["t_world_sensor"]) == pytest.approx(12.0)
    assert camera_from_metadata(meta).imagersize == (1024, 1024)
    # both targets are in view at 12 m: every one of their 8 reflectors is a spot
    assert "found 8 spots (SRT yes, LRT yes)" in result.output
    assert read_frame(out / "fg.png").shape == (1024, 1024)


@pytest.mark.xdist_group("cli_rendered")
@pytest.mark.slow
def test_render_refuses_a_used_folder(rendered):
    out, _ = rendered
    result = runner.invoke(app, ["render", "--out", str(out)])
    assert result.exit_code == 2 and "exists and is not empty" in result.output


@pytest.mark.xdist_group("cli_rendered")
@pytest.mark.slow
def test_process_runs_the_pipeline_on_recorded_pairs_and_layers(rendered, tmp_path):
    out, _ = rendered
    for kind in ("--frames", "--layers"):
        resp = tmp_path / f"responses{kind}.jsonl"
        result = runner.invoke(
            app, ["process", str(out), "--range-estimate", "12", "--out", str(resp), kind]
        )
        assert result.exit_code == 0, result.output
        (line,) = resp.read_text().splitlines()
        d = json.loads(line)
        assert d["cycle"] == 0 and d["mode"] == "acquisition"
        r = messages.from_json(json.dumps(d["response"]))
        assert isinstance(r, messages.AcquisitionResponse)
        assert r.n_spots == 8 and r.srt_found and r.lrt_found


def test_process_refuses_bad_input_and_writes_nothing(tmp_path):
    resp = tmp_path / "r.jsonl"
    result = runner.invoke(app, ["process", str(tmp_path / "none"), "--range-estimate", "9"])
    assert result.exit_code == 2 and "not a folder" in result.output
    folder = tmp_path / "frames"
    folder.mkdir()
    (folder / "0001_fg.png").write_bytes(b"\x89PNG not really")
    (folder / "0001_bg.png").write_bytes(b"\x89PNG not really")
    args = ["process", str(folder), "--range-estimate", "9", "--out", str(resp)]
    result = runner.invoke(app, args)
    assert result.exit_code == 2 and "cycle 0" in result.output and "0001_fg.png" in result.output
    assert not resp.exists() and not resp.with_name("r.jsonl.part").exists()
    result = runner.invoke(app, [*args, "--shape", "12by4"])
    assert result.exit_code == 2 and "ROWSxCOLS" in result.output
    resp.write_text("old responses\n")
    result = runner.invoke(app, args)
    assert result.exit_code == 2 and "exists" in result.output
    assert resp.read_text() == "old responses\n"


@pytest.mark.slow
def test_demo_smoke(tmp_path):
    """The README's main-job command with a reduced cycle count."""
    result = runner.invoke(app, ["demo", "--out", str(tmp_path / "d"), "--max-cycles", "3"])
    assert result.exit_code == 0, result.output
    assert "3 cycles" in (tmp_path / "d" / "summary.md").read_text()


@pytest.mark.slow
def test_a_rendered_run_is_reproduced_by_its_seed(tmp_path):
    """Same seed, same table (renders, frame noise and trajectory); another seed differs."""
    tables = []
    for k, seed in enumerate((5, 5, 6)):
        out = tmp_path / f"run{k}"
        args = ["approach", "--out", str(out), "--start-range", "25", "--end-range", "24"]
        result = runner.invoke(app, [*args, "--duration", "0.3", "--seed", str(seed)])
        assert result.exit_code == 0, result.output
        tables.append((out / "cycles.csv").read_text())
    assert tables[0] == tables[1]
    assert tables[0] != tables[2]


@pytest.mark.slow
def test_tilt_and_oct_commands(tmp_path):
    out = tmp_path / "tilt"
    args = ["tilt", "--out", str(out), "--ranges", "50", "--cubes", "solid_metal"]
    result = runner.invoke(app, [*args, "--tilts", "0,20", "--azimuths", "0", "--workers", "0"])
    assert result.exit_code == 0, result.output
    assert "| solid_metal | 50 | LRT | 0 | 20 |" in result.output  # both tilts acquired
    for name in ("tilt.nc", "tilt.png", "signal.png", "summary.md"):
        assert (out / name).is_file()
    for bad, message in (
        (["tilt", "--cubes", "prism"], "--cubes has ['prism']"),
        (["tilt", "--tilts", "0,x"], "--tilts is '0,x'"),
        (["oct", "--ranges", "5,5,9"], "values repeat"),
        (["oct", "--ranges", "5,9"], "at least three"),
        (["oct", "--config", str(tmp_path / "none.toml")], "does not exist"),
    ):
        result = runner.invoke(app, [*bad, "--out", str(tmp_path / "refused")])
        assert result.exit_code == 2 and message in result.output, (bad, result.output)
    assert not (tmp_path / "refused").exists()


@pytest.mark.slow
def test_distortion_commands(tmp_path):
    out = tmp_path / "lens"
    result = runner.invoke(
        app, ["distortion", "lens", "--out", str(out), "--frames", "12", "--no-splined"]
    )
    assert result.exit_code == 0, result.output
    assert "| LENSMODEL_OPENCV8 |" in result.output
    for name in ("summary.md", "lens.png", "fitted-0.cameramodel"):
        assert (out / name).is_file()
    from avgsim.pipeline.iload import Iload, default_iload

    # the fitted ILOAD loads, keeps the targets and OCT, and its FL is the fit's
    fitted = Iload.from_toml(out / "iload_lens.toml")
    assert fitted.srt == default_iload().srt and fitted.oct == default_iload().oct
    assert fitted.imager.fl == pytest.approx(3643.0, rel=TOL["lens_fit_fl_rel"])
    for bad, message in (
        (["distortion", "lens", "--board", "painted"], "expected drawn or rendered"),
        (["distortion", "lens", "--disc-radius", "0.05"], "--disc-radius"),
        (["distortion", "cornercube", "--target", "xrt"], "expected srt or lrt"),
        (["distortion", "cornercube", "--cube", "hollow"], "no refraction"),
        (["distortion", "cornercube", "--tilts", "a"], "--tilts is 'a'"),
        (["distortion", "centroid", "--targets", "srt,xrt"], "expected srt, lrt or srt,lrt"),
        (["distortion", "centroid", "--targets", "lrt,lrt"], "expected srt, lrt or srt,lrt"),
        (["distortion", "centroid", "--supersample", "1"], "--supersample"),
    ):
        result = runner.invoke(app, [*bad, "--out", str(tmp_path / "refused")])
        assert result.exit_code == 2 and message in result.output, (bad, result.output)
    assert not (tmp_path / "refused").exists()


# -- bad input: exit status 2 and a message, within a time limit -----------------------------


@contextlib.contextmanager
def time_limit(seconds):
    """Fail the test, rather than hang the suite, if the block runs past ``seconds``."""

    def expire(signum, frame):
        raise TimeoutError(f"still running after {seconds} s")

    old = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def refused(args, *fragments, limit=30):
    """Run the CLI with ``args``; it must exit 2 with a message holding every fragment,
    within ``limit`` seconds and without a traceback."""
    with time_limit(limit):
        result = runner.invoke(app, [str(a) for a in args])
    assert result.exit_code == 2, (args, result.output, result.exception)
    assert isinstance(result.exception, SystemExit), result.exception
    assert "Traceback" not in result.output
    for f in fragments:
        assert f in result.output, (args, f, result.output)
    return result


def trajectory_csv(path, ranges, step=0.1):
    rows = ["time_s,x_m,y_m,z_m,pitch_deg,yaw_deg,roll_deg"]
    rows += [f"{k * step},{r},0.0,0.0,0,0,0" for k, r in enumerate(ranges)]
    path.write_text("\n".join(rows) + "\n")
    return path


# -- inputs outside the physical envelope: refused at once, never run -----------------


@pytest.mark.parametrize(
    "ranges, fragment",
    [((0.01, 0.02), "0.01 m"), ((20.0, 1000.0), "1000 m"), ((5.0, 1.0), "1 m")],
)
def test_trajectory_files_get_the_configuration_range_bounds(tmp_path, ranges, fragment):
    bounds = {f.name: f.metadata for f in dataclasses.fields(ApproachConfig)}
    low, high = bounds["start_range"]["low"], bounds["start_range"]["high"]
    assert not all(low <= r <= high for r in ranges)  # the case is outside the bounds
    tr = trajectory_csv(tmp_path / "t.csv", ranges)
    out = tmp_path / "out"
    refused(["approach", "--out", out, "--trajectory", tr], fragment, f"{low:g} to {high:g} m")
    assert not out.exists()


def test_a_trajectory_longer_than_the_duration_bound_is_refused(tmp_path):
    tr = trajectory_csv(tmp_path / "t.csv", [20.0, 10.0], step=5000.0)
    refused(["approach", "--out", tmp_path / "o", "--trajectory", tr], "5000 s")


@pytest.mark.parametrize(
    "option, value",
    [
        ("--duration", "1e300"),
        ("--duration", "nan"),
        ("--start-range", "inf"),
        ("--start-range", "0.01"),
        ("--spp", "100000000"),
        ("--max-cycles", "10000000000"),
        ("--range-estimate", "nan"),
        ("--sun-phase-deg", "-inf"),
    ],
)
def test_approach_options_outside_their_bounds(tmp_path, option, value):
    refused(
        ["approach", "--out", tmp_path / "o", option, value], option.lstrip("-").replace("-", "_")
    )
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "command",
    [
        ["cycle"],
        ["demo", "--out", "o"],
        ["approach", "--out", "o"],
        ["render", "--out", "o"],
        ["process", ".", "--range-estimate", "10"],
        ["oct", "--out", "o"],
        ["campaign", "--out", "o"],
        ["tilt", "--out", "o"],
        ["distortion", "lens", "--out", "o"],
        ["distortion", "cornercube", "--out", "o"],
        ["distortion", "centroid", "--out", "o"],
    ],
)
@pytest.mark.parametrize("seed", [-1, SEED_MAX + 1, 2**64])
def test_every_seed_option_is_bounded(tmp_path, monkeypatch, command, seed):
    monkeypatch.chdir(tmp_path)
    refused([*command, "--seed", seed], "seed")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "args",
    [
        ["render", "--az", "nan"],
        ["render", "--el", "inf"],
        ["render", "--pitch", "nan"],
        ["render", "--yaw", "-inf"],
        ["render", "--roll", "nan"],
        ["render", "--range", "nan"],
        ["oct", "--max-tilt-deg", "nan"],
        ["cycle", "--noise", "inf"],
    ],
)
def test_non_finite_numbers_are_refused(tmp_path, args):
    # bounded options fail click's range check, unbounded ones _finite: either names it
    refused([*args] + (["--out", tmp_path / "o"] if args[0] != "cycle" else []), args[1])


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["oct", "--ranges", "nan,5,10"], "finite"),
        (["oct", "--ranges", "5,inf,10"], "finite"),
        (["oct", "--ranges", "-5,5,10"], "> 0"),
        (["tilt", "--ranges", "5,nan"], "finite"),
        (["tilt", "--tilts", "0,inf"], "finite"),
        (["distortion", "cornercube", "--ranges", "3,nan"], "finite"),
        (["distortion", "cornercube", "--ranges", "0,3"], "> 0"),
        (["distortion", "centroid", "--ranges", "30,nan"], "finite"),
    ],
)
def test_grids_with_non_finite_or_non_positive_values(tmp_path, args, fragment):
    out = tmp_path / "o"
    refused([*args, "--out", out], args[-2] if args[0] != "distortion" else "--ranges", fragment)
    assert not out.exists()


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["oct", "--validation-poses", "1000000000"], "--validation-poses"),
        (["campaign", "--approaches", "1000000000"], "--approaches"),
        (["campaign", "--workers", "100000"], "--workers"),
        (["distortion", "lens", "--frames", "1000000"], "--frames"),
        (["tilt", "--tilts", "0,95"], "below 90"),
        (["tilt", "--ranges", ",".join(str(5 + k) for k in range(1001))], "at most 1000"),
    ],
)
def test_the_amount_of_work_is_bounded(tmp_path, args, fragment):
    refused([*args, "--out", tmp_path / "o"], fragment)
    assert not (tmp_path / "o").exists()


def test_an_unreachable_dask_scheduler_is_a_usage_error(tmp_path, monkeypatch):
    monkeypatch.setattr(sweep, "CONNECT_TIMEOUT_S", 1)
    refused(
        [
            "campaign",
            "--out",
            tmp_path / "c",
            "--approaches",
            "2",
            "--scheduler",
            "tcp://127.0.0.1:9",
        ],
        "cannot be reached",
    )
    refused(
        ["campaign", "--out", tmp_path / "c", "--approaches", "2", "--scheduler", "nowhere"],
        "not an address",
    )


# -- files that are not what they claim -----------------------------------------------


@pytest.mark.parametrize("what", ["folder", "bytes", "empty", "nul"])
def test_config_and_trajectory_files_that_are_not_text(tmp_path, what):
    path = tmp_path / "input"
    if what == "folder":
        path.mkdir()
    elif what == "bytes":
        path.write_bytes(np.random.default_rng(3).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    elif what == "nul":
        path.write_bytes(b"time_s,x_m\x00,y_m\n1,2\x00,3\n")
    else:
        path.write_bytes(b"")
    out = tmp_path / "out"
    if what != "empty" and what != "nul":
        refused(["approach", "--out", out, "--config", path], str(path))
        refused(["config", "show", "--config", path], str(path))
    refused(["approach", "--out", out, "--trajectory", path], "input")
    assert not out.exists()


def test_top_level_keys_beside_a_config_table_are_refused(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('seed = 7\n[config]\nduration = 2.0\n[run]\niload = "x"\n')
    with pytest.raises(ConfigError, match="top-level key 'seed'"):
        load_config(path)
    # a run's own config.toml ([config] beside [run] and [versions]) still loads
    path.write_text('[config]\nduration = 2.0\n[run]\niload = "x"\n[versions]\na = "1"\n')
    assert load_config(path).duration == 2.0
    path.write_text("config = 3\n")
    with pytest.raises(ConfigError, match="expected a \\[config\\] table"):
        load_config(path)


def test_an_output_folder_that_cannot_be_created(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    for args in (
        ["approach", "--max-cycles", "1"],
        ["render"],
        ["oct"],
        ["campaign", "--approaches", "1"],
        ["tilt"],
        ["distortion", "lens"],
        ["distortion", "cornercube"],
    ):
        refused([*args, "--out", blocker / "sub"], "cannot create the output folder")
        refused([*args, "--out", blocker], "is not a folder")


def test_process_checks_its_inputs_before_any_work(tmp_path):
    frames = tmp_path / "frames"
    frames.mkdir()
    (frames / "a.txt").write_text("")
    refused(["process", frames, "--range-estimate", "10", "--layers"], "no .exr layer files")
    refused(
        ["process", frames, "--range-estimate", "10", "--out", tmp_path / "missing" / "r.jsonl"],
        "not a writable folder",
    )
    refused(["process", frames, "--range-estimate", "nan"], "--range-estimate")
    # pairs are matched by cycle number, not by position in a sorted listing
    from avgsim.pipeline.frames import write_png

    write_png(frames / "0001_fg.png", np.zeros((8, 8), np.uint8))
    write_png(frames / "0002_bg.png", np.zeros((8, 8), np.uint8))
    refused(
        ["process", frames, "--range-estimate", "10", "--out", tmp_path / "r.jsonl"],
        "0001_fg.png has no background partner (expected 0001_bg.png)",
        "0002_bg.png has no foreground partner",
    )
    assert not (tmp_path / "r.jsonl").exists()


# -- signals, and folders holding a run -------------------------------------------------


class _Signalling:
    """SpotFrameSource that sends ``signum`` to this process at the cycles ``at``."""

    def __init__(self, iload, signum, at):
        self.inner = SpotFrameSource(iload, seed=1)
        self.signum, self.at, self.calls = signum, set(at), 0

    def __call__(self, request, pose):
        pair = self.inner(request, pose)
        self.calls += 1
        if self.calls in self.at:
            os.kill(os.getpid(), self.signum)
        return pair


@pytest.fixture
def drawn_frames(monkeypatch):
    """The approach command on drawn spots (no renderer), optionally signalled."""
    plan = {"signum": signal.SIGTERM, "at": ()}

    def frame_source(self, iload, *, keep_layers=False, sensor=None):
        return _Signalling(iload, plan["signum"], plan["at"])

    monkeypatch.setattr(ApproachConfig, "frame_source", frame_source)
    return plan


def read_rows(out):
    with open(out / "cycles.csv") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
@pytest.mark.slow
def test_a_signal_leaves_a_complete_run(tmp_path, monkeypatch, drawn_frames, signum):
    drawn_frames.update(signum=signum, at=(23,))
    from avgsim.calibration import plots

    real = plots.approach_plots

    def plots_signalled(*args, **kwargs):
        os.kill(os.getpid(), signum)  # a second signal while the run writes its files
        return real(*args, **kwargs)

    monkeypatch.setattr(plots, "approach_plots", plots_signalled)
    out = tmp_path / "run"
    with time_limit(120):
        result = runner.invoke(
            app,
            [
                "approach",
                "--out",
                str(out),
                "--duration",
                "6",
                "--save-every",
                "5",
                "--start-range",
                "40",
            ],
        )
    assert result.exit_code == 128 + signum, result.output
    rows = read_rows(out)
    assert 20 <= len(rows) < 60  # cut short, after the cycle that was being flown
    assert len(pq.read_table(out / "cycles.parquet")) == len(rows)
    saved = sorted(int(p.name[5:10]) for p in (out / "frames").glob("cycle*_fg.png"))
    assert saved and max(saved) < len(rows)  # every saved frame has its table row
    assert saved == sorted(int(p.name[5:10]) for p in (out / "frames").glob("cycle*_bg.png"))
    assert "interrupted" in (out / "summary.md").read_text().lower()
    for name in ("range.png", "errors.png", "modes.png", "timing.json", "config.toml"):
        assert (out / name).stat().st_size > 0
    assert not list(out.rglob("*.part"))


@pytest.mark.slow
def test_overwrite_replaces_the_previous_run_and_nothing_else(tmp_path, drawn_frames):
    out = tmp_path / "run"
    args = ["approach", "--out", str(out), "--start-range", "40", "--save-every", "5"]
    assert runner.invoke(app, [*args, "--duration", "3"]).exit_code == 0
    first = sorted(p.name for p in (out / "frames").iterdir())
    (out / "notes.txt").write_text("mine")
    refused([*args, "--duration", "1"], "--overwrite")
    assert sorted(p.name for p in (out / "frames").iterdir()) == first
    result = runner.invoke(app, [*args, "--duration", "1", "--overwrite"])
    assert result.exit_code == 0, result.output
    frames = sorted(p.name for p in (out / "frames").iterdir())
    assert frames and set(frames) < set(first)  # the longer run's later frames are gone
    rows = read_rows(out)
    assert [int(r["cycle"]) for r in rows] == list(range(len(rows)))
    assert float(rows[-1]["time_s"]) <= 1.0 < 3.0  # the table is the new run's alone
    assert (out / "notes.txt").read_text() == "mine"


def test_demo_refuses_an_existing_run(tmp_path):
    out = tmp_path / "demo"
    out.mkdir()
    (out / "summary.md").write_text("a previous run")
    refused(["demo", "--out", out, "--max-cycles", "1"], "--overwrite")
    assert (out / "summary.md").read_text() == "a previous run"

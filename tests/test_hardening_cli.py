"""The command line against bad input, signals and used folders (docs/validation.md).

Every bad input ends with exit status 2 and a message naming the option, file or field,
never a traceback and never a hang; SIGINT and SIGTERM leave a complete run; a command that
writes a folder refuses an existing run unless told to replace it.
"""

import contextlib
import csv
import dataclasses
import os
import signal

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from avgsim.calibration import sweep
from avgsim.cli import app
from avgsim.pipeline.synthetic import SpotFrameSource
from avgsim.sim.config import SEED_MAX, ApproachConfig, ConfigError, load_config

runner = CliRunner()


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

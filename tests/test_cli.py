"""The avgsim command line."""

import dataclasses
import json
import re
import tomllib

import numpy as np
import pytest
from typer.testing import CliRunner

from avgsim.cli import app
from avgsim.pipeline import messages
from avgsim.pipeline.attitude import matrix_from_euler_pyr
from avgsim.pipeline.frames import read_frame
from avgsim.render.exr import camera_from_metadata, read_layers
from avgsim.sim.config import ApproachConfig, load_config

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
    np.testing.assert_allclose(table[:, 5], az, atol=1e-4)
    np.testing.assert_allclose(table[:, 6], el, atol=1e-4)
    # the Spot Cluster Centroid (eqs 6-12) from the table's own spots: lit pixels summed,
    # mean intensity sum I / N, X and Y the sum-I-weighted means of the spots' centroids
    line = next(s for s in result.output.splitlines() if s.startswith("Spot Cluster Centroid"))
    values = [float(v) for v in re.findall(r"-?\d+\.?\d*", line.split(":", 1)[1])]
    c_n, c_mean, c_x, c_y, c_az, c_el = values
    assert c_n == n.sum()
    assert c_mean == pytest.approx(sum_i.sum() / n.sum(), abs=0.05)  # printed to 0.1 DN
    # the table's X, Y are rounded to 0.0005 px, the cluster's too
    assert c_x == pytest.approx((sum_i * x).sum() / sum_i.sum(), abs=1e-3)
    assert c_y == pytest.approx((sum_i * y).sum() / sum_i.sum(), abs=1e-3)
    assert c_az == pytest.approx(np.degrees(np.arctan(-(c_y - c0) / fl)), abs=1e-4)
    assert c_el == pytest.approx(
        np.degrees(np.arctan((c_x - c0) / np.hypot(c_y - c0, fl))), abs=1e-4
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
    np.testing.assert_allclose(R_ws, R_st.T, atol=1e-12)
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
    assert fitted.imager.fl == pytest.approx(3643.0, rel=1e-3)
    for bad, message in (
        (["distortion", "lens", "--board", "painted"], "expected drawn or rendered"),
        (["distortion", "lens", "--disc-radius", "0.05"], "--disc-radius"),
        (["distortion", "cornercube", "--target", "xrt"], "expected srt or lrt"),
        (["distortion", "cornercube", "--cube", "hollow"], "no refraction"),
        (["distortion", "cornercube", "--tilts", "a"], "--tilts is 'a'"),
    ):
        result = runner.invoke(app, [*bad, "--out", str(tmp_path / "refused")])
        assert result.exit_code == 2 and message in result.output, (bad, result.output)
    assert not (tmp_path / "refused").exists()

"""The avgsim command line."""

import re

from typer.testing import CliRunner

from avgsim.cli import app

runner = CliRunner()


def test_cycle_prints_the_spot_table():
    result = runner.invoke(app, ["cycle", "--seed", "3", "--spots", "6"])
    assert result.exit_code == 0, result.output
    rows = [line for line in result.output.splitlines() if re.match(r"^\s+\d+\s+\d+\s+\d+\s", line)]
    assert len(rows) == 6
    # Every reported spot lies within 0.2 px of a generated reflector (last column).
    assert all(float(row.split()[-1]) < 0.2 for row in rows)
    assert "Spot Cluster Centroid" in result.output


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


def test_approach_writes_its_output_folder(tmp_path):
    out = tmp_path / "run"
    args = ["approach", "--out", str(out), "--start-range", "30", "--end-range", "28"]
    result = runner.invoke(app, [*args, "--duration", "0.4", "--save-every", "2"])
    assert result.exit_code == 0, result.output
    for name in ("cycles.csv", "summary.md", "config.toml", "trajectory.csv", "timing.json"):
        assert (out / name).is_file(), name
    assert (out / "frames" / "cycle00000_fg.png").is_file()
    assert (out / "frames" / "cycle00002.exr").is_file()
    assert "| range band (m) |" in result.output
    lines = (out / "cycles.csv").read_text().splitlines()
    assert len(lines) == 1 + 4  # header + acquisition (0.2 s) + three track cycles


def test_approach_refuses_bad_arguments_and_keeps_the_folder(tmp_path):
    out = tmp_path / "kept"
    out.mkdir()
    (out / "precious.txt").write_text("keep me")
    result = runner.invoke(app, ["approach", "--out", str(out), "--duration", "0.4"])
    assert result.exit_code == 2 and "not an empty folder" in result.output
    assert sorted(p.name for p in out.iterdir()) == ["precious.txt"]
    fresh = tmp_path / "fresh"
    result = runner.invoke(app, ["approach", "--out", str(fresh), "--cube", "prism"])
    assert result.exit_code == 2 and "--cube is 'prism'" in result.output
    bad = tmp_path / "bad.csv"
    bad.write_text("time_s,x_m\n0,1\n")
    result = runner.invoke(app, ["approach", "--out", str(fresh), "--trajectory", str(bad)])
    assert result.exit_code == 2 and "columns" in result.output
    assert not fresh.exists()  # nothing written for a refused run


def test_demo_smoke(tmp_path):
    """The README's main-job command with a reduced cycle count."""
    result = runner.invoke(app, ["demo", "--out", str(tmp_path / "d"), "--max-cycles", "3"])
    assert result.exit_code == 0, result.output
    assert "3 cycles" in (tmp_path / "d" / "summary.md").read_text()

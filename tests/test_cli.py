"""The avgsim command line."""

import re

from typer.testing import CliRunner

from avgsim.cli import app

runner = CliRunner()


def test_demo_prints_the_spot_table():
    result = runner.invoke(app, ["demo", "--seed", "3", "--spots", "6"])
    assert result.exit_code == 0, result.output
    rows = [line for line in result.output.splitlines() if re.match(r"^\s+\d+\s+\d+\s+\d+\s", line)]
    assert len(rows) == 6
    # Every reported spot lies within 0.2 px of a generated reflector (last column).
    assert all(float(row.split()[-1]) < 0.2 for row in rows)
    assert "Spot Cluster Centroid" in result.output


def test_demo_is_deterministic():
    a = runner.invoke(app, ["demo", "--seed", "5"]).output
    b = runner.invoke(app, ["demo", "--seed", "5"]).output
    strip = lambda s: re.sub(r"in [\d.]+ ms", "", s)  # noqa: E731
    assert strip(a) == strip(b)


def test_bad_arguments_give_clear_errors():
    result = runner.invoke(app, ["demo", "--threshold", "300"])
    assert result.exit_code != 0
    assert "--threshold" in result.output
    result = runner.invoke(app, ["nonsense"])
    assert result.exit_code != 0


def test_info_reports_llvm():
    result = runner.invoke(app, ["info"])
    assert result.exit_code == 0, result.output
    assert "DRJIT_LIBLLVM_PATH" in result.output

"""scripts/gpu_check.sh and scripts/gpu_compare.py: the GPU path's check, without a GPU."""

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _compare_module():
    spec = importlib.util.spec_from_file_location("gpu_compare", ROOT / "scripts/gpu_compare.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_without_a_cuda_device_the_check_says_so_and_passes():
    env = {**os.environ, "NVIDIA_SMI": "/nonexistent/nvidia-smi"}
    run = subprocess.run(
        ["bash", str(ROOT / "scripts/gpu_check.sh")], env=env, capture_output=True, text=True
    )
    assert run.returncode == 0
    assert "no CUDA device" in run.stdout
    bad = subprocess.run(
        ["bash", str(ROOT / "scripts/gpu_check.sh"), "a", "b"], env=env, capture_output=True,
        text=True,
    )  # fmt: skip
    assert bad.returncode == 2 and "at most one argument" in bad.stderr


def _save(path, spots, sun):
    np.savez(
        path, meta=json.dumps({}), pose0_spots_850=np.asarray(spots, float),
        pose0_sun_850=np.asarray(sun, float),
    )  # fmt: skip


@pytest.mark.parametrize("seed", [0, 1])
def test_the_comparison_passes_render_noise_and_fails_a_real_difference(tmp_path, seed):
    """Spot totals drawn with the comparison's own render noise (1% each) pass; a spot 10%
    off, or a frame mean 5% off, fails, and the command exits 1 on it."""
    gc = _compare_module()
    rng = np.random.default_rng(seed)
    truth = rng.uniform(1e6, 1e9, 12)
    a = truth * (1 + gc.SPOT_REL_ERROR * rng.standard_normal(12))
    b = truth * (1 + gc.SPOT_REL_ERROR * rng.standard_normal(12))
    _save(tmp_path / "a.npz", a, 3.0e4)
    _save(tmp_path / "b.npz", b, 3.0e4 * 1.005)
    assert all(ok for *_, ok in gc.compare(tmp_path / "a.npz", tmp_path / "b.npz"))
    assert gc.main(["", "compare", str(tmp_path / "a.npz"), str(tmp_path / "b.npz")]) == 0
    off = b.copy()
    off[3] *= 1.10
    _save(tmp_path / "c.npz", off, 3.0e4)
    rows = gc.compare(tmp_path / "a.npz", tmp_path / "c.npz")
    assert [key for key, *_, ok in rows if not ok] == ["pose0_spots_850[3]"]
    assert gc.main(["", "compare", str(tmp_path / "a.npz"), str(tmp_path / "c.npz")]) == 1
    _save(tmp_path / "d.npz", b, 3.0e4 * 1.05)
    assert [
        key for key, *_, ok in gc.compare(tmp_path / "a.npz", tmp_path / "d.npz") if not ok
    ] == ["pose0_sun_850"]


def test_a_variant_named_in_the_environment_is_set_or_refused():
    """AVGSIM_VARIANT: llvm_ad_mono is set as named; an unknown name is an error that says
    what is expected, not a quiet fall back."""
    code = "from avgsim.render import use_variant; print(use_variant())"
    ok = subprocess.run(
        [sys.executable, "-c", code],
        env={**os.environ, "AVGSIM_VARIANT": "llvm_ad_mono"}, capture_output=True, text=True,
    )  # fmt: skip
    assert ok.returncode == 0 and ok.stdout.strip().endswith("llvm_ad_mono")
    bad = subprocess.run(
        [sys.executable, "-c", code],
        env={**os.environ, "AVGSIM_VARIANT": "scalar_rgb"}, capture_output=True, text=True,
    )  # fmt: skip
    assert bad.returncode != 0
    assert "AVGSIM_VARIANT is 'scalar_rgb'" in bad.stderr and "llvm_ad_mono" in bad.stderr


def test_the_command_line_reports_a_variant_it_cannot_set_without_a_traceback(tmp_path):
    out = tmp_path / "render-out"
    run = subprocess.run(
        [sys.executable, "-m", "avgsim", "render", "--range", "10", "--out", str(out)],
        env={**os.environ, "AVGSIM_VARIANT": "cuda_mono_nonsense"}, capture_output=True,
        text=True,
    )  # fmt: skip
    assert run.returncode == 2
    assert run.stderr.startswith("avgsim: use_variant(): AVGSIM_VARIANT is 'cuda_mono_nonsense'")
    assert "Traceback" not in run.stderr and not out.exists()

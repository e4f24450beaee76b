"""Locating the LLVM runtime for Dr.Jit, and keeping Mitsuba out of the flight pipeline."""

import subprocess
import sys

import pytest

from avgsim.llvm import (
    LLVMNotFoundError,
    configure_llvm,
    find_llvm_libraries,
    require_llvm,
)


def _fake_libs(folder, *names):
    folder.mkdir(parents=True, exist_ok=True)
    for name in names:
        (folder / name).write_bytes(b"\x7fELF")
    return str(folder)


def test_prefers_newest_supported_library(tmp_path):
    d = _fake_libs(
        tmp_path / "lib", "libLLVM-14.so.1", "libLLVM-15.so", "libLLVM.so.19.1", "libLLVM-17.so"
    )
    found = find_llvm_libraries([d])
    assert [lib.major for lib in found] == [19, 17, 15, 14]
    env = {}
    assert configure_llvm([d], env) == str(tmp_path / "lib" / "libLLVM.so.19.1")
    assert env["DRJIT_LIBLLVM_PATH"].endswith("libLLVM.so.19.1")


def test_version_from_llvm_folder(tmp_path):
    d = _fake_libs(tmp_path / "usr" / "lib" / "llvm-18" / "lib", "libLLVM.so")
    assert [lib.major for lib in find_llvm_libraries([d])] == [18]


def test_only_old_llvm_gives_actionable_error(tmp_path):
    d = _fake_libs(tmp_path / "lib", "libLLVM-14.so.1", "libLLVM-15.so")
    env = {}
    assert configure_llvm([d], env) is None and "DRJIT_LIBLLVM_PATH" not in env
    with pytest.raises(LLVMNotFoundError) as info:
        require_llvm([d], env)
    msg = str(info.value)
    assert msg.startswith("require_llvm(): no shared LLVM >= 16")
    assert "libLLVM-15.so (LLVM 15)" in msg and "apt-get install -y libllvm19" in msg


def test_user_setting_is_respected_or_rejected(tmp_path):
    d = _fake_libs(tmp_path / "lib", "libLLVM-19.so", "libLLVM-15.so")
    mine = str(tmp_path / "lib" / "libLLVM-19.so")
    assert require_llvm([], {"DRJIT_LIBLLVM_PATH": mine}) == mine
    with pytest.raises(LLVMNotFoundError, match="does not exist"):
        require_llvm([d], {"DRJIT_LIBLLVM_PATH": str(tmp_path / "nowhere.so")})
    with pytest.raises(LLVMNotFoundError, match="older than LLVM 16"):
        require_llvm([d], {"DRJIT_LIBLLVM_PATH": str(tmp_path / "lib" / "libLLVM-15.so")})


def _python(code):
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)


def test_pipeline_import_loads_no_renderer():
    r = _python(
        "import sys, avgsim.pipeline\n"
        "bad = [m for m in ('mitsuba', 'drjit', 'mrcal', 'cv2') if m in sys.modules]\n"
        "print(bad)"
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def test_drjit_cpu_backend_runs_with_the_configured_llvm():
    # The LLVM 14/15 failure mode was a code-generation crash on min/max: compile exactly that.
    r = _python(
        "import avgsim, os\n"
        "import drjit as dr\n"
        "from drjit.llvm import Float\n"
        "x = Float([1.0, 5.0, -2.0])\n"
        "y = dr.minimum(dr.maximum(x, 0.0), 2.0)\n"
        "print(os.environ['DRJIT_LIBLLVM_PATH'], dr.sum(y)[0])"
    )
    assert r.returncode == 0, r.stderr
    path, total = r.stdout.split()
    assert float(total) == 3.0
    assert "LLVM" in path

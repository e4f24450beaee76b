"""Locate a shared LLVM library that Dr.Jit's CPU backend can use.

Dr.Jit (under Mitsuba's ``llvm_*`` variants) loads ``libLLVM`` at run time. The LLVM 14/15
libraries that Debian 12 installs by default crash its code generator ("Cannot select:
fminimum"), so avgsim looks for LLVM >= 16 itself and points ``DRJIT_LIBLLVM_PATH`` at it
before Dr.Jit is imported. ``configure_llvm`` (run when ``avgsim`` is imported) never raises,
so the flight pipeline works on machines without LLVM; ``require_llvm`` is what renderer code
calls and it raises :class:`LLVMNotFoundError` with the command that fixes the machine.
"""

import glob
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "MIN_LLVM_MAJOR",
    "VARIANTS",
    "LLVMLibrary",
    "LLVMNotFoundError",
    "VariantError",
    "configure_llvm",
    "find_llvm_libraries",
    "forced_variant",
    "require_llvm",
]

MIN_LLVM_MAJOR = 16
ENV_VAR = "DRJIT_LIBLLVM_PATH"
INSTALL_HINT = (
    "install it with 'apt-get update && apt-get install -y libllvm19' (Debian 12 / Ubuntu), "
    "'brew install llvm' (macOS), or point DRJIT_LIBLLVM_PATH at a libLLVM of version "
    f">= {MIN_LLVM_MAJOR}"
)

SEARCH_DIRS = (
    "/usr/lib/x86_64-linux-gnu",
    "/usr/lib/aarch64-linux-gnu",
    "/usr/lib64",
    "/usr/lib",
    "/usr/local/lib",
    "/usr/lib/llvm-*/lib",
    "/usr/local/opt/llvm/lib",
    "/opt/homebrew/opt/llvm/lib",
)

# libLLVM-19.so, libLLVM.so.19.1, libLLVM-14.0.6.so.1, libLLVM.19.dylib, libLLVM.dylib
_NAME = re.compile(r"^libLLVM(?:[-.](?P<major>\d+)(?:\.\d+)*)?\.(?:so|dylib)(?:\.(?P<soname>\d+))?")
_DIR_VERSION = re.compile(r"llvm-(\d+)")


class LLVMNotFoundError(RuntimeError):
    """No shared LLVM library of a version Dr.Jit's CPU backend supports was found."""


class VariantError(RuntimeError):
    """The Mitsuba variant named in ``AVGSIM_VARIANT`` is unknown or cannot be set here
    (``render.use_variant``)."""


#: The Mitsuba variants avgsim renders with (``render.use_variant``).
VARIANTS = ("llvm_ad_mono", "cuda_ad_mono")


def forced_variant(environ=os.environ):
    """The variant ``AVGSIM_VARIANT`` names, or None when it is unset or empty.

    Raises
    ------
    VariantError
        For a name that is not one of ``VARIANTS``.
    """
    forced = environ.get("AVGSIM_VARIANT", "").strip()
    if forced and forced not in VARIANTS:
        raise VariantError(
            f"use_variant(): AVGSIM_VARIANT is {forced!r}; expected one of {VARIANTS}"
        )
    return forced or None


@dataclass(frozen=True, order=True)
class LLVMLibrary:
    """A shared LLVM library and its major version (None when it cannot be told)."""

    major: int
    path: str


def _major_version(path):
    """Major version of a libLLVM file from its name or folder, or None."""
    m = _NAME.match(os.path.basename(path))
    if m is None:
        return None
    for group in (m.group("major"), m.group("soname")):
        if group is not None:
            return int(group)
    d = _DIR_VERSION.search(path)
    return int(d.group(1)) if d else None


def find_llvm_libraries(search_dirs=SEARCH_DIRS):
    """All shared LLVM libraries found, newest first.

    Parameters
    ----------
    search_dirs : sequence of str
        Folders to look in; shell wildcards are expanded.

    Returns
    -------
    list of LLVMLibrary
        Every ``libLLVM*.so*`` / ``libLLVM*.dylib`` whose major version could be read,
        sorted by decreasing version.
    """
    found = {}
    for pattern in search_dirs:
        for folder in sorted(glob.glob(pattern)):
            for path in glob.glob(os.path.join(folder, "libLLVM*")):
                major = _major_version(path)
                if major is None or not os.path.isfile(path):
                    continue
                real = os.path.realpath(path)
                if real not in found or found[real].major < major:
                    found[real] = LLVMLibrary(major, path)
    return sorted(found.values(), reverse=True)


def _usable(path):
    major = _major_version(path)
    return os.path.isfile(path) and (major is None or major >= MIN_LLVM_MAJOR)


def configure_llvm(search_dirs=SEARCH_DIRS, environ=os.environ):
    """Point ``DRJIT_LIBLLVM_PATH`` at a usable libLLVM unless the user already did.

    Returns the path in effect, or None when no usable library exists. Never raises, and
    changes nothing once Dr.Jit has been imported (it reads the variable only at load time).
    """
    current = environ.get(ENV_VAR)
    if current and _usable(current):
        return current
    if environ is os.environ and "drjit" in sys.modules:
        return current or None  # Dr.Jit has read the variable already: changing it is moot
    for lib in find_llvm_libraries(search_dirs):
        if lib.major >= MIN_LLVM_MAJOR:
            environ[ENV_VAR] = lib.path
            return lib.path
    return None


def require_llvm(search_dirs=SEARCH_DIRS, environ=os.environ):
    """Return the usable libLLVM path, configuring it if needed, or raise.

    Raises
    ------
    LLVMNotFoundError
        When ``DRJIT_LIBLLVM_PATH`` names a missing or too-old library, or when the search
        finds no library of version >= ``MIN_LLVM_MAJOR``. The message lists what was found
        and the command that installs a suitable one.
    """
    current = environ.get(ENV_VAR)
    if current and not _usable(current):
        why = "does not exist" if not os.path.isfile(current) else "is older than LLVM 16"
        raise LLVMNotFoundError(
            f"require_llvm(): {ENV_VAR}={current!r} {why}; Dr.Jit's CPU backend needs "
            f"LLVM >= {MIN_LLVM_MAJOR}: {INSTALL_HINT}"
        )
    path = configure_llvm(search_dirs, environ)
    if path is None:
        found = find_llvm_libraries(search_dirs)
        seen = ", ".join(f"{Path(lib.path).name} (LLVM {lib.major})" for lib in found) or "none"
        raise LLVMNotFoundError(
            f"require_llvm(): no shared LLVM >= {MIN_LLVM_MAJOR} found for Dr.Jit's CPU backend "
            f"(found: {seen}; LLVM 14/15 crash with 'Cannot select: fminimum'); {INSTALL_HINT}"
        )
    return path

"""Build and load the C++ kernels of this folder: compiled once per source and machine, at first use.

``fused.cpp`` is plain C++17 with a C ABI (no torch headers), compiled with the system's C++ compiler in about
a second into ``~/.cache/lftorch`` (``$LFTORCH_CACHE`` overrides it) and called through :mod:`ctypes`. The file
name carries a hash of the source, the compiler, the flags and the CPU's features, so an edited kernel is
rebuilt on its next use and a cache shared by different machines never serves code built for another CPU.
Where there is no compiler or the build fails, :func:`load` warns once and returns ``None``: the callers then
use the ``grid_sample`` path, which gives the same results.

Set ``LFTORCH_KERNEL=torch`` to skip the C++ kernels altogether.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

__all__ = ["load", "KernelUnavailableWarning", "cache_dir"]

_FLAGS = ("-O3", "-std=c++17", "-fPIC", "-shared", "-pthread")
_NATIVE = "-march=native"  # this machine's vector units (the cache key includes its CPU features)


class KernelUnavailableWarning(RuntimeWarning):
    """The C++ kernel could not be built or loaded; lftorch falls back to its ``grid_sample`` path."""


def cache_dir() -> Path:
    """Where built kernels are kept: ``$LFTORCH_CACHE`` or ``~/.cache/lftorch``."""
    return Path(os.environ.get("LFTORCH_CACHE") or Path.home() / ".cache" / "lftorch")


def _cpu_features() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            return next((line for line in fh if line.startswith(("flags", "Features"))), "")
    except OSError:
        return ""


def _compiler() -> str | None:
    return next((c for c in (os.environ.get("CXX"), "c++", "g++", "clang++") if c and shutil.which(c)), None)


def _compile(source: Path, compiler: str, flags: tuple[str, ...], target: Path) -> None:
    """Compile ``source`` into the shared library ``target``, atomically (a temporary file renamed over it)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=target.stem + "-", suffix=".so", dir=target.parent)
    os.close(fd)
    try:
        proc = subprocess.run([compiler, *flags, str(source), "-o", tmp], capture_output=True, text=True, timeout=300)
        if proc.returncode != 0:
            raise RuntimeError(f"{compiler} failed on {source.name}:\n{proc.stderr.strip()[-2000:]}")
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


@functools.lru_cache(maxsize=None)
def load(name: str) -> ctypes.CDLL | None:
    """The shared library built from ``<name>.cpp`` next to this file, or ``None`` (with one warning) where it
    cannot be built; ``None`` without a warning when ``LFTORCH_KERNEL=torch``."""
    if os.environ.get("LFTORCH_KERNEL", "").lower() == "torch":
        return None
    source = Path(__file__).with_name(f"{name}.cpp")
    compiler = _compiler()
    try:
        if compiler is None:
            raise RuntimeError("no C++ compiler found (tried $CXX, c++, g++, clang++)")
        version = subprocess.run([compiler, "--version"], capture_output=True, text=True, timeout=60).stdout
        for flags in ((*_FLAGS, _NATIVE), _FLAGS):  # a compiler without -march=native still builds portable code
            key = hashlib.sha256("\0".join([source.read_text(), version, *flags, _cpu_features()]).encode())
            target = cache_dir() / f"{name}-{key.hexdigest()[:16]}.so"
            try:
                if not target.exists():
                    _compile(source, compiler, flags, target)
                return ctypes.CDLL(str(target))
            except (RuntimeError, OSError, subprocess.SubprocessError) as exc:
                error = exc
        raise error
    except (RuntimeError, OSError, subprocess.SubprocessError) as exc:
        warnings.warn(KernelUnavailableWarning(
            f"lftorch's C++ kernel {name!r} is unavailable ({exc}); using the grid_sample path instead "
            f"(same results, slower). Set LFTORCH_KERNEL=torch to silence this."), stacklevel=3)
        return None

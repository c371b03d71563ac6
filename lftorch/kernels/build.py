"""Build and load the C++ kernels of this folder: compiled once per source, compiler and vector path, at first use.

The sources are plain C++17 with a C ABI (no torch headers), compiled with the system's C++ compiler (``$CXX``,
else ``c++``, ``g++``, ``clang++``; GCC >= 9 and clang >= 14 build them warning-free) into ``~/.cache/lftorch``
(``$LFTORCH_CACHE`` overrides it) and called through :mod:`ctypes`.

**Vector paths.** Each source is built for one of :data:`PATHS` — ``"avx512"``, ``"avx2"`` or ``"scalar"`` (no
vector flags: any CPU of the architecture) — with that path's flags and never ``-march=native``, so a library in a
cache shared by several machines runs on every machine that has the path's features. :func:`vector_path` picks
the best path this CPU runs; ``$LFTORCH_VECTOR_PATH`` forces one (an error where the CPU lacks it). Where a path
does not build (an old assembler), the next one down is tried.

**The cache.** A library's name carries a hash of the source and the headers beside it (``c_abi.h``), the
compiler's version and the flags (the path's among them), so an edited kernel is rebuilt on its next use. A build
is written to a temporary file, flushed to disk (``fsync``), made readable by everyone who can read the directory, and renamed over the target; a sidecar
``.sum`` file holds its size and SHA-256. A library is loaded only when it and its sidecar are owned by this user
(or root) and its size and hash match: a damaged (truncated) file is rebuilt, never loaded, and a file some other
user put there is left alone (this user's own build goes next to it, with the user id in its name). Temporaries
that a killed build left behind are removed once they are an hour old. A first build that takes more than 2 s
says so on stderr.

Where there is no compiler or every build fails, :func:`load` warns once and returns ``None``: the callers then use
the ``grid_sample`` path, which gives the same results. Set ``LFTORCH_KERNEL=torch`` to skip the C++ kernels.

**A cache that cannot be written** (a file where the folder should be, a full disk or quota, a read-only or
forbidden folder: ``ENOTDIR``/``EEXIST``, ``ENOSPC``, ``EDQUOT``, ``EROFS``, ``EACCES``, from the build's own file
operations or in the compiler's report) is no reason to try the next vector path, which would fail the same way
after as long a build: it stops the build at once and is reported once per process and cache folder, naming the
folder, the reason and the fix (``LFTORCH_CACHE=...``); every kernel then takes its torch path without building
(libraries already intact in the cache still load).
"""

from __future__ import annotations

import ctypes
import errno
import functools
import hashlib
import os
import platform
import shutil
import stat
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from pathlib import Path

__all__ = ["load", "KernelUnavailableWarning", "cache_dir", "vector_path", "runnable_paths", "PATHS"]

_FLAGS = ("-O3", "-std=c++17", "-fPIC", "-shared", "-pthread",
          "-ffp-contract=off")  # every path rounds as the scalar code does: one rounding per operation

# Vector paths, best first: (the CPU features they need, as /proc/cpuinfo names them; their compiler flags).
PATHS = {
    "avx512": (("avx512f", "avx512bw", "avx512vl", "avx512dq", "avx2", "fma", "f16c"),
               ("-mavx2", "-mfma", "-mf16c", "-mavx512f", "-mavx512bw", "-mavx512vl", "-mavx512dq")),
    "avx2": (("avx2", "fma", "f16c"), ("-mavx2", "-mfma", "-mf16c")),
    "scalar": ((), ()),
}

_STALE_SECONDS = 3600  # a temporary older than this is left from a killed build (builds time out at 300 s)
_PROGRESS_SECONDS = 2.0


class KernelUnavailableWarning(RuntimeWarning):
    """The C++ kernel could not be built or loaded; lftorch falls back to its ``grid_sample`` path."""


# The file system's refusals: the cache folder cannot take a build, whichever vector path is tried.
_CACHE_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.ENOTDIR, errno.EEXIST)


class _CacheUnwritable(OSError):
    """The cache folder refused a build (one of :data:`_CACHE_ERRNOS`); the message says where, why and the fix."""


_unwritable: dict[Path, str] = {}  # cache folder -> the fault already reported in this process


def _cache_fault(folder: Path, reason: str) -> _CacheUnwritable:
    full = reason.startswith((os.strerror(errno.ENOSPC), os.strerror(errno.EDQUOT)))
    return _CacheUnwritable(f"the kernel cache {folder} cannot be written: {reason}; "
                            f"{'free space there or ' if full else ''}point LFTORCH_CACHE at a writable folder "
                            f"(LFTORCH_CACHE=/path/to/folder)")


def _check_cache(folder: Path) -> None:
    """``_CacheUnwritable`` where ``folder`` (or a folder above it) is a file, or it cannot be made."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        if exc.errno in _CACHE_ERRNOS:
            what = "a file, not a folder" if os.path.lexists(folder) and not folder.is_dir() else exc.strerror
            raise _cache_fault(folder, what) from None
        raise


def _file_system_refusal(exc: OSError | str) -> str | None:
    """The reason (the OS's words) where ``exc`` (an OSError, or a compiler's report) is the file system refusing a
    write, else ``None``."""
    if isinstance(exc, OSError):
        return exc.strerror if exc.errno in _CACHE_ERRNOS else None
    return next((os.strerror(code) for code in _CACHE_ERRNOS[:4] if os.strerror(code) in exc), None)


def cache_dir() -> Path:
    """Where built kernels are kept: ``$LFTORCH_CACHE`` or ``~/.cache/lftorch``."""
    return Path(os.environ.get("LFTORCH_CACHE") or Path.home() / ".cache" / "lftorch")


def _cpu_flags() -> frozenset[str]:
    try:
        with open("/proc/cpuinfo") as fh:
            line = next((line for line in fh if line.startswith(("flags", "Features"))), "")
    except OSError:
        return frozenset()
    return frozenset(line.partition(":")[2].split())


def runnable_paths() -> list[str]:
    """The vector paths this CPU can run, best first (``"scalar"`` always; the others on x86-64 only)."""
    x86 = platform.machine().lower() in ("x86_64", "amd64")
    flags = _cpu_flags()
    return [p for p, (needs, _) in PATHS.items() if p == "scalar" or (x86 and set(needs) <= flags)]


def vector_path() -> str:
    """The path :func:`load` builds by default: ``$LFTORCH_VECTOR_PATH`` where set, else the best this CPU runs."""
    forced = os.environ.get("LFTORCH_VECTOR_PATH", "").strip().lower()
    if not forced:
        return runnable_paths()[0]
    if forced not in PATHS:
        raise ValueError(f"LFTORCH_VECTOR_PATH must be one of {list(PATHS)}, got {forced!r}")
    if forced not in runnable_paths():
        raise ValueError(f"LFTORCH_VECTOR_PATH={forced} needs the CPU features {PATHS[forced][0]}, which this CPU "
                         f"lacks (it runs {runnable_paths()})")
    return forced


def _compiler() -> str | None:
    return next((c for c in (os.environ.get("CXX"), "c++", "g++", "clang++") if c and shutil.which(c)), None)


def _digest(path: Path) -> tuple[int, str]:
    data = path.read_bytes()
    return len(data), hashlib.sha256(data).hexdigest()


def _write_synced(path: Path, data: bytes | None, fd: int | None = None) -> None:
    """Write ``data`` to ``path`` (or flush the open ``fd``), ``fsync`` it and make it readable by all."""
    if fd is None:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        if data is not None:
            os.write(fd, data)
        os.fsync(fd)
        os.fchmod(fd, 0o644)
    finally:
        os.close(fd)


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _remove_stale(directory: Path, name: str) -> None:
    """Remove the temporaries of library ``name`` (any version) that a killed build left behind: an hour old or
    more, and ours."""
    now = time.time()
    for tmp in directory.glob(f".{name}-*.tmp"):
        try:
            info = tmp.lstat()
            if info.st_uid == os.getuid() and now - info.st_mtime > _STALE_SECONDS:
                tmp.unlink()
        except OSError:
            pass


def _ours(path: Path) -> bool:
    """Whether ``path`` is a regular file owned by this user or root (whom this user trusts anyway)."""
    try:
        info = path.lstat()
    except OSError:
        return False

    return stat.S_ISREG(info.st_mode) and info.st_uid in (os.getuid(), 0)


def _sidecar(target: Path) -> Path:
    return target.with_name(target.name + ".sum")


def _intact(target: Path) -> bool:
    """Whether ``target`` is ours and matches the size and SHA-256 its sidecar (also ours) recorded."""
    sidecar = _sidecar(target)
    if not (_ours(target) and _ours(sidecar)):
        return False
    try:
        size, digest = sidecar.read_text().split()
        return _digest(target) == (int(size), digest)
    except (OSError, ValueError):
        return False


def _compile(source: Path, compiler: str, flags: tuple[str, ...], target: Path, label: str) -> None:
    """Compile ``source`` into the shared library ``target`` atomically: a temporary file, synced, renamed over it;
    then its sidecar. A build that takes over 2 s says so on stderr."""
    _remove_stale(target.parent, target.name.split("-")[0])
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}-", suffix=".tmp", dir=target.parent)
    except OSError as exc:
        raise (_cache_fault(target.parent, exc.strerror) if _file_system_refusal(exc) else exc) from None
    os.close(fd)
    started = time.monotonic()
    said = threading.Event()

    def say() -> None:
        said.set()
        print(f"lftorch: building the fast kernel, once ({label}; cached in {target.parent}) ...", file=sys.stderr,
              flush=True)

    timer = threading.Timer(_PROGRESS_SECONDS, say)
    timer.daemon = True
    timer.start()
    try:
        proc = subprocess.run([compiler, *flags, str(source), "-o", tmp], capture_output=True, text=True, timeout=300)
        if proc.returncode != 0:
            if reason := _file_system_refusal(proc.stderr):  # the linker's "No space left on device"
                raise _cache_fault(target.parent, f"{reason} ({compiler} on {source.name})")
            raise RuntimeError(f"{compiler} failed on {source.name}:\n{proc.stderr.strip()[-2000:]}")
        try:
            _write_synced(Path(tmp), None, os.open(tmp, os.O_RDONLY))
            size, digest = _digest(Path(tmp))
            os.replace(tmp, target)
            sidecar_tmp = Path(tmp).with_suffix(".sum.tmp")
            _write_synced(sidecar_tmp, f"{size} {digest}\n".encode())
            os.replace(sidecar_tmp, _sidecar(target))
        except OSError as exc:
            raise (_cache_fault(target.parent, exc.strerror) if _file_system_refusal(exc) else exc) from None
        _fsync_dir(target.parent)
    finally:
        timer.cancel()
        for leftover in (Path(tmp), Path(tmp).with_suffix(".sum.tmp")):
            if leftover.exists():
                leftover.unlink()
    if said.is_set():
        print(f"lftorch: built in {time.monotonic() - started:.1f} s", file=sys.stderr, flush=True)


def _key(source: Path, version: str, flags: tuple[str, ...]) -> str:
    """The cache key of ``source`` built by this compiler ``version`` with ``flags``. The headers beside the sources
    (``c_abi.h``) are part of every source: a change to one rebuilds them all."""
    headers = [h.read_text() for h in sorted(source.parent.glob("*.h"))]
    return hashlib.sha256("\0".join([source.read_text(), *headers, version, *flags]).encode()).hexdigest()[:16]


def _library_file(name: str, source: Path, compiler: str, version: str, flags: tuple[str, ...], path: str) -> Path:
    """The verified library of ``source`` for these flags: the cached one where intact, else a fresh build (into a
    name of this user's own where the shared one belongs to someone else; none where the cache was found
    unwritable before: :class:`_CacheUnwritable` again)."""
    key = _key(source, version, flags)
    shared = cache_dir() / f"{name}-{path}-{key}.so"
    private = shared.with_name(f"{name}-{path}-{key}-u{os.getuid()}.so")
    for target in (shared, private):
        if _intact(target):
            return target
    if shared.parent in _unwritable:
        raise _CacheUnwritable(_unwritable[shared.parent])
    target = private if (shared.exists() and not _ours(shared)) else shared
    _compile(source, compiler, flags, target, f"{name}, {path}")
    if not _intact(target):
        raise RuntimeError(f"the freshly built {target} does not match its checksum")
    return target


@functools.lru_cache(maxsize=None)
def load(name: str, path: str | None = None) -> ctypes.CDLL | None:
    """The shared library built from ``<name>.cpp`` next to this file for vector ``path`` (default
    :func:`vector_path`), or ``None`` (with one warning) where it cannot be built; ``None`` without a warning when
    ``LFTORCH_KERNEL=torch``. The library's ``_lftorch_path`` attribute says which path it was built for."""
    if os.environ.get("LFTORCH_KERNEL", "").lower() == "torch":
        return None
    source = Path(__file__).with_name(f"{name}.cpp")
    compiler = _compiler()
    cache = cache_dir()
    try:
        wanted = path or vector_path()
        if wanted not in runnable_paths():
            raise ValueError(f"vector path {wanted!r} cannot run on this CPU (it runs {runnable_paths()})")
        if compiler is None:
            raise RuntimeError("no C++ compiler found (tried $CXX, c++, g++, clang++)")
        version = subprocess.run([compiler, "--version"], capture_output=True, text=True, timeout=60).stdout
        if cache not in _unwritable:
            _check_cache(cache)
        # the path asked for, then (where it does not build, as with an assembler that lacks AVX-512) those below
        tries = [wanted] if path else list(PATHS)[list(PATHS).index(wanted):]
        for attempt in tries:
            try:
                lib = ctypes.CDLL(str(_library_file(name, source, compiler, version, (*_FLAGS, *PATHS[attempt][1]),
                                                    attempt)))
                lib._lftorch_path = attempt
                return lib
            except _CacheUnwritable:
                raise  # the next path down would fail the same way, after as long a build
            except (RuntimeError, OSError, subprocess.SubprocessError) as exc:
                error = exc
        raise error
    except _CacheUnwritable as exc:
        if cache in _unwritable:  # told once already: the torch paths, without another build that would fail
            return None
        _unwritable[cache] = str(exc)
        warnings.warn(KernelUnavailableWarning(
            f"lftorch's C++ kernels are unavailable: {exc}. Using the torch paths meanwhile (same results, "
            f"slower); set LFTORCH_KERNEL=torch to skip the kernels."), stacklevel=3)
        return None
    except (RuntimeError, OSError, ValueError, subprocess.SubprocessError) as exc:
        warnings.warn(KernelUnavailableWarning(
            f"lftorch's C++ kernel {name!r} is unavailable ({exc}); using the grid_sample path instead "
            f"(same results, slower). Set LFTORCH_KERNEL=torch to silence this."), stacklevel=3)
        return None

"""Atomic file writes: the one place every lftorch writer goes through (images, frames, records, models, tables).

A write goes to a temporary file beside the target, ``.NAME.lftorch-tmp-<pid>-<hex>.ext`` (the extension stays
last: OpenImageIO picks the format from it), is synced and only then renamed over the target. On any failure,
Ctrl-C included, the temporary file is removed, the target is left as it was, and the error names the user's
path and the operating system's reason, never the temporary's name. A target the user cannot write (a read-only
file, a folder) is refused before anything is written.

A temporary file left by a killed process (its pid no longer runs) is removed by :func:`remove_stale_temporaries`;
only names carrying :data:`TEMPORARY_MARK` are ever touched, so a user's own ``notes.tmp`` is safe.

:class:`InputGuard` keeps a command's outputs off its inputs. This module sits below :mod:`lftorch.frame` (frames
save through it) and needs nothing but the standard library.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import stat
import uuid
from pathlib import Path
from typing import Iterable, Iterator

__all__ = ["atomic_path", "WriteError", "remove_stale_temporaries", "check_writable", "check_target",
           "InputGuard", "TEMPORARY_MARK", "user_message"]

TEMPORARY_MARK = ".lftorch-tmp-"
_TEMPORARY = re.compile(r"^\..*" + re.escape(TEMPORARY_MARK) + r"(\d+)-[0-9a-f]{8}(\.[^.]*)?$")


class WriteError(OSError):
    """A file could not be written; the message gives the user's path and the reason (``errno`` where the
    operating system gave one). The previous file at that path is untouched."""

    def __init__(self, message: str, code: int | None = None):
        super().__init__(message)
        self.errno = code


def _temporary_path(path: Path) -> Path:
    """``.NAME.lftorch-tmp-<pid>-<hex>.ext`` beside ``path``; valid UTF-8 even where ``path``'s name is not."""
    stem = path.stem.encode("utf-8", "backslashreplace").decode("ascii", "backslashreplace")
    suffix = path.suffix.encode("utf-8", "backslashreplace").decode("ascii", "backslashreplace")
    return path.with_name(f".{stem}{TEMPORARY_MARK}{os.getpid()}-{uuid.uuid4().hex[:8]}{suffix}")


def user_message(text: str, tmp: str | os.PathLike, path: str | os.PathLike) -> str:
    """``text`` (an OS or OpenImageIO message) with the temporary's name replaced by the user's path."""
    return text.replace(os.fspath(tmp), os.fspath(path)).replace(os.path.basename(tmp), os.path.basename(path))


def _os_error(exc: OSError, path: Path, doing: str = "cannot write", tmp: Path | None = None) -> WriteError:
    """``exc`` restated with the user's path and the OS reason (not a temporary name: ``tmp``'s, where a library
    put it in its reason, h5py's among them, is replaced by ``path``)."""
    reason = str(exc.strerror or exc)
    return WriteError(f"{os.fspath(path)}: {doing}: {user_message(reason, tmp, path) if tmp else reason}", exc.errno)


def check_target(path: str | os.PathLike) -> None:
    """Refuse, with the reason, a target that is a folder or a file the user may not write (no write permission
    bit: ``chmod a-w`` — refused even for root, who could replace it, since that mode says "keep")."""
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return
    except OSError as exc:
        raise _os_error(exc, path) from None
    if stat.S_ISDIR(st.st_mode):
        raise WriteError(f"{os.fspath(path)}: cannot write: {os.strerror(errno.EISDIR)}", errno.EISDIR)
    if not st.st_mode & 0o222 or not os.access(path, os.W_OK):
        raise WriteError(f"{os.fspath(path)}: cannot write: the file is read-only (mode {stat.S_IMODE(st.st_mode):o});"
                         f" make it writable or choose another name", errno.EACCES)


def _create_temporary(path: Path) -> Path:
    """Create the (empty) temporary file for ``path``, its folder too: an unwritable place fails here, and so
    does a target that is a folder or read-only (before anything is written, so an image and its frame stay
    a pair)."""
    for folder in (path.parent, *path.parent.parents):
        if folder.exists():
            if not folder.is_dir():
                raise NotADirectoryError(errno.ENOTDIR, f"{os.strerror(errno.ENOTDIR)} ({folder} is a file)")
            break
    check_target(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temporary_path(path)
    os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))  # 0o666 & ~umask, like open()
    return tmp


def _fsync(path: str | os.PathLike, directory: bool = False) -> None:
    fd = os.open(path, os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[str]:
    """Yield a temporary path beside ``path`` (same extension); on success sync it and rename it over ``path``.

    The temporary file is created (empty, with the usual permissions) before the caller writes, so that an
    unwritable folder or a read-only target fails at once with the reason. On any exception, Ctrl-C included, it
    is removed and ``path`` is left as it was; an ``OSError`` is restated with ``path`` and the OS reason, and a
    :class:`WriteError` or ``ValueError`` that names the temporary (one of a writer that wrote into it atomically
    itself, or refused what it was to write there) with ``path`` in its place.
    """
    path = Path(path)
    try:
        tmp = _create_temporary(path)
    except WriteError:
        raise
    except OSError as exc:
        raise _os_error(exc, path) from None
    try:
        yield str(tmp)
        _fsync(tmp)
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and not isinstance(exc, WriteError):  # e.g. a JSON write onto a full disk
            raise _os_error(exc, path, tmp=tmp) from None
        if isinstance(exc, (WriteError, ValueError)) and os.path.basename(tmp) in str(exc):
            # a writer that writes atomically itself (an image, a frame) or checks what it writes (values a pixel
            # format cannot hold, channel names) named its target, this temporary
            message = user_message(str(exc), tmp, path)
            raise (WriteError(message, exc.errno) if isinstance(exc, WriteError) else ValueError(message)) from None
        raise
    with contextlib.suppress(OSError):  # the rename is durable once its folder is synced; not all systems can
        _fsync(path.parent, directory=True)


def remove_stale_temporaries(folder: str | os.PathLike, *, recursive: bool = False) -> list[Path]:
    """Remove the temporary files that killed lftorch processes left in ``folder``; returns what was removed.

    Only names with :data:`TEMPORARY_MARK` are considered, and one is stale only when the process that named it
    (its pid) no longer runs on this machine, so files being written by a live process (another rank of the same
    run) are left alone.
    """
    removed: list[Path] = []
    folder = Path(folder)
    if not folder.is_dir():
        return removed
    for root, _dirs, files in os.walk(folder) if recursive else [(folder, [], os.listdir(folder))]:
        for name in files:
            match = _TEMPORARY.match(name)
            if match is not None and not _running(int(match.group(1))):
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(Path(root) / name)
                    removed.append(Path(root) / name)
    return removed


def _running(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # it runs, as another user
        return True
    except OverflowError:  # not a pid at all
        return False
    return True


def check_writable(folder: str | os.PathLike) -> None:
    """Fail now, with the OS reason, if files cannot be created in ``folder``: before a long run. A missing folder
    is tried in its nearest existing parent (where it would be made) and not made yet, so that a run that fails
    later leaves no empty folders behind."""
    folder = Path(folder)
    place = next((p for p in (folder, *folder.parents) if os.path.lexists(p)), Path("."))
    try:
        os.unlink(_create_temporary((place if place.is_dir() else folder) / "write-check"))
    except OSError as exc:
        raise _os_error(exc, folder, "cannot write into this folder") from None


def _identity(path: str | os.PathLike) -> tuple[str, tuple[int, int] | None]:
    """``(resolved path, (device, inode) or None)``: what decides whether two names are the same file."""
    resolved = os.path.realpath(path)
    try:
        st = os.stat(resolved)
        return resolved, (st.st_dev, st.st_ino)
    except OSError:
        return resolved, None


class InputGuard:
    """The files a command reads, so that no output it writes ever replaces one of them (inputs are sacred).

    Names are compared after resolving links, and by device and inode where the file exists (hard links).

    Args:
        inputs: ``(what it is, path)`` pairs, e.g. ``[("the input", "lf.png"), ("its frame", "lf.json")]``.

    Example:
        >>> guard = InputGuard([("the input", "lf.png"), ("its frame", "lf.json")])
        >>> guard.claim("the output's frame", "./lf.json")
        Traceback (most recent call last):
        ...
        ValueError: ./lf.json: the output's frame would overwrite its frame lf.json; choose another output name
    """

    def __init__(self, inputs: Iterable[tuple[str, str | os.PathLike]]):
        self._inputs: dict[object, tuple[str, str]] = {}
        self._outputs: dict[object, tuple[str, str]] = {}
        for role, path in inputs:
            for key in _identity(path):
                if key is not None:
                    self._inputs[key] = (role, os.fspath(path))

    def claim(self, role: str, path: str | os.PathLike, *, shared: bool = False) -> None:
        """Register ``path`` as an output; ``ValueError`` if it is an input, or (unless ``shared``: files every
        output writes alike, such as one frame) an output claimed before."""
        keys = [key for key in _identity(path) if key is not None]
        clash = next((self._inputs[k] for k in keys if k in self._inputs), None)
        if clash is None and not shared:
            clash = next((self._outputs[k] for k in keys if k in self._outputs), None)
        if clash:
            raise ValueError(f"{os.fspath(path)}: {role} would overwrite {clash[0]} {clash[1]}; "
                             f"choose another output name")
        if not shared:
            self._outputs.update({key: (role, os.fspath(path)) for key in keys})

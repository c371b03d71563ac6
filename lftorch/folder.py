"""Batched translation of a whole folder of light fields (``lftorch translate-folder``).

One pass: find the integral images under ``in_dir`` (following folder links, a link loop is reported and not
followed), take this process's shard (under ``torchrun``, ``RANK``/``WORLD_SIZE`` pick it through
:class:`~torch.utils.data.distributed.DistributedSampler`), skip the ones already done with these settings, load
the rest through a :class:`~torch.utils.data.DataLoader` (``workers`` processes), translate them in batches onto
``dst`` and write each as ``out_dir/<same relative path>`` with its frame beside it. What it guarantees:

- **Nothing lost**: every write is verified and atomic (:mod:`lftorch.io`); a failed one leaves the previous
  file as it was. Temporary files of a killed run are removed by the next run into the same folder.
- **One run per output folder**: while a run writes ``out_dir`` it holds a lock there (:func:`folder_lock`,
  ``out_dir/.lftorch-lock``, removed when the run ends however it ends; a killed run's is taken over, saying
  whose); a second run into it stops saying so, or waits (``wait``); the ranks of one torchrun launch share it.
- **Inputs are sacred**: ``out_dir`` may not be ``in_dir``; an output folder inside ``in_dir`` is never read
  from, nor is any image under ``in_dir`` with a record beside it (an earlier run's output); an output, frame or
  record that would replace an input image or frame file (by name after resolving links, or by inode) fails that
  file, as does an output two inputs would share (``a.png`` and ``a.exr`` with
  ``ext=".exr"``).
- **Honest resume**: beside each output ``NAME.ext`` a record ``NAME.ext.lftorch.json`` says what made it
  (the source's path, size, mtime, ctime, SHA-256 and frame; the destination frame, mode, pixel format, clipping,
  the lftorch version; the output's size and SHA-256). An output is skipped only where its record matches this
  run and the output still is the file written; anything else (other settings, a changed source, a truncated or
  edited output, no record) is translated again and counted as redone. The source is known by a cheap key
  first (path, size, mtime and ctime: a stat), and by its content only where that key cannot tell
  (:func:`_same_source`): a write with its mtime put back (``os.utime``, ``touch -r``, ``cp -p``) keeps the
  size and mtime, but no program can set the ctime, which every write, chmod, rename or copy moves; where it
  moved, the source is hashed and compared with the SHA-256 recorded, so a chmod or a move costs one read of
  that file, never a translation, and a changed source is always redone. Hashing every source on every resume
  instead would read the whole input folder each time (on 181 real PNGs, 38 MB: 33 ms hashed from the page
  cache against 0.7 ms of stats, a disk's read time cold); a record's hash is the one the loader's read takes
  to check the image against its frame file's record (:func:`lftorch.io.read_light_field`: one hash a file, 2 to 6%
  of the decode on real integral images in PNG and EXR), and a source that changes before it is decoded fails.
- **Precision**: the output's pixel format follows the input's (:func:`lftorch.io.output_format`) unless
  ``format`` is given; values it cannot hold fail that file unless ``clip``.
- **One bad file never stops the others**: it is reported, with its reason, and the others finish. A file whose
  destination sees no ray of its source fails (its output would be all zeros).

Sharding happens before the skip, on the full sorted list, so ranks never disagree about who owns a file
however far each has got; the repeats ``DistributedSampler`` pads shards with are dropped, so every file
belongs to exactly one rank.
"""

from __future__ import annotations

import contextlib
import functools
import ipaddress
import json
import os
import signal
import sys
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import torch
from torch.utils.data import DataLoader, Dataset
from torch.utils.data.distributed import DistributedSampler

from . import io
from .data import LightFieldFolder
from .io import IMAGE_EXTENSIONS
from .io import file_sha256 as _sha256
from .frame import Frame
from .translation import NoSourceRayWarning, translate

__all__ = ["translate_folder", "FolderReport", "FolderInterrupted", "find_light_fields", "record_path",
           "shard_from_env", "folder_lock", "RECORD_SUFFIX", "LOCK_NAME"]

RECORD_SUFFIX = ".lftorch.json"


@dataclass
class FolderReport:
    """What a pass did: ``translated`` (written now; ``redone`` are those that replaced an output made otherwise),
    ``skipped`` (already done with these settings), ``failed`` (path -> reason), ``not_followed`` (folder links
    that loop back to a folder above them), ``left_out`` (images under the input folder with a record beside
    them: outputs of an earlier run, never taken as inputs)."""

    translated: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    redone: list[str] = field(default_factory=list)
    not_followed: list[str] = field(default_factory=list)
    left_out: list[str] = field(default_factory=list)

    def summary(self) -> str:
        """One line: the counts."""
        line = (f"translated {len(self.translated)}, skipped {len(self.skipped)} (already done), "
                f"failed {len(self.failed)}")
        if self.redone:
            line += f"; {len(self.redone)} of the translated replaced outputs made otherwise (other settings or " \
                    f"source, or not whole)"
        return line


class FolderInterrupted(KeyboardInterrupt):
    """Ctrl-C (or SIGTERM in the command line) during :func:`translate_folder`; ``report`` is what was done."""

    def __init__(self, report: FolderReport):
        super().__init__("interrupted")
        self.report = report


def shard_from_env() -> tuple[int, int]:
    """``(rank, world_size)`` as ``torchrun`` sets them (``(0, 1)`` outside it).

    Raises:
        ValueError: ``RANK`` or ``WORLD_SIZE`` is not an integer, ``WORLD_SIZE < 1`` or ``RANK`` outside
            ``[0, WORLD_SIZE)``; naming the variable and its value.
    """
    values = {}
    for name, default in (("RANK", "0"), ("WORLD_SIZE", "1")):
        text = os.environ.get(name, default)
        try:
            values[name] = int(text)
        except ValueError:
            raise ValueError(f"the environment variable {name}={text!r} is not an integer (torchrun sets it; "
                             f"unset it to run as one process)") from None
    rank, world = values["RANK"], values["WORLD_SIZE"]
    if world < 1 or not 0 <= rank < world:
        raise ValueError(f"the environment variables RANK={rank}, WORLD_SIZE={world}: need WORLD_SIZE >= 1 and "
                         f"0 <= RANK < WORLD_SIZE")
    return rank, world


LOCK_NAME = ".lftorch-lock"


def _run_key(world_size: int) -> str:
    """Who may share an output folder: the ranks of one torchrun launch, else this process alone.

    A launch is known by its run id and the address of its rendezvous, ``MASTER_ADDR:MASTER_PORT``, which torchrun
    gives every rank: the run id alone is ``"none"`` unless ``--rdzv-id`` is given or torchrun picks one (a launch
    on one machine without ``--master-port``): two launches with ``--master-port`` or ``--rdzv-endpoint`` would take
    each other for one run. While a launch holds its address no other can listen on it (torchrun stops with "address
    already in use"). A loopback address (a launch on one machine) is the same on every machine: the machine's name
    is added, for an output folder on a network share written from two machines."""
    env = os.environ
    if world_size > 1 and all(env.get(name) for name in ("TORCHELASTIC_RUN_ID", "MASTER_ADDR", "MASTER_PORT")):
        at = f"{env['MASTER_ADDR']}:{env['MASTER_PORT']}"
        if _loopback(env["MASTER_ADDR"]):
            at += f" on {os.uname().nodename}"
        return f"torchrun {env['TORCHELASTIC_RUN_ID']} x{world_size} at {at}"
    return f"pid {os.getpid()} on {os.uname().nodename}"


def _loopback(host: str) -> bool:
    """Whether ``host`` (a name or an IP address, as torchrun's ``MASTER_ADDR``) is this machine's own loopback."""
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host.lower() in ("localhost", "localhost.localdomain")


@contextmanager
def folder_lock(out_dir: Path, key: str, *, wait: bool = False, poll: float = 0.5) -> Iterator[int]:
    """Hold ``out_dir`` for this run while it writes: another run into the same folder stops with an error (or,
    with ``wait``, waits until it is free); the ranks of one torchrun launch (the same ``key``) share it.

    An advisory ``flock`` on ``out_dir/.lftorch-lock``, held shared by every process of the run (the operating
    system drops it when a process dies, killed or not); which run holds it is written inside. A second file
    ``.lftorch-lock`` + ``-mutex`` serialises the check, so two runs starting together cannot both take it. The
    last process of the run removes both files on its way out (done, failed or interrupted), under the mutex and
    holding the lock alone, so a live run's lock is never removed; a run that was killed leaves them, and the next
    run takes its lock over, saying whose it was.

    Yields the lock file's descriptor: a process forked while the lock is held (a loader's worker) holds the lock
    with it until it closes that descriptor (:func:`_quiet_worker`), even once this process is gone.

    Raises:
        BlockingIOError: the folder is in use by another run (and not ``wait``); the message names it and the
            run holding it.
    """
    import fcntl

    out_dir.mkdir(parents=True, exist_ok=True)
    told = False
    while True:
        with _mutex(out_dir):
            holder = os.open(out_dir / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o666)  # removed only under the mutex
            try:
                fcntl.flock(holder, fcntl.LOCK_EX | fcntl.LOCK_NB)  # nobody holds it: it is ours
            except BlockingIOError:
                owner = os.pread(holder, 4096, 0).decode(errors="replace")
                if owner == key:  # another rank of this run
                    fcntl.flock(holder, fcntl.LOCK_SH)
                    break
                os.close(holder)
            else:
                try:
                    _take(out_dir, holder, key)
                except BaseException:
                    _remove_lock_files(out_dir)
                    os.close(holder)
                    raise
                break
        if not wait:
            raise BlockingIOError(f"{out_dir}: in use by another translate-folder run ({owner}); wait for it "
                                  f"to finish, or pass --wait (wait=True) to start when it has")
        if not told:
            print(f"{out_dir}: in use by another run ({owner}); waiting for it to finish", file=sys.stderr)
            told = True
        time.sleep(poll)
    try:
        yield holder
    finally:
        _release(out_dir, holder)


@contextmanager
def _mutex(out_dir: Path) -> Iterator[None]:
    """Hold ``out_dir/.lftorch-lock-mutex`` alone. Its last holder may remove it (:func:`_release`), so the lock
    taken is checked to be on the file that has that name now, or taken again on the new one."""
    import fcntl

    path = out_dir / (LOCK_NAME + "-mutex")
    while True:
        mutex = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(mutex, fcntl.LOCK_EX)
            with contextlib.suppress(FileNotFoundError):
                if os.stat(path).st_ino == os.fstat(mutex).st_ino:
                    break
        except BaseException:
            os.close(mutex)
            raise
        os.close(mutex)  # removed while this process waited for it: take the new one
    try:
        yield
    finally:
        os.close(mutex)


def _take(out_dir: Path, holder: int, key: str) -> None:
    """Write ``key`` into the lock file ``holder`` (held alone, under the mutex) and share it with this run's other
    processes. A name already inside is a run that was killed (a finished one removes the file): said on stderr."""
    import fcntl

    try:
        left = os.pread(holder, 4096, 0).decode(errors="replace")
        if left:
            print(f"{out_dir}: taking over the lock of a run that was killed ({left}; it no longer holds it)",
                  file=sys.stderr)
        os.ftruncate(holder, 0)
        os.pwrite(holder, key.encode(), 0)
    except OSError as exc:  # a full disk: say which file, not only "[Errno 28]"
        raise io.WriteError(f"{out_dir / LOCK_NAME}: cannot write which run holds the folder: {exc.strerror}",
                            exc.errno) from None
    fcntl.flock(holder, fcntl.LOCK_SH)


def _release(out_dir: Path, holder: int) -> None:
    """Let go of the folder; the last process of the run (the one that can take the lock alone) removes the lock
    file and the mutex, so that a finished run leaves nothing behind."""
    import fcntl

    try:
        with _mutex(out_dir):
            with contextlib.suppress(BlockingIOError):
                fcntl.flock(holder, fcntl.LOCK_EX | fcntl.LOCK_NB)  # no other rank holds it any more
                _remove_lock_files(out_dir)
    except OSError:
        pass  # the folder is gone or unwritable: the files (if any) stay, the next run takes them over
    finally:
        os.close(holder)  # releases the lock


def _remove_lock_files(out_dir: Path) -> None:
    """Remove the lock file and the mutex; only by a process that holds both alone. The mutex goes last: a process
    waiting for it then finds it gone and makes a new one (:func:`_mutex`)."""
    for name in (LOCK_NAME, LOCK_NAME + "-mutex"):
        with contextlib.suppress(FileNotFoundError):
            os.unlink(out_dir / name)


def record_path(output: str | os.PathLike) -> Path:
    """The record beside an output: ``NAME.ext`` -> ``NAME.ext.lftorch.json``."""
    output = Path(output)
    return output.with_name(output.name + RECORD_SUFFIX)


def find_light_fields(root: str | os.PathLike, *, skip: Sequence[str | os.PathLike] = (),
                      extensions: Sequence[str] = IMAGE_EXTENSIONS
                      ) -> tuple[list[Path], list[Path], list[str], list[Path]]:
    """Images under ``root`` (sorted; hidden files left out), following folder links. A link to nothing is kept,
    so that it fails, reported, rather than vanish from the count.

    Args:
        skip: folders not to enter (the output folder), compared by device and inode.

    Returns:
        ``(images, frames, loops, outputs)``: the images, the ``.json`` files seen (frames, to protect), the folder
        links not followed because they lead back to a folder above them, and the images left out because a
        record (:func:`record_path`) beside them says lftorch wrote them (an earlier run's outputs inside ``root``).
    """
    exts = tuple(e.lower() for e in extensions)
    skipped = {_inode(p) for p in skip if os.path.isdir(p)}
    images: list[Path] = []
    frames: list[Path] = []
    loops: list[str] = []
    outputs: list[Path] = []

    def walk(folder: Path, above: frozenset) -> None:
        try:
            entries = sorted(os.scandir(folder), key=lambda e: e.name)
        except OSError as exc:
            raise OSError(exc.errno, f"{folder}: cannot list folder: {exc.strerror}") from None
        for entry in entries:
            path = folder / entry.name
            if entry.is_dir():  # follows links
                inode = _inode(path)
                if inode in above:
                    loops.append(f"{path} -> {os.path.realpath(path)}")
                elif inode not in skipped:
                    walk(path, above | {inode})
            elif not entry.name.startswith(".") and (entry.is_file() or entry.is_symlink()):  # a broken link fails
                if entry.name.lower().endswith(exts):
                    (outputs if os.path.lexists(record_path(path)) else images).append(path)
                elif entry.name.lower().endswith(".json"):
                    frames.append(path)

    root = Path(root)
    walk(root, frozenset({_inode(root)}))
    return sorted(images), frames, loops, sorted(outputs)


def _inode(path: str | os.PathLike) -> tuple[int, int]:
    st = os.stat(path)
    return st.st_dev, st.st_ino


def _output_for(path: Path, in_dir: Path, out_dir: Path, ext: str | None) -> Path:
    out = out_dir / path.relative_to(in_dir)
    return out.with_suffix(ext) if ext else out


def _record(source: Path, src: Frame, dst: Frame, mode: str, fmt: str, clip: bool) -> dict[str, Any]:
    """What makes an output: its record without the output's own size and hash, nor (added where it is written) the
    source's hash."""
    from . import __version__

    st = os.stat(source)
    return {"lftorch": __version__,
            "source": {"path": os.path.realpath(source), "size": st.st_size, "mtime_ns": st.st_mtime_ns,
                       "ctime_ns": st.st_ctime_ns, "frame": src.to_dict()},
            "destination": dst.to_dict(), "mode": mode, "format": fmt, "clip": clip,
            "channels": list(io.channel_names(source))}


def _state(target: Path, expected: dict[str, Any], dst: Frame, source_digest: Callable[[], str]) -> str:
    """``"done"`` (the record matches, its source is this one (:func:`_same_source`) and the output is the file
    written), ``"stale"`` (something is there, but not that), or ``"absent"``. ``expected``: :func:`_record` of
    this run, without the source's hash; ``source_digest``: the source's SHA-256, called only where needed."""
    record_file = record_path(target)
    if not (target.exists() or record_file.exists()):
        return "absent"
    try:
        record = json.loads(record_file.read_text(encoding="utf-8"))
        output = record.pop("output")
        done = (_same_source(record, expected, source_digest) and target.stat().st_size == output["size"]
                and _sha256(target) == output["sha256"] and Frame.load(io.frame_path(target)) == dst)
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        done = False
    return "done" if done else "stale"


def _same_source(record: dict[str, Any], expected: dict[str, Any], source_digest: Callable[[], str]) -> bool:
    """Whether ``record`` (without its output) was made by this run's settings from this source's content: all of
    ``expected`` matches, the source's ctime too (nothing touched it since), or, where the ctime moved (a chmod, a
    copy, a move; or a write with its mtime put back), its SHA-256 is still the one recorded."""
    def cheap(r: dict[str, Any]) -> dict[str, Any]:
        return {**r, "source": {k: v for k, v in r["source"].items() if k not in ("ctime_ns", "sha256")}}

    return cheap(record) == cheap(expected) and (record["source"]["ctime_ns"] == expected["source"]["ctime_ns"]
                                                 or record["source"]["sha256"] == source_digest())


def _write(target: Path, lf: torch.Tensor, dst: Frame, record: dict[str, Any], lossy: bool,
           also_written: Sequence[Path]) -> None:
    """The output, its frame, then its record (last: a record always describes a whole output)."""
    written = io.write_light_field(target, lf, dst, format=record["format"], clip=record["clip"], lossy=lossy,
                                   channels=record["channels"], also_written=also_written)
    record = {**record, "output": written}  # (the output's size and SHA-256, as its frame file records them)
    with io.atomic_path(record_path(target)) as tmp, open(tmp, "w", encoding="utf-8") as fh:
        json.dump(record, fh, indent=1)
        fh.write("\n")


class _Loading(Dataset):
    """Items ``indices`` of a :class:`LightFieldFolder` (files whose frame was found), each with its source file's
    ``sha256``; any failure to load one is an error item, never an exception that stops the loader (a worker's
    exception would end the whole pass)."""

    def __init__(self, folder: LightFieldFolder, indices: list[int]):
        self.folder, self.indices = folder, indices

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, k: int) -> dict[str, Any]:
        path, frame = self.folder.files[self.indices[k]], self.folder.frames[self.indices[k]]
        try:
            # the source's hash for its record: the one the read checks against the frame file's record, taken before
            # it decodes the file, which must still be the file hashed once decoded (io.read_light_field). A frame
            # file beside it (the folder's choice) is read again, not given: a pair rewritten since the run found its
            # frame would otherwise be read with the old frame, the file beside taken for another one
            beside = io.frame_path(path).is_file()
            lf, found, digest = io.read_light_field(path, None if beside else frame, return_sha256=True)
            if found != frame:
                raise ValueError(f"{path}: its frame file {io.frame_path(path).name} changed during the run (now the "
                                 f"{found.describe()}, was the {frame.describe()}); run again")
            return {"lf": lf, "frame": frame, "path": str(path), "sha256": digest}
        except (OSError, ValueError) as exc:  # the reason names the file, as LightFieldFolder's error items do
            return {"path": str(path), "error": str(exc)}
        except Exception as exc:  # noqa: BLE001 - reported per file, the others go on
            return {"path": str(path), "error": f"{type(exc).__name__}: {exc}"}


def _quiet_worker(lock: int, lock_file: os.stat_result, _: int) -> None:
    """Loader workers leave Ctrl-C and SIGTERM (sent to the whole process group) to the main process, which
    stops them, reports and cleans up once; a worker whose main process is gone exits by itself.

    A forked worker closes its copy of the run's lock (the descriptor ``lock``, of the file ``lock_file``): an
    ``flock`` is held until every descriptor of it is closed, so a run killed alone (``kill -9`` of its pid, the OOM
    killer) left its workers holding the folder until they saw it gone (up to 5 s), and a run started meanwhile
    stopped as "in use by another run". A spawned worker inherits no descriptor: the number is another file there,
    or none, and is left alone.

    A worker hands its tensors over by file descriptor from multiprocessing's resource-sharer thread; when the main
    process stops mid-handover that thread reports the broken connection with a traceback after the main process's
    one-line summary. Only that report is silenced: any other exception is reported as before."""
    with contextlib.suppress(OSError):
        if os.path.samestat(os.fstat(lock), lock_file):
            os.close(lock)  # (the main process's lock stays: its own descriptor still holds it)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    report = sys.excepthook

    def hook(kind, value, trace):
        if not (issubclass(kind, (OSError, EOFError)) and _raised_in_resource_sharer(trace)):
            report(kind, value, trace)

    sys.excepthook = hook


def _raised_in_resource_sharer(trace) -> bool:
    """Whether a traceback's outermost frame is multiprocessing's resource-sharer loop."""
    return trace is not None and trace.tb_frame.f_code.co_filename.endswith(os.path.join("multiprocessing",
                                                                                          "resource_sharer.py"))


def translate_folder(in_dir: str | os.PathLike, out_dir: str | os.PathLike, dst: Frame, *, mode: str = "bilinear",
                     batch: int = 4, workers: int = 0, ext: str | None = None, format: str | None = None,
                     clip: bool = False, lossy: bool = False, rank: int | None = None,
                     world_size: int | None = None, progress: bool = True, wait: bool = False) -> FolderReport:
    """Translate every integral image under ``in_dir`` onto ``dst``; see the module's docstring.

    Args:
        ext: output file type (``"exr"`` or ``".exr"``); default: each input's.
        format: output pixel format (``"uint8"``, ``"uint16"``, ``"half"``, ``"float"``); default: the input's
            where the output type stores it (:func:`lftorch.io.output_format`).
        clip: clip values the output format cannot hold instead of failing the file.
        lossy: allow output file types that change the values (:data:`lftorch.io.LOSSY`; JPEG, ...), which
            otherwise fail their files.
        rank, world_size: this process's shard; default from ``RANK``/``WORLD_SIZE`` (:func:`shard_from_env`).
        wait: if another run holds ``out_dir`` (:func:`folder_lock`), wait for it instead of raising.

    Raises:
        ValueError: ``out_dir`` is ``in_dir``, no images under ``in_dir``, a bad argument.
        OSError: ``in_dir`` cannot be read or ``out_dir`` cannot be written (before any work);
            ``BlockingIOError``: another run is writing ``out_dir`` (without ``wait``).
        FolderInterrupted: Ctrl-C; its ``report`` says what was done.
    """
    in_dir, out_dir = Path(in_dir), Path(out_dir)
    if not in_dir.is_dir():
        if in_dir.exists():
            raise NotADirectoryError(f"{in_dir}: not a folder (translate takes one light field)")
        raise FileNotFoundError(f"{in_dir}: no such folder")
    if os.path.realpath(in_dir) == os.path.realpath(out_dir) or (out_dir.exists() and os.path.samefile(in_dir, out_dir)):
        raise ValueError(f"{out_dir}: the output folder is the input folder; its outputs would replace their "
                         f"sources. Choose another output folder")
    if batch < 1 or workers < 0:
        raise ValueError(f"batch must be >= 1 and workers >= 0, got batch={batch}, workers={workers}")
    ext = io.file_extension(ext) if ext else None
    if ext:
        io.check_lossless(out_dir / f"*{ext}", lossy)
    env_rank, env_world = shard_from_env() if rank is None or world_size is None else (rank, world_size)
    rank = env_rank if rank is None else rank
    world_size = env_world if world_size is None else world_size
    if world_size < 1 or not 0 <= rank < world_size:
        raise ValueError(f"rank={rank}, world_size={world_size}: need world_size >= 1 and 0 <= rank < world_size")
    io.check_writable(out_dir)
    files, frame_files, loops, earlier = find_light_fields(in_dir, skip=[out_dir])
    if not files:
        also = f"; {len(earlier)} left out as outputs of an earlier run (a record beside them)" if earlier else ""
        raise ValueError(f"{in_dir}: no integral images found (looked for {', '.join(IMAGE_EXTENSIONS)}){also}")
    dataset = LightFieldFolder(in_dir, files=files, on_error="return")
    guard = io.InputGuard([("the input", f) for f in files] + [("the input frame", f) for f in frame_files]
                          + [("an earlier run's output", f) for f in earlier])
    mine = list(DistributedSampler(dataset, num_replicas=world_size, rank=rank, shuffle=False))
    # The sampler pads the shards to equal length by repeating files from the start; the k-th index of this
    # rank sits at position rank + k·world_size of the padded list, past len(dataset) for a repeat.
    mine = [index for k, index in enumerate(mine) if rank + k * world_size < len(dataset)]
    report = FolderReport(not_followed=loops, left_out=[str(p) for p in earlier])
    try:
        with folder_lock(out_dir, _run_key(world_size), wait=wait) as lock:
            io.remove_stale_temporaries(out_dir, recursive=True)  # inside the lock: no other run is writing
            _run(dataset, mine, in_dir, out_dir, dst, guard, report, lock, mode=mode, batch=batch, workers=workers,
                 ext=ext, format=format, clip=clip, lossy=lossy, progress=progress,
                 label=f"translate-folder [{rank}/{world_size}]" if world_size > 1 else "translate-folder")
    except KeyboardInterrupt:
        raise FolderInterrupted(report) from None
    return report


def _run(dataset: LightFieldFolder, mine: list[int], in_dir: Path, out_dir: Path, dst: Frame, guard: io.InputGuard,
         report: FolderReport, lock: int, *, mode: str, batch: int, workers: int, ext: str | None,
         format: str | None, clip: bool, lossy: bool, progress: bool, label: str) -> None:
    """Decide what each of ``mine`` needs, then translate and write the pending ones, filling ``report``; ``lock``:
    the descriptor of the folder's lock (:func:`folder_lock`), for the loader's workers to close."""
    pending: list[int] = []
    plans: dict[str, tuple[Path, dict[str, Any], bool]] = {}  # path -> (target, record, redo)
    targets = [_output_for(source, in_dir, out_dir, ext) for source in dataset.files]  # every rank's
    for index in mine:
        source, src = dataset.files[index], dataset.frames[index]
        try:
            if not source.exists():
                raise FileNotFoundError(f"{source}: a link to nothing ({os.readlink(source)})")
            if isinstance(src, Exception):
                raise src
            target = targets[index]
            guard.claim("the output", target)
            guard.claim("the output's frame", io.frame_path(target), shared=True)
            guard.claim("the output's record", record_path(target))
            io.check_shared_frame(target, dst, also_written=targets)
            io.check_lossless(target, lossy)
            fmt = format or io.output_format(target, like=io.image_format(source))
            record = _record(source, src, dst, mode, fmt, clip)
            state = _state(target, record, dst, lambda source=source: _sha256(source))
        except Exception as exc:  # noqa: BLE001 - reported per file, the others go on
            report.failed[str(source)] = str(exc)
            continue
        if state == "done":
            report.skipped.append(str(source))
        else:
            plans[str(source)] = (target, record, state == "stale")
            pending.append(index)
    loader = DataLoader(_Loading(dataset, pending), batch_size=batch, num_workers=workers, collate_fn=list,
                        worker_init_fn=functools.partial(_quiet_worker, lock, os.fstat(lock)) if workers else None)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(pending), desc=label, unit="lf")
    batches = iter(loader)
    try:
        for items in batches:
            groups: dict[tuple, list[dict]] = {}
            for item in items:
                if "error" in item:
                    report.failed[item["path"]] = item["error"]
                else:
                    groups.setdefault((item["frame"], tuple(item["lf"].shape)), []).append(item)
            for (src, _), group in groups.items():
                _translate_group(group, src, dst, mode, plans, report, lossy, targets)
            if bar is not None:
                bar.update(len(items))
    finally:
        if workers:
            # stopped now, not when the loader is freed: a worker that died (the OOM killer) raises here, and the
            # exception's traceback keeps the loader until the interpreter exits, where multiprocessing stops the
            # other workers by a SIGTERM they ignore (_quiet_worker), then waits for them: it waited forever
            batches._shutdown_workers()
        if bar is not None:
            bar.close()


def _translate_group(group: list[dict], src: Frame, dst: Frame, mode: str,
                     plans: dict[str, tuple[Path, dict[str, Any], bool]], report: FolderReport, lossy: bool,
                     targets: Sequence[Path]) -> None:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NoSourceRayWarning)  # told per file below
            outs, masks = translate(torch.stack([item["lf"] for item in group]), src, dst, mode=mode,
                                    return_mask=True)
    except Exception as exc:  # noqa: BLE001 - reported per file, the others go on
        report.failed.update({item["path"]: f"{item['path']}: {exc}" for item in group})
        return
    for item, lf, mask in zip(group, outs, masks):
        target, record, redo = plans[item["path"]]
        if not bool(mask.any()):
            report.failed[item["path"]] = (f"{item['path']}: {dst.describe()} sees no ray of its {src.describe()}; "
                                           f"the output would be all zeros, not written")
            continue
        try:
            _write(target, lf, dst, {**record, "source": {**record["source"], "sha256": item["sha256"]}}, lossy,
                   targets)
        except Exception as exc:  # noqa: BLE001 - reported per file, the others go on
            report.failed[item["path"]] = str(exc)
            continue
        report.translated.append(item["path"])
        if redo:
            report.redone.append(item["path"])

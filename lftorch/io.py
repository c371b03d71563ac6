"""Reading and writing images, light fields and PFM maps as tensors, so that nothing is lost or silently changed.

Images are ``(C, H, W)`` float32 tensors; integer files are scaled to ``[0, 1]``. A light field travels as an
integral image ``NAME.ext`` with its frame beside it as ``NAME.json`` (the seed paper's convention).

Every write is *guarded, verified and atomic* (:mod:`lftorch.atomic`, :mod:`lftorch.imagefile`): a read-only target
or a folder is refused; the data go to a temporary file beside the target, ``.NAME.lftorch-tmp-<pid>-<hex>.ext``;
OpenImageIO's error state is checked after open, write and close, and the file is read back and compared with the
pixels written (its PNG, EXR and PPM writers report success on a full disk, leaving an empty or cut file); the file
is synced and only then renamed over the target. On any failure the temporary file is removed, the target is left
as it was, and the error gives the user's path and the operating system's reason. A frame is never written where
it is the frame of another image holding another frame (:func:`check_shared_frame`).

Values are never changed without a word: a pixel format that cannot hold a value (NaN, ±inf or values
outside ``[0, 1]`` for integer formats, beyond ±65504 for ``half``) is an error unless ``clip=True``;
:func:`output_format` picks a format that keeps the input's precision and refuses one that drops bits;
channel names (an EXR's ``R, G, B, Z``) are kept, or refused where the file type cannot store them.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import os
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np
import torch

from . import imagefile
from .atomic import (TEMPORARY_MARK, InputGuard, WriteError, atomic_path, check_target, check_writable,
                     remove_stale_temporaries, user_message)
from .frame import Frame, FrameError, read_json
from .imagefile import (IMAGE_EXTENSIONS, LOSSY, PIXEL_FORMATS, channel_names, check_lossless, file_extension,
                        image_format, output_format, write_pfm)

__all__ = ["read_image", "write_image", "write_animation", "read_light_field", "write_light_field", "write_frame",
           "frame_path", "atomic_path", "image_format", "channel_names", "output_format", "remove_stale_temporaries",
           "check_writable", "check_target", "InputGuard", "file_extension", "check_shared_frame", "images_framed_by",
           "check_lossless", "read_pfm", "write_pfm", "LOSSY", "IMAGE_EXTENSIONS", "WriteError", "PIXEL_FORMATS",
           "TEMPORARY_MARK", "file_sha256"]


def read_image(path: str | os.PathLike) -> torch.Tensor:
    """Read an image file as a ``(C, H, W)`` float32 tensor (integer formats scaled to ``[0, 1]``).

    Raises:
        OSError: the file is missing or OpenImageIO cannot decode it; the message names the file.
    """
    return torch.from_numpy(np.ascontiguousarray(imagefile.read_pixels(path).transpose(2, 0, 1)))


def write_image(path: str | os.PathLike, image: torch.Tensor, *, format: str | None = None,
                clip: bool = False, lossy: bool = False, channels: Sequence[str] | None = None) -> None:
    """Write a ``(C, H, W)`` (or ``(H, W)``) tensor to ``path``, guarded, verified and atomically (see the module).

    Args:
        path: the file; its extension picks the file type (PNG, TIFF, EXR, PFM, ...).
        image: values in ``[0, 1]`` for integer formats, any for float ones (``half`` up to ±65504).
        format: pixel format ``"uint8"``, ``"uint16"``, ``"half"`` or ``"float"``; by default
            :func:`output_format` without an input to follow (PNG: uint8, EXR/TIFF: float).
        clip: clip values the format cannot hold (NaN to 0, then into its range) instead of refusing them.
        lossy: allow a file type that changes the values written (:data:`LOSSY`: JPEG, WebP, GIF, Radiance HDR).
        channels: the channel names to keep (e.g. :func:`channel_names` of the input); default: the file type's.

    Raises:
        ValueError: a format the file type cannot store, values it cannot hold (without ``clip``), a lossy file
            type (without ``lossy``), channel names it cannot keep (a PNG's fourth channel is always alpha).
        OSError: the file could not be written (the OS reason and ``path``); the previous file is untouched.
    """
    if image.ndim == 2:
        image = image.unsqueeze(0)
    if image.ndim != 3:
        raise ValueError(f"{os.fspath(path)}: write_image takes a (C, H, W) tensor, got shape {tuple(image.shape)}")
    pixels = image.detach().to("cpu", torch.float32).permute(1, 2, 0).numpy()
    imagefile.write_pixels(path, pixels, format=format, clip=clip, lossy=lossy, channels=channels)


def read_pfm(path: str | os.PathLike) -> torch.Tensor:
    """A PFM file as float32 ``(H, W)`` (``Pf``) or ``(3, H, W)`` (``PF``), top row first, values times the
    magnitude of the header's scale (its sign gives the byte order), as the HCI benchmark's own reader does.

    Raises:
        ValueError: not a PFM, a bad header (a scale of 0 or not finite), a file cut short; naming the file.
    """
    return torch.from_numpy(imagefile.read_pfm(path))




def write_animation(path: str | os.PathLike, frames: torch.Tensor, *, fps: float = 8.0) -> None:
    """Write ``frames (T, C, H, W)`` as an 8-bit animation (a looping GIF), verified and atomic like
    :func:`write_image`. Values are clipped to ``[0, 1]``: an animation is a picture to look at, not data."""
    oiio = imagefile._oiio()
    path = os.fspath(path)
    if frames.ndim != 4 or frames.shape[0] < 1:
        raise ValueError(f"{path}: write_animation takes frames (T, C, H, W), got shape {tuple(frames.shape)}")
    pixels = np.stack([imagefile.encode(path, frame.detach().to("cpu", torch.float32).permute(1, 2, 0).numpy(),
                                        "uint8", True) for frame in frames])
    count, height, width, channels = pixels.shape
    spec = oiio.ImageSpec(width, height, channels, "uint8")
    spec.attribute("FramesPerSecond", oiio.TypeRational, (round(fps * 100), 100))
    spec.attribute("oiio:Movie", 1)
    spec.attribute("gif:LoopCount", 0)  # loop forever
    with atomic_path(path) as tmp, imagefile._utf8_name(tmp) as name:
        oiio.geterror()
        out = oiio.ImageOutput.create(name)
        if out is None or not out.supports("multiimage"):
            raise WriteError(f"{path}: OpenImageIO has no writer of animations for this file type (try .gif)")
        ok = out.open(name, [spec] * count)
        for index in range(count):
            ok = ok and (index == 0 or out.open(name, spec, "AppendSubimage"))
            ok = ok and out.write_image(np.ascontiguousarray(pixels[index]))
        error = out.geterror()  # as in write_image: a writer may return True and leave the error here
        ok = out.close() and ok
        error = user_message(error or out.geterror() or oiio.geterror(), tmp, path)
        if not ok or error or (error := _frames_back(name, count)):  # a palette changes values: count, not compare
            raise imagefile._write_failure(path, tmp, error)


def _frames_back(name: str, count: int) -> str:
    """``""`` where the animation ``name`` decodes to ``count`` frames, else what is wrong."""
    oiio = imagefile._oiio()
    image = oiio.ImageInput.open(name)
    found = 0
    if image is not None:
        while image.seek_subimage(found, 0) and image.read_image(format="uint8") is not None:
            found += 1
        image.close()
    oiio.geterror()
    return "" if found == count else f"the written file holds {found} of {count} frames"


def frame_path(image_path: str | os.PathLike) -> Path:
    """The frame file that travels beside an image: ``NAME.ext`` -> ``NAME.json``."""
    return Path(image_path).with_suffix(".json")


def check_shared_frame(path: str | os.PathLike, frame: Frame, *,
                       also_written: Iterable[str | os.PathLike] = ()) -> None:
    """Refuse to write ``frame`` as the frame file of ``path`` where that file also is the frame of another image
    beside it (``NAME.exr`` beside ``NAME.png``) and holds another frame: that image would silently change frame.

    Args:
        also_written: images this run writes with ``frame`` too (they may share it).

    Raises:
        ValueError: naming the frame file, the other image and both frames.
    """
    target = frame_path(path)
    if not target.is_file():
        return
    try:
        current = Frame.load(target)
    except FrameError:  # not a frame any image could use: nothing is lost by replacing it
        return
    if current == frame:
        return
    others = images_framed_by(target)
    ours = {os.path.realpath(p) for p in (path, *also_written)} if others else set()
    for other in others:
        if os.path.realpath(other) not in ours:
            raise ValueError(f"{target}: is also the frame of {other} ({current.describe()}); writing the "
                             f"{frame.describe()} there would change that image's frame. Choose another output "
                             f"name or move {other.name} away")


def images_framed_by(frame_file: str | os.PathLike) -> list[Path]:
    """The images whose frame ``frame_file`` is: ``NAME.ext`` beside ``NAME.json`` for each image type, in lower and
    upper case (a stat each, not a listing of the folder)."""
    target = Path(frame_file)
    return [other for other in sorted({target.with_suffix(e) for ext in IMAGE_EXTENSIONS for e in (ext, ext.upper())})
            if other.is_file()]


def read_light_field(path: str | os.PathLike, frame: Frame | None = None, *,
                     return_sha256: bool = False) -> tuple[torch.Tensor, Frame] | tuple[torch.Tensor, Frame, str]:
    """Read an integral image and its frame (``NAME.json`` beside it unless ``frame`` is given).

    Returns ``(lf, frame)`` with ``lf`` of shape ``(C, Ny*Ay, Nx*Ax)``; a shape that does not fit the
    frame is an error naming both files, and so is an image that is not the one its frame file says it was written
    with (:func:`write_light_field` records it there: a write cut short between the two files, or an image
    replaced on its own), wherever the frame read is that file's. A frame file without that record (written
    otherwise, or by an earlier lftorch) is taken as it is.

    With ``return_sha256``, ``(lf, frame, sha256)``: also the SHA-256 (hex) of the image file, the one checked
    against the frame file's record where it has one (the file is hashed once). Wherever a hash is taken, the file
    must stay the same from before its frame file is read until its pixels are decoded (the same inode, size, mtime
    and ctime; a write or a replacement in between moves them), else an ``OSError`` naming it: the hash always
    describes the pixels returned, and a pair another program rewrites during the read is never taken for a pair cut
    short.
    """
    imagefile._check_image_file(path)
    # before the frame file is read: a pair rewritten from here on (write_light_field renames the frame file, then
    # the image) moves the image, so its new hash is never compared with the old frame file's record unnoticed
    before = _identity(path)
    beside = frame_path(path)
    recorded = None  # what the frame file records of this image, where the frame read is that file's
    if frame is None or beside.is_file():
        try:
            data = read_json(beside, "frame file")
            found = Frame.from_dict(data, source=os.fspath(beside))
        except FrameError:
            if frame is None:
                raise
            found = None  # a frame was given: a broken file beside the image is not read
        if frame is None or found == frame:
            frame = found
            recorded = data.get(Frame._IMAGES, {}).get(Path(path).name)
    stamp = None
    if recorded is not None or return_sha256:  # one hash, for the check and for the caller
        stamp = _stamp(path)
        if recorded is not None:
            _check_pair(path, beside, stamp, recorded, before)
    lf = read_image(path)
    if stamp is not None:
        _check_unchanged(path, before)
    _check_fits(path, lf, frame)
    return (lf, frame, stamp["sha256"]) if return_sha256 else (lf, frame)


def _identity(path: str | os.PathLike) -> tuple[int, ...]:
    """What any write to the file ``path`` or its replacement changes: its device, inode, size, mtime and ctime (no
    program can set the ctime back; a Linux before 6.13 stamps it by a clock tick of a few ms, so a write within the
    tick of this stat may keep them all)."""
    st = os.stat(path)
    return st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns


def _check_unchanged(path: str | os.PathLike, before: tuple[int, ...]) -> None:
    """An ``OSError`` naming ``path`` where it is no longer the file it was (its :func:`_identity`, ``before``)."""
    if _identity(path) != before:
        raise OSError(f"{os.fspath(path)}: changed while it was read (its inode, size, mtime or ctime moved "
                      f"during the read); read it again once nothing writes it")


def _check_fits(path: str | os.PathLike, lf: torch.Tensor, frame: Frame) -> None:
    """A ``ValueError`` naming ``path`` where the image ``lf`` (``(..., H, W)``) is not ``frame``'s image shape."""
    if tuple(lf.shape[-2:]) != frame.image_shape:
        raise ValueError(f"{os.fspath(path)}: image is {lf.shape[-2]}×{lf.shape[-1]} pixels, but its "
                         f"{frame.describe()} needs {frame.image_shape[0]}×{frame.image_shape[1]}")


def write_light_field(path: str | os.PathLike, lf: torch.Tensor, frame: Frame, *,
                      also_written: Iterable[str | os.PathLike] = (), **kwargs) -> dict[str, Any]:
    """Write an integral image ``(C, H, W)`` and its frame as ``NAME.json`` beside it (``kwargs``: as
    :func:`write_image`), refusing a ``NAME.json`` that is the frame of another image (:func:`check_shared_frame`;
    ``also_written``: images written with ``frame`` too).

    The image is written (verified) to its temporary file first; the frame file, which records the image's size
    and SHA-256 under ``"images"`` (kept for the other images that share it), is renamed into place next, then the
    image. A failure before the frame's rename leaves the previous pair as it was; a kill (or a failed rename)
    between the two renames leaves the new frame with the old image, which :func:`read_light_field` refuses,
    naming both files, rather than read as a pair. An image of another size than the frame's
    :attr:`~lftorch.Frame.image_shape` is refused (a pair that :func:`read_light_field` could not read).

    Returns:
        what the frame file records of the image written: ``{"size": bytes, "sha256": hex}``.
    """
    _check_fits(path, lf, frame)
    check_shared_frame(path, frame, also_written=also_written)
    target = frame_path(path)
    with contextlib.ExitStack() as held:
        with atomic_path(path) as image_tmp:  # renamed last, once its frame file is in place
            write_image(image_tmp, lf, **kwargs)
            # the records read, the frame file saved and the image renamed under the folder's lock: another writer
            # of an image sharing this frame file (a.png and a.exr) would otherwise save over this one's record
            held.enter_context(_folder_lock(target.parent))
            stamp = _stamp(image_tmp)
            frame.save(target, images={**_images_beside(target), Path(path).name: stamp})
    return stamp


@contextlib.contextmanager
def _folder_lock(folder: Path):
    """An exclusive ``flock`` on ``folder`` itself (no lock file is made), held until the block's caller lets go;
    where the file system cannot lock (``ENOLCK``, ``EOPNOTSUPP``: some network mounts), the block runs unlocked."""
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError as exc:
            if exc.errno not in (errno.ENOLCK, errno.EOPNOTSUPP):
                raise
        yield
    finally:
        os.close(fd)  # (closing the last descriptor releases the lock)


def _stamp(image_file: str | os.PathLike) -> dict[str, Any]:
    """What a frame file records of an image file: its size and SHA-256."""
    return {"size": os.path.getsize(image_file), "sha256": file_sha256(image_file)}


def file_sha256(path: str | os.PathLike) -> str:
    """The SHA-256 of a file's bytes (hex), read 1 MiB at a time."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _images_beside(frame_file: Path) -> dict[str, Any]:
    """The records of the images ``frame_file`` holds that are still beside it (another image sharing the frame:
    ``NAME.exr`` beside ``NAME.png``); none where it holds none or is not a frame file."""
    if not frame_file.is_file():
        return {}
    try:
        data = read_json(frame_file, "frame file")
        Frame.from_dict(data)  # checks the records' form too
    except FrameError:
        return {}
    images = data.get(Frame._IMAGES, {})
    return {name: entry for name, entry in images.items() if (frame_file.parent / name).is_file()}


def _check_pair(path: str | os.PathLike, frame_file: Path, found: dict[str, Any], recorded: Any,
                before: tuple[int, ...]) -> None:
    """A ``ValueError`` naming both files where the image ``path`` (its :func:`_stamp`, ``found``) is not the one
    ``frame_file`` records under its name (``recorded``), and is still the file it was before ``frame_file`` was
    read (its :func:`_identity`, ``before``): one that moved since is being written (:func:`_check_unchanged`), and
    the advice to write the pair again or drop its record would be wrong."""
    if found != recorded:
        _check_unchanged(path, before)
        raise ValueError(f"{os.fspath(path)}: not the image its frame file {frame_file} was written with "
                         f"({found['size']} bytes, SHA-256 {found['sha256'][:12]}…; it records {recorded['size']} "
                         f"bytes, {recorded['sha256'][:12]}…): a write of the pair was cut short between the two "
                         f"files, or the image was replaced on its own. Write the pair again (lftorch translate, "
                         f"write_light_field), or remove {Path(path).name!r} from {frame_file.name}'s \"images\" to "
                         f"take this image with that frame")


def write_frame(path: str | os.PathLike, frame: Frame) -> None:
    """Save ``frame`` as the JSON file ``path``, guarded and atomic: never where ``path`` is the frame of an image
    beside it (``b.json`` of ``b.png``) holding another frame, which would change that image's frame."""
    check_shared_frame(path, frame)
    frame.save(path)

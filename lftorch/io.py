"""Reading and writing images and light fields with OpenImageIO.

Images are ``(C, H, W)`` float32 tensors; integer files are scaled to ``[0, 1]``. Every write is
atomic: the data go to a temporary file beside the target, which is renamed over it only once complete,
so a failed or interrupted write never leaves a half-written file. A light field travels as an integral
image ``NAME.ext`` with its frame beside it as ``NAME.json`` (the seed paper's convention).
"""

from __future__ import annotations

import contextlib
import os
import uuid
from pathlib import Path
from typing import Iterator

import numpy as np
import torch

from .frame import Frame

__all__ = ["read_image", "write_image", "write_animation", "read_light_field", "write_light_field", "frame_path",
           "atomic_path"]

_INTEGER_FORMATS = {"uint8": 255.0, "uint16": 65535.0}
_FLOAT_FORMATS = ("half", "float")
# Formats that store integers only; everything else defaults to 32-bit float.
_DEFAULT_FORMAT = {".png": "uint8", ".jpg": "uint8", ".jpeg": "uint8", ".bmp": "uint8", ".ppm": "uint8",
                   ".pgm": "uint8", ".gif": "uint8", ".webp": "uint8"}


def _oiio():
    import OpenImageIO as oiio  # imported lazily: the geometry does not need it

    return oiio


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[str]:
    """Yield a temporary path beside ``path`` (same extension); rename it over ``path`` on success.

    On any exception the temporary file is removed and ``path`` is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # Named, not created: the writer creates it, so the file gets the usual permissions (umask), not
    # mkstemp's 0600. The extension stays last, since OpenImageIO picks the format from it.
    tmp = str(path.with_name(f".{path.stem}.{uuid.uuid4().hex[:12]}.tmp{path.suffix}"))
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def read_image(path: str | os.PathLike) -> torch.Tensor:
    """Read an image file as a ``(C, H, W)`` float32 tensor (integer formats scaled to ``[0, 1]``).

    Raises:
        OSError: the file is missing or OpenImageIO cannot decode it; the message names the file.
    """
    oiio = _oiio()
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: no such image file")
    image = oiio.ImageInput.open(path)
    if image is None:
        raise OSError(f"{path}: cannot open image: {oiio.geterror()}")
    try:
        pixels = image.read_image(format="float")
        error = image.geterror()
    finally:
        image.close()
    if pixels is None or error:
        raise OSError(f"{path}: cannot read image: {error or 'no pixels'}")
    pixels = np.asarray(pixels, dtype=np.float32)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    return torch.from_numpy(np.ascontiguousarray(pixels.transpose(2, 0, 1)))


def write_image(path: str | os.PathLike, image: torch.Tensor, *, format: str | None = None) -> None:
    """Write a ``(C, H, W)`` (or ``(H, W)``) tensor to ``path``, atomically.

    Args:
        path: the file; its extension picks the file format (PNG, TIFF, EXR, ...).
        image: values in ``[0, 1]`` for integer formats (clipped), any finite values for float ones.
        format: pixel format ``"uint8"``, ``"uint16"``, ``"half"`` or ``"float"``; by default
            ``uint8`` for formats that store only integers (PNG, JPEG, ...) and ``float`` otherwise.
    """
    oiio = _oiio()
    path = os.fspath(path)
    if image.ndim == 2:
        image = image.unsqueeze(0)
    if image.ndim != 3:
        raise ValueError(f"{path}: write_image takes a (C, H, W) tensor, got shape {tuple(image.shape)}")
    fmt = format or _DEFAULT_FORMAT.get(Path(path).suffix.lower(), "float")
    if fmt not in _INTEGER_FORMATS and fmt not in _FLOAT_FORMATS:
        raise ValueError(f"{path}: unknown pixel format {fmt!r}; use uint8, uint16, half or float")
    pixels = image.detach().to("cpu", torch.float32).permute(1, 2, 0).numpy()
    if fmt in _INTEGER_FORMATS:
        scale = _INTEGER_FORMATS[fmt]
        pixels = np.round(np.clip(np.nan_to_num(pixels), 0.0, 1.0) * scale).astype(fmt)
    else:
        pixels = pixels.astype(np.float16 if fmt == "half" else np.float32)
    pixels = np.ascontiguousarray(pixels)
    height, width, channels = pixels.shape
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(tmp)
        if out is None:
            raise OSError(f"{path}: no OpenImageIO writer for this file type: {oiio.geterror()}")
        spec = oiio.ImageSpec(width, height, channels, fmt)
        try:
            if not out.open(tmp, spec) or not out.write_image(pixels):
                raise OSError(f"{path}: cannot write image: {out.geterror()}")
        finally:
            out.close()


def write_animation(path: str | os.PathLike, frames: torch.Tensor, *, fps: float = 8.0) -> None:
    """Write ``frames (T, C, H, W)`` (values in ``[0, 1]``) as an animation, e.g. a looping GIF, atomically."""
    oiio = _oiio()
    path = os.fspath(path)
    if frames.ndim != 4 or frames.shape[0] < 1:
        raise ValueError(f"{path}: write_animation takes frames (T, C, H, W), got shape {tuple(frames.shape)}")
    pixels = np.round(np.clip(np.nan_to_num(frames.detach().to("cpu", torch.float32).permute(0, 2, 3, 1).numpy()),
                              0.0, 1.0) * 255).astype(np.uint8)
    count, height, width, channels = pixels.shape
    spec = oiio.ImageSpec(width, height, channels, "uint8")
    spec.attribute("FramesPerSecond", oiio.TypeRational, (round(fps * 100), 100))
    spec.attribute("oiio:Movie", 1)
    spec.attribute("gif:LoopCount", 0)  # loop forever
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(tmp)
        if out is None or not out.supports("multiimage"):
            raise OSError(f"{path}: no OpenImageIO writer of animations for this file type (try .gif)")
        try:
            ok = out.open(tmp, [spec] * count)
            for index in range(count):
                ok = ok and (index == 0 or out.open(tmp, spec, "AppendSubimage"))
                ok = ok and out.write_image(np.ascontiguousarray(pixels[index]))
            if not ok:
                raise OSError(f"{path}: cannot write animation: {out.geterror()}")
        finally:
            out.close()


def frame_path(image_path: str | os.PathLike) -> Path:
    """The frame file that travels beside an image: ``NAME.ext`` -> ``NAME.json``."""
    return Path(image_path).with_suffix(".json")


def read_light_field(path: str | os.PathLike, frame: Frame | None = None) -> tuple[torch.Tensor, Frame]:
    """Read an integral image and its frame (``NAME.json`` beside it unless ``frame`` is given).

    Returns ``(lf, frame)`` with ``lf`` of shape ``(C, Ny*Ay, Nx*Ax)``; a shape that does not fit the
    frame is an error naming both files.
    """
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{os.fspath(path)}: no such image file")
    if frame is None:
        frame = Frame.load(frame_path(path))
    lf = read_image(path)
    if tuple(lf.shape[-2:]) != frame.image_shape:
        raise ValueError(
            f"{os.fspath(path)}: image is {lf.shape[-2]}×{lf.shape[-1]} pixels, but its {frame.describe()} "
            f"needs {frame.image_shape[0]}×{frame.image_shape[1]}"
        )
    return lf, frame


def write_light_field(path: str | os.PathLike, lf: torch.Tensor, frame: Frame, **kwargs) -> None:
    """Write an integral image ``(C, H, W)`` and its frame as ``NAME.json`` beside it."""
    write_image(path, lf, **kwargs)
    frame.save(frame_path(path))

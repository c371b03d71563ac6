"""Image files as numbers: pixel formats, OpenImageIO reads, PFM, and the one verified writer every image goes
through. numpy and OpenImageIO only (no torch), so that deployment scripts write through it too
(``examples/onnx_inference.py``); :mod:`lftorch.io` wraps it for tensors and light fields.

A write (:func:`write_pixels`) is guarded and atomic (:mod:`lftorch.atomic`); OpenImageIO's error state is checked
after open, write and close, and the file is read back and compared with the pixels written before the rename:
its PNG, EXR and PPM writers report success on a full disk, leaving an empty or cut file. Errors name the user's
path and the reason, never the temporary's name. Values a format cannot hold are an error unless ``clip``;
:func:`output_format` keeps the input's precision and refuses to drop bits; channel names are kept or refused.
"""

from __future__ import annotations

import contextlib
import errno
import os
import tempfile
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from .atomic import WriteError, atomic_path, user_message

__all__ = ["read_pixels", "write_pixels", "encode", "image_format", "channel_names", "output_format",
           "file_extension", "check_lossless", "read_pfm", "write_pfm", "PIXEL_FORMATS", "LOSSY", "IMAGE_EXTENSIONS"]

IMAGE_EXTENSIONS = (".png", ".tif", ".tiff", ".exr", ".jpg", ".jpeg", ".hdr", ".pfm", ".bmp", ".ppm", ".dpx")

PIXEL_FORMATS = ("uint8", "uint16", "half", "float")
_INTEGER_SCALE = {"uint8": 255.0, "uint16": 65535.0}
_HALF_MAX = 65504.0
_BITS = {"uint8": 8, "uint16": 16, "half": 16, "float": 32}  # bits per value: what a smaller format loses
# Pixel formats each file type stores, preferred first; types not listed store all four (TIFF, ...).
_STORED = {".png": ("uint8", "uint16"), ".jpg": ("uint8",), ".jpeg": ("uint8",), ".bmp": ("uint8",),
           ".ppm": ("uint8", "uint16"), ".pgm": ("uint8", "uint16"), ".gif": ("uint8",), ".webp": ("uint8",),
           ".dpx": ("uint8", "uint16"), ".exr": ("float", "half"), ".hdr": ("float",), ".pfm": ("float",)}
# The formats that hold every value of a format exactly (k/255 = 257k/65535; half and float are binary fractions).
_HOLDS = {"uint8": ("uint8", "uint16", "float"), "uint16": ("uint16", "float"), "half": ("half", "float"),
          "float": ("float",)}

# File types whose encoding changes values beyond the pixel format's rounding: lossy codecs (JPEG, WebP: up to 0.77
# off on a noisy integral image), a 256-colour palette (GIF, which also adds an alpha channel), Radiance's shared
# exponent (8 bits of mantissa, negative values written as 0). Written only when the caller says so (lossy=True).
LOSSY = (".jpg", ".jpeg", ".webp", ".gif", ".hdr")


def _oiio():
    import OpenImageIO as oiio  # imported lazily: the geometry does not need it

    return oiio


@contextlib.contextmanager
def _utf8_name(path: str | os.PathLike) -> Iterator[str]:
    """A name OpenImageIO can take for ``path``: itself, or where it is not valid UTF-8 (OpenImageIO's Python
    binding only takes UTF-8), a link with a clean name to it in a temporary folder."""
    path = os.fspath(path)
    try:
        path.encode("utf-8")
        yield path
        return
    except UnicodeEncodeError:
        pass
    suffix = Path(path).suffix.encode("ascii", "ignore").decode() if Path(path).suffix.isascii() else ""
    with tempfile.TemporaryDirectory(prefix="lftorch-name-") as folder:
        link = os.path.join(folder, "image" + suffix)
        os.symlink(os.fsencode(os.path.abspath(path)), link)
        yield link


def _header(path: str | os.PathLike):
    """OpenImageIO's spec of an image file (its header only); errors name the file."""
    oiio = _oiio()
    with _utf8_name(path) as name:
        image = oiio.ImageInput.open(name)
        if image is None:
            raise OSError(f"{os.fspath(path)}: cannot open image: {_one_line(oiio.geterror())}")
        spec = image.spec()
        image.close()
    return spec


def image_format(path: str | os.PathLike) -> str:
    """The pixel format of an image file, as one of :data:`PIXEL_FORMATS` (wider integers and doubles: float)."""
    fmt = str(_header(path).format)
    return fmt if fmt in PIXEL_FORMATS else "float"


def channel_names(path: str | os.PathLike) -> tuple[str, ...]:
    """The channel names of an image file, as OpenImageIO reports them (``("R", "G", "B")``, an EXR's own)."""
    return tuple(_header(path).channelnames)


def output_format(path: str | os.PathLike, like: str | None = None) -> str:
    """The pixel format to write ``path`` in: ``like`` (the input's) where the file type stores it, else the
    smallest stored format that holds its every value exactly (uint8 -> PNG uint8, uint8 or uint16 -> EXR float),
    else uint16 for a float input (float -> PNG uint16, whose values must then lie in [0, 1]). Without ``like``:
    float where stored, else the type's first (PNG: uint8).

    Raises:
        ValueError: the file type stores fewer bits than the input's (uint16 or float into an 8-bit type such as
            BMP): name a format to accept the loss (``format=``, the command line's ``--format``).
    """
    stored = _STORED.get(Path(path).suffix.lower(), ("float", "uint8", "uint16", "half"))
    if like is None:
        return "float" if "float" in stored else stored[0]
    if like not in PIXEL_FORMATS:
        raise ValueError(f"unknown pixel format {like!r}; use one of {', '.join(PIXEL_FORMATS)}")
    holding = [f for f in PIXEL_FORMATS if f in stored and f in _HOLDS[like]]  # PIXEL_FORMATS: smallest first
    if holding:
        return holding[0]
    widest = max(stored, key=PIXEL_FORMATS.index)
    if _BITS[widest] < min(_BITS[like], _BITS["uint16"]):
        raise ValueError(f"{os.fspath(path)}: a {Path(path).suffix} file stores at most {widest} pixels and the "
                         f"input is {like}: {min(_BITS[like], 16) - _BITS[widest]} or more bits per value would be "
                         f"lost; write .png, .tif or .exr, or name the format (format={widest!r}, the command "
                         f"line's --format {widest}) to accept the loss")
    return widest


def file_extension(ext: str) -> str:
    """``"exr"`` or ``".exr"`` as ``".exr"``; an extension OpenImageIO cannot write is an error."""
    if ext in ("", "."):
        raise ValueError(f"{ext!r} is not a file extension: the name has none (add one: .exr, .png, .tif, ...)")
    ext = ext if ext.startswith(".") else "." + ext
    if len(ext) < 2 or any(c in ext for c in "/\\") or ext.count(".") != 1:
        raise ValueError(f"{ext!r} is not a file extension (e.g. exr, png, tif)")
    if not _has_writer(ext):
        raise ValueError(f"{ext!r}: OpenImageIO has no writer for this file type")
    return ext


def check_lossless(path: str | os.PathLike, lossy: bool = False) -> None:
    """``ValueError`` where ``path``'s file type (:data:`LOSSY`) would change the values written, unless ``lossy``."""
    ext = Path(path).suffix.lower()
    if ext in LOSSY and not lossy:
        raise ValueError(f"{os.fspath(path)}: a {ext} file does not keep the values written (lossy compression, a "
                         f"palette or a shared exponent); write .png, .tif or .exr, or pass lossy=True (the "
                         f"command line's --lossy) to accept the change")


def _has_writer(ext: str) -> bool:
    oiio = _oiio()
    found = bool(ext) and oiio.ImageOutput.create("x" + ext) is not None
    oiio.geterror()  # a failed look-up leaves its message behind
    return found


def _check_image_file(path: str | os.PathLike) -> None:
    if os.path.isdir(path):
        raise IsADirectoryError(f"{os.fspath(path)}: a folder, not an image file")
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{os.fspath(path)}: no such image file")


def _one_line(message: str) -> str:
    """OpenImageIO's (and libpng's) multi-line messages as one line, for one-line errors."""
    return "; ".join(line.strip() for line in message.strip().splitlines() if line.strip())


def _open(name: str):
    """OpenImageIO's reader of ``name`` (or ``None``), alpha kept as stored: by default OpenImageIO multiplies a PNG's
    or TIFF's fourth channel into the colours on reading (and divides on writing), which changes the values."""
    oiio = _oiio()
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    return oiio.ImageInput.open(name, config)


def read_pixels(path: str | os.PathLike) -> np.ndarray:
    """An image file as float32 ``(H, W, C)`` pixels (integer formats scaled to ``[0, 1]``; a PFM top row first).

    Raises:
        OSError: the file is missing or OpenImageIO cannot decode it; the message names the file.
    """
    oiio = _oiio()
    _check_image_file(path)
    if _is_pfm(path):  # OpenImageIO's PFM reader returns the rows bottom-up and ignores the scale
        image = read_pfm(path)
        return image[:, :, None] if image.ndim == 2 else np.ascontiguousarray(image.transpose(1, 2, 0))
    with _utf8_name(path) as name:
        image = _open(name)
        if image is None:
            raise OSError(f"{os.fspath(path)}: cannot open image: {_one_line(oiio.geterror())}")
        try:
            pixels = image.read_image(format="float")
            error = image.geterror()
        finally:
            image.close()
    if pixels is None or error:
        raise OSError(f"{os.fspath(path)}: cannot read image: {_one_line(error) or 'no pixels'}")
    pixels = np.asarray(pixels, dtype=np.float32)
    return pixels[:, :, None] if pixels.ndim == 2 else pixels


def _is_pfm(path: str | os.PathLike) -> bool:
    """Whether ``path`` holds a PFM image (its magic ``PF``/``Pf`` and a line break), whatever its name."""
    with open(path, "rb") as fh:
        magic = fh.read(3)
    return magic[:2] in (b"PF", b"Pf") and magic[2:].isspace()


def encode(path: str, pixels: np.ndarray, fmt: str, clip: bool) -> np.ndarray:
    """Float ``(H, W, C)`` pixels as those of ``fmt``; values ``fmt`` cannot hold are an error naming ``path``
    unless ``clip``."""
    pixels = np.asarray(pixels, dtype=np.float32)
    finite = np.isfinite(pixels)
    if fmt in _INTEGER_SCALE:
        scale = _INTEGER_SCALE[fmt]
        low, high = -0.5 / scale, 1 + 0.5 / scale  # what rounds into [0, scale] anyway
        what = "outside [0, 1]"
    else:
        low, high = (-_HALF_MAX, _HALF_MAX) if fmt == "half" else (-np.inf, np.inf)
        what = "beyond ±65504"
    bad_range = finite & ((pixels < low) | (pixels > high))
    bad = bad_range | (~finite if fmt in _INTEGER_SCALE else False)
    if bad.any() and not clip:
        nan, inf = int(np.isnan(pixels).sum()), int(np.isinf(pixels).sum())
        values = pixels[finite]
        span = f" (min {values.min():g}, max {values.max():g})" if values.size else ""
        counts = ", ".join(part for part in (f"{nan} NaN" if nan and fmt in _INTEGER_SCALE else "",
                                             f"{inf} ±inf" if inf and fmt in _INTEGER_SCALE else "",
                                             f"{int(bad_range.sum())} {what}" if bad_range.any() else "") if part)
        raise ValueError(f"{path}: {int(bad.sum())} value(s) a {fmt} file cannot hold: {counts}{span}; "
                         f"pass clip=True (the command line's --clip) to clip them, or write a float format")
    if fmt in _INTEGER_SCALE:
        pixels = np.nan_to_num(pixels, nan=0.0, posinf=1.0, neginf=0.0)
        return np.ascontiguousarray(np.round(np.clip(pixels, 0.0, 1.0) * scale).astype(fmt))
    if fmt == "half":
        pixels = np.where(finite, np.clip(pixels, -_HALF_MAX, _HALF_MAX), pixels)
    return np.ascontiguousarray(pixels.astype(np.float16 if fmt == "half" else np.float32))


def write_pixels(path: str | os.PathLike, pixels: np.ndarray, *, format: str | None = None, clip: bool = False,
                 lossy: bool = False, channels: Sequence[str] | None = None) -> None:
    """Write float ``(H, W, C)`` pixels to ``path``, guarded, verified and atomically (see the module); the
    arguments and errors are those of :func:`lftorch.io.write_image`, which writes tensors through it."""
    oiio = _oiio()
    path = os.fspath(path)
    pixels = np.asarray(pixels)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    if pixels.ndim != 3:
        raise ValueError(f"{path}: an image is (H, W, C) pixels, got shape {pixels.shape}")
    if channels is not None and len(channels) != pixels.shape[2]:
        raise ValueError(f"{path}: {len(channels)} channel names {tuple(channels)} for {pixels.shape[2]} channels")
    check_lossless(path, lossy)
    fmt = format or output_format(path)
    if fmt not in PIXEL_FORMATS:
        raise ValueError(f"{path}: unknown pixel format {fmt!r}; use uint8, uint16, half or float")
    stored = _STORED.get(Path(path).suffix.lower())
    if stored and fmt not in stored:
        raise ValueError(f"{path}: a {Path(path).suffix} file cannot store {fmt} pixels; use {' or '.join(stored)}")
    float_pixels = pixels
    pixels = encode(path, float_pixels, fmt, clip)
    if Path(path).suffix.lower() == ".pfm":  # OpenImageIO's PFM reader flips the rows: ours writes and checks it
        if channels is not None and tuple(channels) != _DEFAULT_NAMES.get(len(channels)):
            raise ValueError(f"{path}: a .pfm file cannot keep the channel names {', '.join(channels)}; write .exr")
        write_pfm(path, np.asarray(float_pixels, dtype=np.float32).transpose(2, 0, 1))
        return
    height, width, count = pixels.shape
    if not _has_writer(Path(path).suffix):
        raise WriteError(f"{path}: OpenImageIO has no writer for {Path(path).suffix or 'files without an extension'}")
    with atomic_path(path) as tmp, _utf8_name(tmp) as name:
        oiio.geterror()  # clear what an earlier call left, so that only this write's errors are seen below
        out = oiio.ImageOutput.create(name)
        if out is None:
            raise WriteError(f"{path}: cannot write image: {user_message(oiio.geterror(), tmp, path)}")
        spec = oiio.ImageSpec(width, height, count, fmt)
        if channels is not None:
            spec.channelnames = tuple(channels)
        spec.attribute("DateTime", "")  # no write time stamped in (EXR, TIFF): the same pixels give the same bytes
        spec.attribute("oiio:UnassociatedAlpha", 1)  # a 4th channel is data: never multiplied into the colours
        ok = out.open(name, spec) and out.write_image(pixels)
        error = out.geterror()  # the PNG writer returns True on a full disk and leaves the error here
        ok = out.close() and ok
        error = user_message(error or out.geterror() or oiio.geterror(), tmp, path)
        # Writers report success on a full disk (PNG, EXR, PPM: an empty or cut file, sometimes no error at all),
        # and some report an error after a good write (TIFF: "failed TIFFWriteCustomDirectory() of the Exif data",
        # every time): a file is kept only if it reads back as exactly the pixels written.
        exact = Path(path).suffix.lower() not in LOSSY  # lossy=True accepts changed values (and GIF's alpha)
        back = _read_back(name, pixels, fmt, exact=exact) if ok else "not written"
        if back is not None:
            raise _write_failure(path, tmp, error or back)
        if exact and channels is not None and (kept := channel_names(name)) != tuple(channels):
            raise ValueError(f"{path}: a {Path(path).suffix} file cannot keep the channel names "
                             f"{', '.join(channels)} (it stores {', '.join(kept)}); write .exr, which keeps them")


# What a file type without channel names calls 1 to 4 channels.
_DEFAULT_NAMES = {1: ("Y",), 2: ("Y", "A"), 3: ("R", "G", "B"), 4: ("R", "G", "B", "A")}


def _read_back(name: str, pixels: np.ndarray, fmt: str, exact: bool = True) -> str | None:
    """``None`` where the file ``name`` decodes to exactly ``pixels`` (``(H, W, C)`` of ``fmt``; to their shape
    only unless ``exact``: a lossy type), else what differs."""
    oiio = _oiio()
    image = _open(name)
    if image is None:
        oiio.geterror()
        return f"the written file does not open ({os.path.getsize(name)} bytes)"
    try:
        back = image.read_image(format=fmt)
        error = image.geterror()
    finally:
        image.close()
    oiio.geterror()
    if back is None or error:
        return f"the written file does not read back ({os.path.getsize(name)} bytes)"
    back = np.asarray(back)
    if back.shape[:2] != pixels.shape[:2] or (exact and (back.size != pixels.size or not np.array_equal(
            back.reshape(pixels.shape), pixels, equal_nan=pixels.dtype.kind == "f"))):
        return "the written file reads back as other pixels"
    return None


def _write_failure(path: str, tmp: str, error: str) -> WriteError:
    """The error of a failed write: the OS reason where it can be told (a full disk), and OpenImageIO's words."""
    detail = (error.strip().splitlines() or ["unknown error"])[0].strip()
    with contextlib.suppress(OSError):
        st = os.statvfs(os.path.dirname(tmp) or ".")
        free = (st.f_bfree if os.geteuid() == 0 else st.f_bavail) * st.f_frsize
        if free < 64 * 1024:
            return WriteError(f"{path}: cannot write image: {os.strerror(errno.ENOSPC)} (OpenImageIO: {detail})",
                              errno.ENOSPC)
    return WriteError(f"{path}: cannot write image: {detail}")


# ------------------------------------------------------------------------------------------- PFM


def read_pfm(path: str | os.PathLike) -> np.ndarray:
    """A PFM file as float32 ``(H, W)`` (``Pf``) or ``(3, H, W)`` (``PF``) numbers, top row first, values times the
    magnitude of the header's scale (its sign gives the byte order), as the HCI benchmark's own reader does.

    Raises:
        ValueError: not a PFM, a bad header (a scale of 0 or not finite), a file cut short; naming the file.
    """
    path = os.fspath(path)
    with open(path, "rb") as fh:
        header = fh.readline().strip()
        if header not in (b"Pf", b"PF"):
            raise ValueError(f"{path}: not a PFM file (header {header[:8]!r})")
        dims, scale_line = _pfm_line(fh), _pfm_line(fh)
        try:
            width, height = (int(v) for v in dims.split())
            scale = float(scale_line)
        except ValueError:
            raise ValueError(f"{path}: bad PFM header: size {dims[:40]!r}, scale {scale_line[:40]!r} (expected "
                             f"'W H' and a non-zero number)") from None
        if width < 1 or height < 1 or scale == 0 or not np.isfinite(scale):
            raise ValueError(f"{path}: bad PFM header: size {width}×{height}, scale {scale:g} (a positive size and "
                             f"a finite, non-zero scale)")
        channels = 3 if header == b"PF" else 1
        raw = fh.read()
    expected = width * height * channels * 4
    if len(raw) != expected:
        raise ValueError(f"{path}: PFM holds {len(raw)} bytes of pixels, its header ({width}×{height}×{channels} "
                         f"float32) says {expected}: the file is cut short or has trailing data")
    data = np.frombuffer(raw, dtype="<f4" if scale < 0 else ">f4").astype(np.float32)
    if abs(scale) != 1.0:
        data = data * np.float32(abs(scale))
    image = np.ascontiguousarray(data.reshape(height, width, channels)[::-1].transpose(2, 0, 1))  # stored bottom-up
    return image[0] if channels == 1 else image


def _pfm_line(fh) -> str:
    """The next header line that is not a comment (``#``), as text."""
    line = fh.readline()
    while line.startswith(b"#"):
        line = fh.readline()
    return line.decode("ascii", "replace").strip()


def write_pfm(path: str | os.PathLike, image) -> None:
    """Write ``(H, W)``/``(1, H, W)`` (``Pf``) or ``(3, H, W)`` (``PF``) as a little-endian float32 PFM with scale
    ``-1`` (:func:`read_pfm` reads it back exactly), rows bottom-up as the format stores them; guarded and atomic,
    its size checked before the rename."""
    array = image.detach().cpu().numpy() if hasattr(image, "detach") else np.asarray(image)  # a tensor, or numbers
    if array.ndim == 3 and array.shape[0] == 1:
        array = array[0]
    if not (array.ndim == 2 or (array.ndim == 3 and array.shape[0] == 3)) or 0 in array.shape:
        raise ValueError(f"{os.fspath(path)}: a PFM holds (H, W), (1, H, W) or (3, H, W), got shape {array.shape}")
    header = b"Pf" if array.ndim == 2 else b"PF"
    pixels = array if array.ndim == 2 else array.transpose(1, 2, 0)  # (H, W[, 3]), channels interleaved
    height, width = pixels.shape[:2]
    head = header + f"\n{width} {height}\n-1.0\n".encode()
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(head)
            fh.write(np.ascontiguousarray(pixels[::-1], dtype="<f4").tobytes())
        if os.path.getsize(tmp) != len(head) + pixels.size * 4:
            raise WriteError(f"{os.fspath(path)}: cannot write image: the file was cut short", errno.EIO)


# ------------------------------------------------------------------------------------------- light fields

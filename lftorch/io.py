"""Reading and writing images, light fields and PFM maps, so that nothing is lost or silently changed.

Images are ``(C, H, W)`` float32 tensors; integer files are scaled to ``[0, 1]``. A light field travels as an
integral image ``NAME.ext`` with its frame beside it as ``NAME.json`` (the seed paper's convention).

Every write is *guarded, verified and atomic* (:mod:`lftorch.atomic`): a read-only target or a folder is refused;
the data go to a temporary file beside the target, ``.NAME.lftorch-tmp-<pid>-<hex>.ext``; OpenImageIO's error
state is checked after open, write and close, and the file is read back and compared with the pixels written
(its PNG, EXR and PPM writers report success on a full disk, leaving an empty or cut file); the file is synced
and only then renamed over the target. On any failure the temporary file is removed, the target is left as it
was, and the error gives the user's path and the operating system's reason. A frame is never written where it
is the frame of another image holding another frame (:func:`check_shared_frame`).

Values are never changed without a word: a pixel format that cannot hold a value (NaN, ±inf or values
outside ``[0, 1]`` for integer formats, beyond ±65504 for ``half``) is an error unless ``clip=True``;
:func:`output_format` picks a format that keeps the input's precision and refuses one that drops bits;
channel names (an EXR's ``R, G, B, Z``) are kept, or refused where the file type cannot store them.
"""

from __future__ import annotations

import contextlib
import errno
import os
import tempfile
from pathlib import Path
from typing import Iterable, Iterator, Sequence

import numpy as np
import torch

from .atomic import TEMPORARY_MARK, WriteError, atomic_path, check_target, check_writable, remove_stale_temporaries
from .atomic import user_message
from .frame import Frame, FrameError

__all__ = ["read_image", "write_image", "write_animation", "read_light_field", "write_light_field", "write_frame",
           "frame_path", "atomic_path", "image_format", "channel_names", "output_format", "remove_stale_temporaries",
           "check_writable", "check_target", "InputGuard", "file_extension", "check_shared_frame", "check_lossless",
           "read_pfm", "write_pfm", "LOSSY", "IMAGE_EXTENSIONS", "WriteError", "PIXEL_FORMATS", "TEMPORARY_MARK"]

# The file types read as integral images (LightFieldFolder, translate-folder) and looked for beside a frame file.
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


# ------------------------------------------------------------------------------------------- guards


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


# ------------------------------------------------------------------------------------------- images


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


def read_image(path: str | os.PathLike) -> torch.Tensor:
    """Read an image file as a ``(C, H, W)`` float32 tensor (integer formats scaled to ``[0, 1]``).

    Raises:
        OSError: the file is missing or OpenImageIO cannot decode it; the message names the file.
    """
    oiio = _oiio()
    _check_image_file(path)
    if _is_pfm(path):  # OpenImageIO's PFM reader returns the rows bottom-up and ignores the scale
        image = read_pfm(path)
        return image.unsqueeze(0) if image.ndim == 2 else image
    with _utf8_name(path) as name:
        image = oiio.ImageInput.open(name)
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
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    return torch.from_numpy(np.ascontiguousarray(pixels.transpose(2, 0, 1)))


def _is_pfm(path: str | os.PathLike) -> bool:
    """Whether ``path`` holds a PFM image (its magic ``PF``/``Pf`` and a line break), whatever its name."""
    with open(path, "rb") as fh:
        magic = fh.read(3)
    return magic[:2] in (b"PF", b"Pf") and magic[2:].isspace()


def _encode(path: str, image: torch.Tensor, fmt: str, clip: bool) -> np.ndarray:
    """``image (C, H, W)`` as the ``(H, W, C)`` pixels of ``fmt``; values ``fmt`` cannot hold are an error
    naming ``path`` unless ``clip``."""
    pixels = image.detach().to("cpu", torch.float32).permute(1, 2, 0).numpy()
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
    oiio = _oiio()
    path = os.fspath(path)
    if image.ndim == 2:
        image = image.unsqueeze(0)
    if image.ndim != 3:
        raise ValueError(f"{path}: write_image takes a (C, H, W) tensor, got shape {tuple(image.shape)}")
    if channels is not None and len(channels) != image.shape[0]:
        raise ValueError(f"{path}: {len(channels)} channel names {tuple(channels)} for {image.shape[0]} channels")
    check_lossless(path, lossy)
    fmt = format or output_format(path)
    if fmt not in PIXEL_FORMATS:
        raise ValueError(f"{path}: unknown pixel format {fmt!r}; use uint8, uint16, half or float")
    stored = _STORED.get(Path(path).suffix.lower())
    if stored and fmt not in stored:
        raise ValueError(f"{path}: a {Path(path).suffix} file cannot store {fmt} pixels; use {' or '.join(stored)}")
    pixels = _encode(path, image, fmt, clip)
    if Path(path).suffix.lower() == ".pfm":  # OpenImageIO's PFM reader flips the rows: ours writes and checks it
        if channels is not None and tuple(channels) != _DEFAULT_NAMES.get(len(channels)):
            raise ValueError(f"{path}: a .pfm file cannot keep the channel names {', '.join(channels)}; write .exr")
        write_pfm(path, image.detach().to("cpu", torch.float32))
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
    image = oiio.ImageInput.open(name)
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


def read_pfm(path: str | os.PathLike) -> torch.Tensor:
    """A PFM file as float32 ``(H, W)`` (``Pf``) or ``(3, H, W)`` (``PF``), top row first, values times the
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
    image = data.reshape(height, width, channels)[::-1]  # rows are stored bottom-up
    image = torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1)))
    return image[0] if channels == 1 else image


def _pfm_line(fh) -> str:
    """The next header line that is not a comment (``#``), as text."""
    line = fh.readline()
    while line.startswith(b"#"):
        line = fh.readline()
    return line.decode("ascii", "replace").strip()


def write_pfm(path: str | os.PathLike, image: torch.Tensor | np.ndarray) -> None:
    """Write ``(H, W)``/``(1, H, W)`` (``Pf``) or ``(3, H, W)`` (``PF``) as a little-endian float32 PFM with scale
    ``-1`` (:func:`read_pfm` reads it back exactly), rows bottom-up as the format stores them; guarded and atomic,
    its size checked before the rename."""
    array = image.detach().cpu().numpy() if isinstance(image, torch.Tensor) else np.asarray(image)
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


def write_animation(path: str | os.PathLike, frames: torch.Tensor, *, fps: float = 8.0) -> None:
    """Write ``frames (T, C, H, W)`` as an 8-bit animation (a looping GIF), verified and atomic like
    :func:`write_image`. Values are clipped to ``[0, 1]``: an animation is a picture to look at, not data."""
    oiio = _oiio()
    path = os.fspath(path)
    if frames.ndim != 4 or frames.shape[0] < 1:
        raise ValueError(f"{path}: write_animation takes frames (T, C, H, W), got shape {tuple(frames.shape)}")
    pixels = np.stack([_encode(path, frame, "uint8", True) for frame in frames])
    count, height, width, channels = pixels.shape
    spec = oiio.ImageSpec(width, height, channels, "uint8")
    spec.attribute("FramesPerSecond", oiio.TypeRational, (round(fps * 100), 100))
    spec.attribute("oiio:Movie", 1)
    spec.attribute("gif:LoopCount", 0)  # loop forever
    with atomic_path(path) as tmp, _utf8_name(tmp) as name:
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
            raise _write_failure(path, tmp, error)


def _frames_back(name: str, count: int) -> str:
    """``""`` where the animation ``name`` decodes to ``count`` frames, else what is wrong."""
    oiio = _oiio()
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
    # NAME.ext for each image type, in lower and upper case (a stat each, not a listing of the folder per output)
    others = [other for other in sorted({target.with_suffix(e) for ext in IMAGE_EXTENSIONS for e in (ext, ext.upper())})
              if other.is_file()]
    ours = {os.path.realpath(p) for p in (path, *also_written)} if others else set()
    for other in others:
        if os.path.realpath(other) not in ours:
            raise ValueError(f"{target}: is also the frame of {other} ({current.describe()}); writing the "
                             f"{frame.describe()} there would change that image's frame. Choose another output "
                             f"name or move {other.name} away")


def read_light_field(path: str | os.PathLike, frame: Frame | None = None) -> tuple[torch.Tensor, Frame]:
    """Read an integral image and its frame (``NAME.json`` beside it unless ``frame`` is given).

    Returns ``(lf, frame)`` with ``lf`` of shape ``(C, Ny*Ay, Nx*Ax)``; a shape that does not fit the
    frame is an error naming both files.
    """
    _check_image_file(path)
    if frame is None:
        frame = Frame.load(frame_path(path))
    lf = read_image(path)
    if tuple(lf.shape[-2:]) != frame.image_shape:
        raise ValueError(
            f"{os.fspath(path)}: image is {lf.shape[-2]}×{lf.shape[-1]} pixels, but its {frame.describe()} "
            f"needs {frame.image_shape[0]}×{frame.image_shape[1]}"
        )
    return lf, frame


def write_light_field(path: str | os.PathLike, lf: torch.Tensor, frame: Frame, *,
                      also_written: Iterable[str | os.PathLike] = (), **kwargs) -> None:
    """Write an integral image ``(C, H, W)`` and its frame as ``NAME.json`` beside it (``kwargs``: as
    :func:`write_image`), refusing a ``NAME.json`` that is the frame of another image (:func:`check_shared_frame`;
    ``also_written``: images written with ``frame`` too).

    The frame is written to its temporary file first and renamed right after the image, so a failure of either
    leaves the previous pair as it was, never a new image with an old frame.
    """
    check_shared_frame(path, frame, also_written=also_written)
    with atomic_path(frame_path(path)) as frame_tmp:
        frame.save(frame_tmp)
        write_image(path, lf, **kwargs)


def write_frame(path: str | os.PathLike, frame: Frame) -> None:
    """Save ``frame`` as the JSON file ``path``, guarded and atomic: never where ``path`` is the frame of an image
    beside it (``b.json`` of ``b.png``) holding another frame, which would change that image's frame."""
    check_shared_frame(path, frame)
    frame.save(path)

"""Light Field Toolbox (LFToolbox, D. G. Dansereau) intrinsics and saved light fields as lftorch frames.

Conventions assumed (those of LFToolbox's ``LFCalRectifyLF`` / ``LFCalDispRectIntrinsics`` and its manual):

- A 5×5 intrinsic matrix ``H`` maps **1-based** sample indices ``[i, j, k, l, 1]`` to rays ``[s, t, u, v, 1]``:
  ``i, j`` index the pixel under a lenslet (horizontal, vertical; the "angular" index of a decoded lenslet image),
  ``k, l`` the lenslet (horizontal, vertical; "spatial"). ``s, t`` are the ray's position on the plane ``z = 0``
  and ``u, v`` its relative direction with plane separation ``D = 1`` — the slope, in lftorch's terms. Metres.
- A light field array ``LF`` is indexed ``LF(j, i, l, k, c)`` in MATLAB order (``L(t, s, v, u, c)`` in the
  manual); a fourth colour channel is LFToolbox's weight.

In a :class:`~lftorch.Frame` the lenslets are the hogels and the pixels under a lenslet the directions: along
x, hogel ``k - 1`` and direction ``i - 1`` (0-based) carry position ``s`` and slope ``u``; along y, ``l - 1`` and
``j - 1`` carry ``t`` and ``v``. The integral image of ``LF`` is therefore ``lf[c, l·Nj + j, k·Ni + i]``
(0-based, :func:`integral_from_lftoolbox`). Only separable ``H`` — no entry mixing the axes — is a frame.

A camera array in the same layout (``i, j`` the camera, ``k, l`` the pixel) has ``s, t`` on the cameras' plane,
where a pixel index moves no position; its frame is put where each pixel's rays meet, its focal plane
(:meth:`Frame.from_lftoolbox`'s default there). H is in metres; frames in millimetres (HCI's) convert with
``units="mm"``. :func:`write_lftoolbox` writes what :func:`read_lftoolbox` and LFToolbox read.
"""

from __future__ import annotations

import os
import time
from typing import Any, Sequence

import numpy as np
import torch

from . import io
from .frame import Frame, FrameError, read_json
from .layout import ORDERS

__all__ = ["frame_from_lftoolbox", "frame_to_lftoolbox", "integral_from_lftoolbox", "lftoolbox_from_integral",
           "read_calinfo", "read_lftoolbox", "write_lftoolbox"]

def frame_from_lftoolbox(h: Any, hogels: Sequence[int], directions: Sequence[int], *, z: float | None = None,
                         units: str = "m", name: str | None = None) -> Frame:
    """The frame of a light field with LFToolbox intrinsics ``H``: :meth:`Frame.from_lftoolbox`.

    Args:
        h: 5×5 intrinsic matrix (``EstCamIntrinsicsH`` of a ``CalInfo.json``, ``RectCamIntrinsicsH`` of a
            rectified light field); separable.
        hogels: lenslet counts ``(Nk, Nl)``.
        directions: pixels per lenslet ``(Ni, Nj)``.
        z: the plane the frame's positions are given on (default: ``z = 0``, LFToolbox's ``s, t`` plane, where H is
            a frame there, else the plane where each hogel's rays meet: a camera array's focal plane).
        units: the frame's length unit, ``"m"`` or ``"mm"``.
        name: the frame's label.

    Example:
        >>> h = np.diag([4e-4, 4e-4, 2e-3, 2e-3, 1.0])
        >>> h[0, 2] = h[1, 3] = -5e-5; h[2, 0] = h[3, 1] = -1e-3
        >>> f = frame_from_lftoolbox(h, hogels=(30, 20), directions=(9, 9))
        >>> f.hogels, f.directions, bool(np.abs(frame_to_lftoolbox(f) - h).max() < 1e-15)
        ((30, 20), (9, 9), True)
    """
    return Frame.from_lftoolbox(h, hogels, directions, z=z, units=units, name=name)


def frame_to_lftoolbox(frame: Frame, units: str = "m") -> np.ndarray:
    """LFToolbox's 5×5 intrinsic matrix ``H`` of ``frame`` (lengths in ``units``): :meth:`Frame.to_lftoolbox`."""
    return frame.to_lftoolbox(units)


def integral_from_lftoolbox(lf: np.ndarray) -> np.ndarray:
    """An LFToolbox array ``(Nj, Ni, Nl, Nk, C)`` (MATLAB order ``LF(j, i, l, k, c)``) as an integral image
    ``(C, Nl·Nj, Nk·Ni)``: row ``l·Nj + j``, column ``k·Ni + i`` (hogel-major, as lftorch.layout)."""
    nj, ni, nl, nk, channels = lf.shape
    return np.ascontiguousarray(lf.transpose(4, 2, 0, 3, 1)).reshape(channels, nl * nj, nk * ni)


def lftoolbox_from_integral(image: np.ndarray, ni: int, nj: int) -> np.ndarray:
    """Inverse of :func:`integral_from_lftoolbox`: ``(C, Nl·Nj, Nk·Ni)`` -> ``(Nj, Ni, Nl, Nk, C)``."""
    channels, rows, cols = image.shape
    return np.ascontiguousarray(image.reshape(channels, rows // nj, nj, cols // ni, ni).transpose(2, 4, 1, 3, 0))


def read_calinfo(path: str | os.PathLike) -> np.ndarray:
    """``EstCamIntrinsicsH`` of an LFToolbox calibration file (``CalInfo.json``), ``(5, 5)`` float64."""
    path = os.fspath(path)
    info = read_json(path, "calibration file")
    if not isinstance(info, dict) or "EstCamIntrinsicsH" not in info:
        raise FrameError(f"{path}: no EstCamIntrinsicsH (not an LFToolbox CalInfo file)")
    try:
        return Frame._lftoolbox_h(info["EstCamIntrinsicsH"])
    except FrameError as exc:
        raise FrameError(f"{path}: {exc}") from None


def _matlab_v73(path: str) -> dict[str, Any]:
    """``LF`` and ``RectOptions.RectCamIntrinsicsH`` of an HDF5 file. MATLAB v7.3 writes column-major arrays (h5py
    sees the axes reversed, marked by a ``MATLAB_class`` attribute); a dataset without that mark is taken as
    written from C order, ``LF`` as ``(Nj, Ni, Nl, Nk, C)``."""
    import h5py

    def array(dataset) -> np.ndarray:
        data = dataset[()]
        return data.T if "MATLAB_class" in dataset.attrs else data

    out: dict[str, Any] = {}
    try:
        with h5py.File(path, "r") as fh:
            if isinstance(fh.get("LF"), h5py.Dataset):
                out["LF"] = array(fh["LF"])
            rect = fh.get("RectOptions")
            if isinstance(rect, h5py.Group) and isinstance(rect.get("RectCamIntrinsicsH"), h5py.Dataset):
                out["RectOptions"] = {"RectCamIntrinsicsH": array(rect["RectCamIntrinsicsH"])}
    except (OSError, ValueError, KeyError, TypeError) as exc:  # truncated or corrupt: h5py's words, no file name
        raise FrameError(f"{path}: not a readable HDF5 (MATLAB v7.3) file: {exc}") from None
    return out


def _matlab_v7(path: str) -> dict[str, Any]:
    from scipy import io

    try:
        return io.loadmat(path, simplify_cells=True, variable_names=["LF", "RectOptions"])
    except Exception as exc:  # noqa: BLE001 - a truncated or corrupt file fails anywhere in scipy's reader
        # (IndexError, zlib.error, ...); the file is what is wrong, whatever the reader tripped on
        raise FrameError(f"{path}: not a readable MATLAB file: {exc or type(exc).__name__}") from None


def _reversed_directions(h: np.ndarray, ni: int, nj: int) -> np.ndarray:
    """``H`` for the direction indices reversed, ``i -> Ni + 1 - i`` and ``j -> Nj + 1 - j`` (1-based)."""
    h = np.array(h, dtype=np.float64)
    for col, n in ((0, ni), (1, nj)):
        h[:4, 4] += h[:4, col] * (n + 1)
        h[:4, col] = -h[:4, col]
    return h


def _check_order(order: str) -> None:
    if order not in ORDERS:
        raise ValueError(f"LFToolbox: order must be one of {ORDERS}, got {order!r}")


def read_lftoolbox(path: str | os.PathLike, h: Any = None, *, z: float | None = None, units: str = "m",
                   order: str = "direction", weight: bool = False, name: str | None = None):
    """Read a light field saved by LFToolbox (or any ``.mat`` with an ``LF`` array in its order, such as BasicLFSR's).

    Args:
        path: ``.mat`` (v7, read with ``scipy.io``; v7.3 is HDF5, read with ``h5py``) or ``.h5`` holding ``LF``
            ``(Nj, Ni, Nl, Nk, C)`` in MATLAB order (4D ``(Nj, Ni, Nl, Nk)`` for one channel).
        h: the intrinsics, overriding the file's: a 5×5 matrix (for an unrectified decode, its calibration's
            ``EstCamIntrinsicsH``, :func:`read_calinfo`). By default ``RectOptions.RectCamIntrinsicsH`` of a
            rectified light field; a file without it (``LFMetadata`` only locates the calibration) needs ``h``.
        z: the plane to put the frame on, in ``units`` (default as :meth:`Frame.from_lftoolbox`: ``z = 0``, or a
            camera array's focal plane).
        units: the frame's length unit, ``"m"`` (LFToolbox's) or ``"mm"``.
        order: ``"direction"`` (the file's indices as they are) or ``"camera"``: the file's ``i, j`` reversed, as
            :func:`write_lftoolbox` writes with ``order="camera"`` (the same rays either way).
        weight: also return LFToolbox's weight channel (the last of 2 or 4 channels), ``(1, Nl·Nj, Nk·Ni)`` or
            ``None`` where the file has none.
        name: the frame's label (default: the file's stem).

    Returns:
        ``(lf, frame)`` (``(lf, frame, weight)`` with ``weight=True``): the integral image ``(C, Nl·Nj, Nk·Ni)``
        float32 (integers scaled by their type's maximum; a weight channel dropped from it, as LFToolbox's own
        displays do) and its frame (:func:`frame_from_lftoolbox`).

    Example:
        >>> import tempfile, scipy.io
        >>> h = np.diag([4e-4, 4e-4, 2e-3, 2e-3, 1.0])
        >>> h[0, 2] = h[1, 3] = -5e-5; h[2, 0] = h[3, 1] = -1e-3
        >>> path = os.path.join(tempfile.mkdtemp(), "lf.mat")
        >>> lf = np.zeros((5, 5, 8, 9, 3), np.uint16)  # (Nj, Ni, Nl, Nk, C)
        >>> scipy.io.savemat(path, {"LF": lf, "RectOptions": {"RectCamIntrinsicsH": h}})
        >>> lf, frame = read_lftoolbox(path)
        >>> tuple(lf.shape), frame.hogels, frame.directions
        ((3, 40, 45), (9, 8), (5, 5))
    """
    path = os.fspath(path)
    _check_order(order)
    if not os.path.isfile(path):
        raise FrameError(f"{path}: no such file")
    import h5py

    data = _matlab_v73(path) if h5py.is_hdf5(path) else _matlab_v7(path)
    if "LF" not in data:
        raise FrameError(f"{path}: no variable 'LF' (not an LFToolbox light field)")
    lf = np.asarray(data["LF"])
    if lf.ndim == 4:
        lf = lf[..., None]
    if lf.ndim != 5 or lf.dtype.kind not in "uif":
        raise FrameError(f"{path}: 'LF' must be a numeric array (Nj, Ni, Nl, Nk[, C]), got shape {lf.shape}, "
                         f"dtype {lf.dtype}")
    rect = data.get("RectOptions")
    if h is None and isinstance(rect, dict):
        h = rect.get("RectCamIntrinsicsH")
    if h is None:
        raise FrameError(f"{path}: no RectOptions.RectCamIntrinsicsH (an unrectified decode?): pass the "
                         f"intrinsics as h=, e.g. read_calinfo('CalInfo.json')")
    nj, ni, nl, nk, channels = lf.shape
    if order == "camera":
        lf, h = lf[::-1, ::-1], _reversed_directions(np.asarray(h, dtype=np.float64), ni, nj)
    scale = float(np.iinfo(lf.dtype).max) if lf.dtype.kind in "ui" else 1.0
    image = torch.from_numpy(integral_from_lftoolbox(lf).astype(np.float32) / np.float32(scale))
    weights = image[-1:] if channels in (2, 4) else None
    if weights is not None:
        image = image[:-1]
    try:
        frame = frame_from_lftoolbox(h, hogels=(nk, nl), directions=(ni, nj), z=z, units=units,
                                     name=name or os.path.splitext(os.path.basename(path))[0])
    except FrameError as exc:
        raise FrameError(f"{path}: {exc}") from None
    return (image, frame, weights) if weight else (image, frame)


_V73_HEADER = "MATLAB 7.3 MAT-file, Platform: lftorch, Created on: {}, HDF5 schema 1.00 ."


def write_lftoolbox(path: str | os.PathLike, lf: torch.Tensor, frame: Frame, *, units: str = "m",
                    order: str = "direction", weight: torch.Tensor | None = None, dtype: str = "float32",
                    version: str = "v7") -> None:
    """Save an integral image as LFToolbox saves a rectified light field: ``LF`` and ``RectOptions.RectCamIntrinsicsH``.

    Args:
        path: the ``.mat`` file, written atomically (a failed write leaves the old file).
        lf: integral image ``(C, Nl·Nj, Nk·Ni)`` of ``frame``, C = 1 or 3, values in [0, 1].
        frame: its frame (lenslets are hogels: :meth:`Frame.to_lftoolbox`).
        units: the frame's length unit, ``"m"`` or ``"mm"`` (HCI's); ``H`` is written in metres, LFToolbox's.
        order: ``"direction"`` (lftorch's direction index is the file's ``i, j``) or ``"camera"``: reversed, so that
            a camera array's first camera (HCI's ``input_Cam000``) is ``i = j = 1``; ``H`` says which either way.
        weight: LFToolbox's optional weight channel ``(1, Nl·Nj, Nk·Ni)`` or ``(Nl·Nj, Nk·Ni)`` in [0, 1], stored
            after the colours (``LFFiltShiftSum`` normalises by it).
        dtype: ``"float32"`` (MATLAB single) or ``"uint16"`` (LFToolbox's decodes; values × 65535, rounded).
        version: ``"v7"`` (``scipy.io.savemat``) or ``"v7.3"`` (HDF5, as MATLAB's ``save -v7.3``).
    """
    _check_order(order)
    if version not in ("v7", "v7.3"):
        raise ValueError(f"write_lftoolbox: version must be 'v7' or 'v7.3', got {version!r}")
    if dtype not in ("float32", "uint16"):
        raise ValueError(f"write_lftoolbox: dtype must be 'float32' or 'uint16', got {dtype!r}")
    if lf.ndim != 3 or lf.shape[0] not in (1, 3) or tuple(lf.shape[1:]) != frame.image_shape:
        raise ValueError(f"write_lftoolbox: lf must be (1 or 3, {frame.image_shape[0]}, {frame.image_shape[1]}) for "
                         f"the {frame.describe()}, got shape {tuple(lf.shape)}")
    image = lf.detach().cpu().float()
    if weight is not None:
        weight = weight.detach().cpu().float()
        weight = weight[None] if weight.ndim == 2 else weight
        if tuple(weight.shape) != (1, *frame.image_shape):
            raise ValueError(f"write_lftoolbox: weight must be (1, {frame.image_shape[0]}, {frame.image_shape[1]}), "
                             f"got shape {tuple(weight.shape)}")
        image = torch.cat([image, weight])
    (ni, nj) = frame.directions
    h = frame.to_lftoolbox(units)
    array = lftoolbox_from_integral(image.numpy(), ni, nj)
    if order == "camera":
        array, h = np.ascontiguousarray(array[::-1, ::-1]), _reversed_directions(h, ni, nj)
    if dtype == "uint16":
        if not np.isfinite(array).all():
            raise ValueError("write_lftoolbox: uint16 cannot hold the light field's non-finite values (write float32)")
        array = np.round(np.clip(array, 0, 1) * 65535).astype(np.uint16)
    with io.atomic_path(path) as tmp:
        if version == "v7":
            from scipy import io as scipy_io

            scipy_io.savemat(tmp, {"LF": array, "RectOptions": {"RectCamIntrinsicsH": h}}, appendmat=False,
                             do_compression=True)
        else:
            _write_v73(tmp, array, h)


def _write_v73(path: str, array: np.ndarray, h: np.ndarray) -> None:
    """MATLAB's v7.3 layout: HDF5 behind a 512-byte MAT header, arrays column-major (stored transposed) and marked
    with their ``MATLAB_class``, a struct as a group."""
    import h5py

    with h5py.File(path, "w", userblock_size=512) as fh:
        fh.create_dataset("LF", data=array.T, compression="gzip").attrs["MATLAB_class"] = np.bytes_(
            "single" if array.dtype == np.float32 else "uint16")
        rect = fh.create_group("RectOptions")
        rect.attrs["MATLAB_class"] = np.bytes_("struct")
        rect.create_dataset("RectCamIntrinsicsH", data=h.T).attrs["MATLAB_class"] = np.bytes_("double")
    header = _V73_HEADER.format(time.strftime("%a %b %d %H:%M:%S %Y")).encode().ljust(116)
    with open(path, "r+b") as fh:  # text, subsystem offset, version 0x0200, endian indicator "IM"
        fh.write(header[:116] + b"\0" * 8 + b"\x00\x02" + b"IM")

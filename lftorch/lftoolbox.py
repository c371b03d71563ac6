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
"""

from __future__ import annotations

import os
from typing import Any, Sequence

import numpy as np
import torch

from .frame import Frame, FrameError, read_json

__all__ = ["frame_from_lftoolbox", "frame_to_lftoolbox", "integral_from_lftoolbox", "read_calinfo", "read_lftoolbox"]

# Per axis, the rows and columns of H: (position row, slope row, direction column, hogel column), 0-based.
_AXIS_ENTRIES = ((0, 2, 0, 2), (1, 3, 1, 3))
_NAMES = "ijkl"
_RAYS = "stuv"


def _check_h(h: Any) -> np.ndarray:
    """``H`` as a float64 ``(5, 5)`` array; refuses non-finite values, a last row other than ``[0, 0, 0, 0, 1]``
    and cross terms between the axes, naming the entry."""
    try:
        h = np.asarray(h, dtype=np.float64)
    except (TypeError, ValueError):
        raise FrameError(f"LFToolbox intrinsics: expected a 5×5 matrix of numbers, got {h!r}") from None
    if h.shape != (5, 5):
        raise FrameError(f"LFToolbox intrinsics: expected a 5×5 matrix, got shape {h.shape}")
    if not np.isfinite(h).all():
        raise FrameError("LFToolbox intrinsics: H has non-finite entries")
    if not np.array_equal(h[4], [0, 0, 0, 0, 1]):
        raise FrameError(f"LFToolbox intrinsics: the last row of H must be [0, 0, 0, 0, 1], got {h[4].tolist()}")
    for row in range(4):
        for col in range(4):
            if h[row, col] != 0 and (row % 2) != (col % 2):  # s, u from i, k; t, v from j, l
                raise FrameError(
                    f"LFToolbox intrinsics: H[{row}, {col}] = {h[row, col]:g} couples {_RAYS[row]} with index "
                    f"{_NAMES[col]} (the other axis): only separable intrinsics are a frame")
    return h


def frame_from_lftoolbox(h: Any, hogels: Sequence[int], directions: Sequence[int], *, z: float = 0.0,
                         name: str | None = None) -> Frame:
    """The frame of a light field with LFToolbox intrinsics ``H`` (:meth:`Frame.from_lftoolbox`).

    Args:
        h: 5×5 intrinsic matrix (``EstCamIntrinsicsH`` of a ``CalInfo.json``, ``RectCamIntrinsicsH`` of a
            rectified light field); separable.
        hogels: lenslet counts ``(Nk, Nl)``.
        directions: pixels per lenslet ``(Ni, Nj)``.
        z: the plane the frame's positions are given on (LFToolbox's ``s, t`` lie on ``z = 0``); the rays are
            the same whatever ``z``, only their parameterisation moves.
        name: the frame's label.

    Example:
        >>> h = np.diag([4e-4, 4e-4, 2e-3, 2e-3, 1.0])
        >>> h[0, 2] = h[1, 3] = -5e-5; h[2, 0] = h[3, 1] = -1e-3
        >>> f = frame_from_lftoolbox(h, hogels=(30, 20), directions=(9, 9))
        >>> f.hogels, f.directions, bool(np.abs(frame_to_lftoolbox(f) - h).max() < 1e-15)
        ((30, 20), (9, 9), True)
    """
    h = _check_h(h)
    maps = []
    for pos, slope, dcol, hcol in _AXIS_ENTRIES:
        # 1-based (j + 1, k + 1): the constant term absorbs one step of each index
        a, b, c, d = h[pos, hcol], h[pos, dcol], h[slope, hcol], h[slope, dcol]
        x0, t0 = h[pos, 4] + a + b, h[slope, 4] + c + d
        # positions on the plane z: x + z·t
        maps.append([[a + z * c, b + z * d, x0 + z * t0], [c, d, t0]])
    try:
        return Frame.from_affine(*maps, hogels=hogels, directions=directions, z=z, name=name)
    except FrameError as exc:
        raise FrameError(f"LFToolbox intrinsics on the plane z = {z}: {exc}; another plane (z=…) may hold "
                         f"them") from None


def frame_to_lftoolbox(frame: Frame) -> np.ndarray:
    """LFToolbox's 5×5 intrinsic matrix ``H`` of ``frame`` (:meth:`Frame.to_lftoolbox`): 1-based ``[i, j, k, l, 1]``
    to ``[s, t, u, v, 1]``, positions on the plane ``z = 0``, float64."""
    h = np.eye(5)
    for axis, (pos, slope, dcol, hcol) in enumerate(_AXIS_ENTRIES):
        (a, b, x0), (c, d, t0), _ = frame.affine(axis).tolist()
        a, b, x0 = a - frame.z * c, b - frame.z * d, x0 - frame.z * t0  # positions on z = 0
        h[pos, hcol], h[pos, dcol], h[pos, 4] = a, b, x0 - a - b
        h[slope, hcol], h[slope, dcol], h[slope, 4] = c, d, t0 - c - d
    return h


def integral_from_lftoolbox(lf: np.ndarray) -> np.ndarray:
    """An LFToolbox array ``(Nj, Ni, Nl, Nk, C)`` (MATLAB order ``LF(j, i, l, k, c)``) as an integral image
    ``(C, Nl·Nj, Nk·Ni)``: row ``l·Nj + j``, column ``k·Ni + i`` (hogel-major, DESIGN.md §3)."""
    nj, ni, nl, nk, channels = lf.shape
    return np.ascontiguousarray(lf.transpose(4, 2, 0, 3, 1)).reshape(channels, nl * nj, nk * ni)


def read_calinfo(path: str | os.PathLike) -> np.ndarray:
    """``EstCamIntrinsicsH`` of an LFToolbox calibration file (``CalInfo.json``), ``(5, 5)`` float64."""
    path = os.fspath(path)
    info = read_json(path, "calibration file")
    if not isinstance(info, dict) or "EstCamIntrinsicsH" not in info:
        raise FrameError(f"{path}: no EstCamIntrinsicsH (not an LFToolbox CalInfo file)")
    try:
        return _check_h(info["EstCamIntrinsicsH"])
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
    with h5py.File(path, "r") as fh:
        if isinstance(fh.get("LF"), h5py.Dataset):
            out["LF"] = array(fh["LF"])
        rect = fh.get("RectOptions")
        if isinstance(rect, h5py.Group) and isinstance(rect.get("RectCamIntrinsicsH"), h5py.Dataset):
            out["RectOptions"] = {"RectCamIntrinsicsH": array(rect["RectCamIntrinsicsH"])}
    return out


def _matlab_v7(path: str) -> dict[str, Any]:
    from scipy import io

    try:
        return io.loadmat(path, simplify_cells=True, variable_names=["LF", "RectOptions"])
    except (io.matlab.MatReadError, ValueError, TypeError, OSError, NotImplementedError) as exc:
        raise FrameError(f"{path}: not a readable MATLAB file: {exc}") from None


def read_lftoolbox(path: str | os.PathLike, h: Any = None, *, name: str | None = None) -> tuple[torch.Tensor, Frame]:
    """Read a light field saved by LFToolbox (or any ``.mat`` with an ``LF`` array in its order, such as BasicLFSR's).

    Args:
        path: ``.mat`` (v7, read with ``scipy.io``; v7.3 is HDF5, read with ``h5py``) or ``.h5`` holding ``LF``
            ``(Nj, Ni, Nl, Nk, C)`` in MATLAB order (4D ``(Nj, Ni, Nl, Nk)`` for one channel).
        h: the intrinsics, overriding the file's: a 5×5 matrix (for an unrectified decode, its calibration's
            ``EstCamIntrinsicsH``, :func:`read_calinfo`). By default ``RectOptions.RectCamIntrinsicsH`` of a
            rectified light field; a file without it (``LFMetadata`` only locates the calibration) needs ``h``.
        name: the frame's label (default: the file's stem).

    Returns:
        ``(lf, frame)``: the integral image ``(C, Nl·Nj, Nk·Ni)`` float32 (integers scaled by their type's maximum;
        a 4-channel array's weight channel dropped, as LFToolbox's own displays do) and its frame
        (:func:`frame_from_lftoolbox`, positions on ``z = 0``, metres).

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
    if lf.shape[4] == 4:
        lf = lf[..., :3]
    scale = float(np.iinfo(lf.dtype).max) if lf.dtype.kind in "ui" else 1.0
    image = torch.from_numpy(integral_from_lftoolbox(lf).astype(np.float32) / np.float32(scale))
    nj, ni, nl, nk = lf.shape[:4]
    try:
        frame = frame_from_lftoolbox(h, hogels=(nk, nl), directions=(ni, nj),
                                     name=name or os.path.splitext(os.path.basename(path))[0])
    except FrameError as exc:
        raise FrameError(f"{path}: {exc}") from None
    return image, frame

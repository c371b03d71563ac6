"""Overlapping spatial tiles of a light field, for networks that cannot take a whole one (BasicLFSR's test-time
``LFdivide`` / ``LFintegrate``).

Each tile is ``patch × patch`` hogels of every view, as an integral image; tiles start every ``stride`` hogels.
BasicLFSR's rule: a margin ``(patch - stride) / 2`` on each side of a tile's central ``stride × stride`` block, the
views extended beyond their edges by mirror images (edge sample repeated, its ``ImageExtend``), and
``ceil(N / stride)`` tiles along an axis of ``N`` hogels. :func:`integrate` keeps each tile's central block (its
``LFintegrate``), so ``integrate(divide(lf))`` is ``lf`` exactly; ``blend="linear"`` averages overlapping
predictions with weights falling off towards each tile's edge instead, which hides seams between tiles a network
treated differently.

For super-resolution, divide the low-resolution input with ``patch, stride`` and integrate the network's tiles
with ``patch·scale, stride·scale`` and the high-resolution frame, as BasicLFSR's ``test.py`` does.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from .frame import Frame
from .layout import to_integral, to_views

__all__ = ["BLENDS", "divide", "integrate", "tile_counts"]

BLENDS = ("crop", "linear")


def _check_tiling(patch: int, stride: int) -> int:
    """The margin ``(patch - stride) / 2``; errors for counts that leave a gap or an uneven margin."""
    for key, value in (("patch", patch), ("stride", stride)):
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ValueError(f"tiles: {key} must be a positive integer, got {value!r}")
    if stride > patch or (patch - stride) % 2:
        raise ValueError(f"tiles: need stride ≤ patch and an even overlap patch - stride (a margin on both "
                         f"sides), got patch={patch}, stride={stride}")
    return (patch - stride) // 2


def tile_counts(frame: Frame, stride: int) -> tuple[int, int]:
    """Tiles ``(along y, along x)`` of a frame: ``ceil(N / stride)`` per axis."""
    nx, ny = frame.hogels
    return math.ceil(ny / stride), math.ceil(nx / stride)


def _symmetric(n: int, lo: int, length: int) -> Tensor:
    """Indices ``-lo … length - lo - 1`` of a length-``n`` axis mirrored at its edges (``… 1 0 | 0 1 … n-1 |
    n-1 n-2 …``), however far."""
    k = torch.arange(-lo, length - lo) % (2 * n)
    return torch.where(k < n, k, 2 * n - 1 - k)


def divide(lf: Tensor, frame: Frame, *, patch: int, stride: int) -> Tensor:
    """Cut an integral image into overlapping tiles of ``patch × patch`` hogels (BasicLFSR's ``LFdivide``).

    Args:
        lf: integral image of ``frame``, ``(B, C, Ny·Ay, Nx·Ax)`` or ``(C, Ny·Ay, Nx·Ax)``.
        frame: its frame.
        patch: hogels per tile side.
        stride: hogels between tile starts (≤ patch, ``patch - stride`` even).

    Returns:
        tiles ``(B, Ty, Tx, C, patch·Ay, patch·Ax)`` (no ``B`` without one), ``(Ty, Tx)`` = :func:`tile_counts`;
        tile ``(ty, tx)`` holds hogels ``ty·stride - m … ty·stride - m + patch - 1`` (``m`` the margin) along y,
        mirrored where outside the frame, and likewise along x.

    Example:
        >>> f = Frame(hogels=(10, 7), directions=3, fov_deg=20, size=1.0)
        >>> lf = torch.rand(2, 1, 21, 30)
        >>> tiles = divide(lf, f, patch=6, stride=4)
        >>> tiles.shape, torch.equal(integrate(tiles, f, patch=6, stride=4), lf)
        (torch.Size([2, 2, 3, 1, 18, 18]), True)
    """
    margin = _check_tiling(patch, stride)
    views = to_views(lf, frame)  # (..., C, Ay, Ax, Ny, Nx)
    (nx, ny), (ty, tx) = frame.hogels, tile_counts(frame, stride)
    rows = _symmetric(ny, margin, (ty - 1) * stride + patch)
    cols = _symmetric(nx, margin, (tx - 1) * stride + patch)
    padded = views[..., rows, :][..., cols]
    tiles = padded.unfold(-2, patch, stride).unfold(-2, patch, stride)  # (..., C, Ay, Ax, Ty, Tx, patch, patch)
    d = tiles.ndim - 7  # 1 with a batch dimension
    tiles = tiles.permute(*range(d), d + 3, d + 4, d, d + 1, d + 2, d + 5, d + 6)  # (..., Ty, Tx, C, Ay, Ax, p, p)
    images = to_integral(tiles.reshape(-1, *tiles.shape[d + 2:]))  # (B·Ty·Tx, C, p·Ay, p·Ax)
    return images.reshape(*tiles.shape[:d + 2], *images.shape[1:])


def _tile_image(frame: Frame, patch: int) -> tuple[int, int]:
    """The integral image shape ``(rows, columns)`` of a tile."""
    (ax, ay) = frame.directions
    return patch * ay, patch * ax


def integrate(tiles: Tensor, frame: Frame, *, patch: int, stride: int, blend: str = "crop") -> Tensor:
    """Put tiles back together into an integral image of ``frame`` (BasicLFSR's ``LFintegrate``).

    Args:
        tiles: ``(B, Ty, Tx, C, patch·Ay, patch·Ax)`` or ``(Ty, Tx, C, …)``, laid out as :func:`divide` makes them
            for ``frame`` (for super-resolution: the network's output tiles, ``frame`` the high-resolution frame and
            ``patch``, ``stride`` the input's times the scale).
        frame: the frame of the whole.
        patch, stride: as :func:`divide`.
        blend: ``"crop"`` (BasicLFSR's): each hogel from the tile whose central ``stride × stride`` block holds it;
            ``"linear"``: the mean of every tile holding it, weighted by ``(1 + distance to the tile's edge)`` along
            each axis.

    Returns:
        the integral image ``(B, C, Ny·Ay, Nx·Ax)`` (``(C, …)`` for tiles without ``B``).
    """
    margin = _check_tiling(patch, stride)
    if blend not in BLENDS:
        raise ValueError(f"integrate: blend must be one of {BLENDS}, got {blend!r}")
    (nx, ny), (ax, ay), (ty, tx) = frame.hogels, frame.directions, tile_counts(frame, stride)
    if tiles.ndim not in (5, 6) or tuple(tiles.shape[-5:-3]) != (ty, tx) or \
            tuple(tiles.shape[-2:]) != _tile_image(frame, patch):
        raise ValueError(f"integrate: expected tiles (B, {ty}, {tx}, C, {patch * ay}, {patch * ax}) or (without B) for "
                         f"patch={patch}, stride={stride} of {frame.describe()}, got shape {tuple(tiles.shape)}")
    lead = tiles.shape[:-3]
    tile_frame = frame.replace(hogels=(patch, patch))
    views = to_views(tiles.reshape(-1, *tiles.shape[-3:]), tile_frame).reshape(*lead, -1, ay, ax, patch, patch)
    d = views.ndim - 7
    views = views.permute(*range(d), d + 2, d + 3, d + 4, d, d + 5, d + 1, d + 6)  # (..., C, Ay, Ax, Ty, p, Tx, p)
    if blend == "crop":
        block = views[..., margin:margin + stride, :, margin:margin + stride]
        whole = block.reshape(*block.shape[:-4], ty * stride, tx * stride)[..., :ny, :nx]
    else:
        whole = _blended(views, margin, stride, (ny, nx))
    return to_integral(whole.contiguous())


def _blended(views: Tensor, margin: int, stride: int, size: tuple[int, int]) -> Tensor:
    """Weighted mean of overlapping tile views ``(..., Ty, p, Tx, p)`` on the padded canvas, cut to ``size``."""
    *lead, ty, patch, tx, _ = views.shape
    k = torch.arange(patch, dtype=views.dtype)
    tent = torch.minimum(k, patch - 1 - k) + 1
    weight = tent.view(patch, 1) * tent.view(1, patch)
    canvas = ((ty - 1) * stride + patch, (tx - 1) * stride + patch)

    def fold(x: Tensor) -> Tensor:  # (N, Ty, p, Tx, p) -> (N, canvas) summed where tiles overlap
        cols = x.permute(0, 2, 4, 1, 3).reshape(x.shape[0], patch * patch, ty * tx)
        return F.fold(cols, canvas, patch, stride=stride)[:, 0]

    flat = views.reshape(-1, ty, patch, tx, patch) * weight.view(patch, 1, patch)
    total = fold(flat) / fold(weight.view(1, 1, patch, 1, patch).expand(1, ty, patch, tx, patch))
    ny, nx = size
    return total[:, margin:margin + ny, margin:margin + nx].reshape(*lead, ny, nx)

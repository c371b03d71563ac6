"""The export-only formulation of frame translation: the computation :mod:`lftorch.export` writes to ONNX.

It shares the geometry with the torch kernel (:func:`~lftorch.translate.source_coordinates`, the frames'
affine maps) and nothing else, so either can change without the other. Per axis, the source position of
every destination (hogel, direction) is computed from the ``dz`` input in float64; the 4D resampling is a
row pass and a column pass, each a 2D interpolation over the (hogel, direction) plane of its axis, as in
DESIGN.md §2 (edge band clamped to the edge sample, rays without data 0, nearest rounding half up).

Two samplers, chosen at export:

- ``"grid"`` (the default, the fastest in onnxruntime): each pass is one ``GridSample`` over the axis's
  planes, its grid normalised in float64 and cast to float32 as the last step before sampling. The row
  pass reads only the rows each call's ``dz`` needs (ReduceMin/Max, Range, Gather), where the exported
  call needs less than the whole source. A runtime that computes the grid in bf16 (OpenVINO's CPU default
  on CPUs with bf16) moves samples by whole pixels: 2⁻⁸ of a 3000-sample axis is 12 samples.
- ``"gather"`` (robust to reduced precision): positions become **int64 line indices** (an integral-image
  row or column, ``hogel·A + direction``) and float32 blend weights before any data is touched; each pass
  is ``Gather`` + a ``MatMul`` over the taps (1 / 4 / 16 for nearest / bilinear / bicubic). No runtime
  precision setting can move a sample; reduced precision only rounds the blend. Rays without data read a
  zero line appended to the data, so they are exactly 0 whatever the data holds.

Both return 0 and mask 0 for every ray when ``dz`` is not finite (no position passes the band test).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from .frame import Frame
from .translate import source_coordinates

__all__ = ["TranslationGraph", "SAMPLERS", "AxisTaps", "axis_taps", "needs_row_window"]

SAMPLERS = ("grid", "gather")
# Index-space slack of the band test and of nearest's ties (as in the torch kernel): the float64 maps carry
# rounding of ~1e-13; a ray on the band's edge, or a tie computed as k.4999…, must not flicker.
_SLACK = 1e-9
_CUBIC_A = -0.75  # cubic convolution coefficient, as torch's grid_sample and ONNX's GridSample use
_NO_DATA = -2.0  # a grid position outside [-1, 1], where GridSample's zero padding reads exactly 0
_GRID_MODE = {"nearest": "nearest", "bilinear": "bilinear", "bicubic": "bicubic"}


def _positions(src: Frame, dst: Frame, axis: int, dz: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Source ``(i, j)`` (float64 ``(B, M, K)``) of one axis and whether each ray has data; positions of rays
    without data (NaN ones among them) are replaced by 0 so that no index formed from them is out of range."""
    i, j = source_coordinates(src, dst, axis, dz)
    n, a = src.hogels[axis], src.directions[axis]
    valid = (i >= -0.5 - _SLACK) & (i <= n - 0.5 + _SLACK) & (j >= -0.5 - _SLACK) & (j <= a - 0.5 + _SLACK)
    zero = torch.zeros_like(i)
    return torch.where(valid, i, zero).clamp(0, n - 1), torch.where(valid, j, zero).clamp(0, a - 1), valid


def _round_half_up(k: Tensor) -> Tensor:
    return torch.floor(k + (0.5 + _SLACK))


# ------------------------------------------------------------------------------------------ gather sampler


@dataclass
class AxisTaps:
    """Where the output lines of one axis read the source, ``L'`` = destination hogels × directions.

    Attributes:
        lines: ``(B, L', T)`` int64, the source line (``hogel·A + direction``) of each tap; -1 for rays
            without data (the zero line).
        weights: ``(B, L', T)`` float32 blend weights; ``None`` for nearest (one tap of weight 1).
        valid: ``(B, L')`` bool, whether the ray has data.
    """

    lines: Tensor
    weights: Tensor | None
    valid: Tensor


def _taps(k: Tensor, size: int, mode: str) -> tuple[list[Tensor], list[Tensor | None]]:
    """Tap indices (int64) and weights (float64) of one index dimension of ``size`` samples, ``k`` in range."""
    if mode == "nearest":
        return [_round_half_up(k).clamp(max=size - 1).long()], [None]
    base = torch.floor(k)
    if mode == "bilinear":
        base = base.clamp(max=max(size - 2, 0))  # k = size - 1: weight 1 on the last sample
        f, b = k - base, base.long()
        return [b, (b + 1).clamp(max=size - 1)], [1 - f, f]
    f, b = k - base, base.long()
    a = _CUBIC_A
    near = lambda x: ((a + 2) * x - (a + 3)) * x * x + 1  # noqa: E731 - |x| <= 1
    far = lambda x: ((a * x - 5 * a) * x + 8 * a) * x - 4 * a  # noqa: E731 - 1 < |x| < 2
    # Taps beyond the edge repeat the edge sample, as grid_sample's border padding does.
    return [(b + o).clamp(0, size - 1) for o in (-1, 0, 1, 2)], [far(f + 1), near(f), near(1 - f), far(2 - f)]


def axis_taps(src: Frame, dst: Frame, axis: int, dz: Tensor, mode: str) -> AxisTaps:
    """The gather sampler's taps of one axis (0 = x, columns; 1 = y, rows) for ``dz`` (float64 ``(B,)``)."""
    i, j, valid = _positions(src, dst, axis, dz)
    a = src.directions[axis]
    (tap_i, weight_i), (tap_j, weight_j) = _taps(i, src.hogels[axis], mode), _taps(j, a, mode)
    valid = valid.reshape(valid.shape[0], -1, 1)
    lines = torch.stack([h * a + d for h in tap_i for d in tap_j], dim=-1).reshape(*valid.shape[:2], -1)
    lines = torch.where(valid, lines, torch.full_like(lines, -1))
    weights = None
    if mode != "nearest":
        weights = torch.stack([u * v for u in weight_i for v in weight_j], dim=-1).reshape(lines.shape)
        weights = weights.to(torch.float32)
    return AxisTaps(lines, weights, valid[..., 0])


def _gather_pass(data: Tensor, taps: AxisTaps) -> Tensor:
    """``data (B, C, L, P)`` -> ``(B, C, L', P)``: each output line the blend of its taps' lines."""
    b, c, n, p = data.shape
    # One Gather over every (sample, channel, line) row: sample s, channel ch, line l is row (s·C + ch)·L + l,
    # and the zero row appended after them all serves every ray without data.
    rows = data.reshape(-1, p)
    rows = torch.cat([rows, torch.zeros_like(rows[:1])])
    count = torch.ones_like(taps.lines[:, :1, :1])
    sample = (count.cumsum(0) - 1) * (c * n)  # (B, 1, 1)
    channel = torch.arange(c, dtype=torch.int64).view(1, c, 1, 1) * n
    index = taps.lines.unsqueeze(1) + sample.unsqueeze(1) + channel  # (B, C, L', T)
    index = torch.where(taps.lines.unsqueeze(1) < 0, count.sum() * (c * n), index)
    got = rows.index_select(0, index.reshape(-1))
    if taps.weights is None:
        return got.reshape(b, c, -1, p)
    got = got.reshape(b, c, -1, taps.lines.shape[-1], p)  # (B, C, L', T, P)
    return torch.matmul(taps.weights[:, None, :, None, :], got).reshape(b, c, -1, p)


# ------------------------------------------------------------------------------------------- grid sampler


def _span(k: Tensor, valid: Tensor, size: int, margin: int) -> tuple[Tensor, Tensor]:
    """Bounds ``[lo, hi)`` (int64 0-dim) of the samples the valid positions ``k`` read (``[0, 1)`` if none)."""
    lo = torch.where(valid, k, torch.full_like(k, size)).amin().floor() - margin
    hi = torch.where(valid, k, torch.full_like(k, -1.0)).amax().ceil() + margin + 1
    lo = lo.clamp(0, size - 1)
    return lo.long(), torch.maximum(hi.clamp(1, size), lo + 1).long()


def _margin(mode: str) -> int:
    return 2 if mode == "bicubic" else 1


def needs_row_window(src: Frame, dst: Frame, dz: float, mode: str) -> bool:
    """Whether the rows Δz ``dz`` reads are fewer than the whole source (then the grid sampler crops rows)."""
    i, j, valid = _positions(src, dst, 1, torch.tensor([dz], dtype=torch.float64))
    spans = [_span(k, valid, size, _margin(mode)) for k, size in ((i, src.hogels[1]), (j, src.directions[1]))]
    return [(int(lo), int(hi)) for lo, hi in spans] != [(0, src.hogels[1]), (0, src.directions[1])]


def _grid(i: Tensor, j: Tensor, valid: Tensor, origin: tuple, size: tuple, mode: str) -> Tensor:
    """The float32 GridSample grid ``(B, M, K, 2)`` reading positions ``(i, j)`` of a ``size`` plane whose
    first sample is ``origin``, normalised in float64 (``align_corners=False``: sample k -> (k + 0.5)/n·2 - 1)."""
    if mode == "nearest":
        i, j = _round_half_up(i), _round_half_up(j)
    gi = (i - origin[0] + 0.5) * (2.0 / size[0]) - 1.0
    gj = (j - origin[1] + 0.5) * (2.0 / size[1]) - 1.0
    no_data = torch.full_like(gi, _NO_DATA)
    grid = torch.stack([torch.where(valid, gj, no_data), torch.where(valid, gi, no_data)], dim=-1)
    return grid.to(torch.float32)


def _grid_pass(planes: Tensor, grid: Tensor, valid: Tensor, mode: str) -> Tensor:
    """``planes (B, P, N, A)`` sampled at ``grid (B, M, K, 2)`` -> ``(B, P, M, K)``; 0 where not ``valid``."""
    if mode != "bicubic":
        return torch.nn.functional.grid_sample(planes, grid, mode=_GRID_MODE[mode], padding_mode="zeros",
                                               align_corners=False)
    # Cubic taps reach beyond the band; border padding repeats the edge there, so rays without data are
    # zeroed by selection (a product would turn an inf in the source into NaN).
    out = torch.nn.functional.grid_sample(planes, grid, mode="bicubic", padding_mode="border", align_corners=False)
    return torch.where(valid.unsqueeze(1), out, torch.zeros_like(out[:1, :1, :1, :1]))


# ---------------------------------------------------------------------------------------------- the module


class TranslationGraph(nn.Module):
    """:class:`~lftorch.FrameTranslation` in the export-only formulation (see the module's notes), for
    :func:`lftorch.export.export_onnx` to trace. It also runs in torch (the tests compare the two).

    Args:
        src, dst: the frames; Δz is the ``dz`` input.
        mode: ``"nearest"``, ``"bilinear"`` or ``"bicubic"``.
        return_mask: also return the validity mask.
        sampler: ``"grid"`` or ``"gather"`` (see the module's notes).
        crop_rows: the grid sampler reads only the rows each call needs (see :func:`needs_row_window`).

    Shape:
        - lf: ``(B, C, Ny·Ay, Nx·Ax)`` float32; dz: ``(B,)``.
        - out: ``(B, C, N'y·A'y, N'x·A'x)``; mask: ``(B, 1, N'y·A'y, N'x·A'x)``.
    """

    def __init__(self, src: Frame, dst: Frame, mode: str = "bilinear", return_mask: bool = False,
                 sampler: str = "grid", crop_rows: bool = False):
        super().__init__()
        if sampler not in SAMPLERS:
            raise ValueError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")
        self.src, self.dst, self.mode, self.return_mask = src, dst, mode, return_mask
        self.sampler, self.crop_rows = sampler, crop_rows

    def forward(self, lf: Tensor, dz: Tensor) -> Tensor | tuple[Tensor, Tensor]:
        dz = dz.to(torch.float64)
        if self.sampler == "gather":
            out, valid_x, valid_y = self._gather(lf, dz)
        else:
            out, valid_x, valid_y = self._grid(lf, dz)
        if not self.return_mask:
            return out
        batch = valid_x.shape[0]
        mask = valid_y.reshape(batch, 1, -1, 1) & valid_x.reshape(batch, 1, 1, -1)
        return out, mask.to(out.dtype)

    def _gather(self, lf: Tensor, dz: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Row pass, then the column pass on the transposed intermediate."""
        taps_x, taps_y = (axis_taps(self.src, self.dst, axis, dz, self.mode) for axis in (0, 1))
        out = _gather_pass(_gather_pass(lf, taps_y).transpose(2, 3), taps_x).transpose(2, 3)
        return out, taps_x.valid, taps_y.valid

    def _grid(self, lf: Tensor, dz: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Column pass over the (row hogel, row direction, channel) planes, then the row pass."""
        (nx, ny), (ax, ay) = self.src.hogels, self.src.directions
        (mx, my), (kx, ky) = self.dst.hogels, self.dst.directions
        b, c = lf.shape[:2]
        ix, jx, valid_x = _positions(self.src, self.dst, 0, dz)
        iy, jy, valid_y = _positions(self.src, self.dst, 1, dz)
        if self.crop_rows:
            (i0, i1), (j0, j1) = (_span(k, valid_y, size, _margin(self.mode)) for k, size in ((iy, ny), (jy, ay)))
            hogels, dirs = torch.arange(i0, i1), torch.arange(j0, j1)
            lf = lf.index_select(2, (hogels[:, None] * ay + dirs[None, :]).reshape(-1))
            rows, origin_y, size_y = (i1 - i0, j1 - j0), (i0, j0), ((i1 - i0).double(), (j1 - j0).double())
        else:
            rows, origin_y, size_y = (ny, ay), (0, 0), (ny, ay)
        grid_x = _grid(ix, jx, valid_x, (0, 0), (nx, ax), self.mode)
        grid_y = _grid(iy, jy, valid_y, origin_y, size_y, self.mode)
        planes = _grid_pass(lf.reshape(b, c * rows[0] * rows[1], nx, ax), grid_x, valid_x, self.mode)
        planes = planes.view(b, c, rows[0], rows[1], mx, kx).permute(0, 1, 4, 5, 2, 3)
        planes = _grid_pass(planes.reshape(b, c * mx * kx, rows[0], rows[1]), grid_y, valid_y, self.mode)
        out = planes.view(b, c, mx, kx, my, ky).permute(0, 1, 4, 5, 2, 3).reshape(b, c, my * ky, mx * kx)
        return out, valid_x, valid_y

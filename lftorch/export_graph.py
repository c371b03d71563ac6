"""The export-only formulation of frame translation: the computation :mod:`lftorch.export` writes to ONNX.

It shares the geometry with the torch kernel (:func:`~lftorch.translation.source_coordinates`, the frames'
affine maps) and nothing else, so either can change without the other. Per axis, the source position of
every destination (hogel, direction) is computed from the ``dz`` input in float64, as in DESIGN.md §2: the
edge band clamped to the edge sample, rays without data 0 (selected, never multiplied, so an ``inf`` in the
source stays out of them), nearest rounding half up.

- bilinear, bicubic: a column pass and a row pass, each one ``GridSample`` over the (hogel, direction)
  planes of its axis, its grid normalised in float64 and cast to float32 as the last step before sampling.
  The row pass reads only the rows each call's ``dz`` needs (ReduceMin/Max, Range, Gather), where the
  exported call needs less than the whole source.
- nearest: the rounded positions become int64 line indices (an integral-image row or column,
  ``hogel·A + direction``); a ``Gather`` of the rows, then a ``Gather`` of the columns — exact copies,
  and in onnxruntime 1.3–1.8× faster than nearest ``GridSample`` with its transposes (side by side).

A non-finite ``dz`` puts no position in the band: every ray comes out 0 with mask 0.

Precision: a runtime that computes the graph's float arithmetic in bf16 (OpenVINO's CPU default where the
CPU has bf16) moves samples by whole pixels — bf16 holds 8 significant bits, so a position of 100 is rounded
by up to 0.25 and a normalised coordinate on an axis of 3000 samples by 6. No formulation escapes this, the
graph's ``Gather`` + blend alternative neither (measured: its positions are float arithmetic on ``dz`` too);
ask for float32 (:func:`lftorch.export.compile_openvino`). A runtime without float64 (OpenVINO computes it in
float32) rounds positions by a few float32 ulp; the band test and nearest's ties take a slack of that size
so that they do not flicker there.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from .frame import Frame
from .kernels.taps import in_band, round_half_up
from .translation import source_coordinates

__all__ = ["TranslationGraph", "needs_row_window"]

# Index-space slack of the band test and of nearest's ties, in units of float32's ε times the axis's largest
# index: a ray on the band's edge, or a tie (k.5, common: a half-sample shift, an odd count of directions
# onto an even one) must not flicker in a runtime that computes the graph's float64 in float32, as OpenVINO's
# CPU plugin does. The float32 chain's position error measures 1.05 such units on the demo frames, Table 5.1
# and the training batch (Δz from -1.5 to 1.5); torch's float64 positions carry ~1e-13.
_SLACK_ULPS = 4
_NO_DATA = -2.0  # a grid position outside [-1, 1], where GridSample's zero padding reads exactly 0


def _slack(src: Frame, axis: int) -> float:
    return _SLACK_ULPS * float(torch.finfo(torch.float32).eps) * max(src.hogels[axis], src.directions[axis])


def _positions(src: Frame, dst: Frame, axis: int, dz: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Source ``(i, j)`` (float64 ``(B, M, K)``) of one axis, clamped into the source, and whether each ray has
    data; positions of rays without data (NaN ones among them) are replaced by 0."""
    i, j = source_coordinates(src, dst, axis, dz)
    n, a, slack = src.hogels[axis], src.directions[axis], _slack(src, axis)
    valid = in_band(i, j, n, a, slack)
    zero = torch.zeros_like(i)
    i, j = (torch.where(valid, k, zero).clamp(0, size - 1) for k, size in ((i, n), (j, a)))
    return i, j, valid


def _span(k: Tensor, valid: Tensor, size: int, margin: int) -> tuple[Tensor, Tensor]:
    """Bounds ``[lo, hi)`` (int64 0-dim) of the samples the valid positions ``k`` read (``[0, 1)`` if none)."""
    lo = torch.where(valid, k, torch.full_like(k, size)).amin().floor().long() - margin
    hi = torch.where(valid, k, torch.full_like(k, -1.0)).amax().ceil().long() + margin + 1
    lo = lo.clamp(0, size - 1)
    return lo, torch.maximum(hi.clamp(1, size), lo + 1)


def _margin(mode: str) -> int:
    return 2 if mode == "bicubic" else 1


def needs_row_window(src: Frame, dst: Frame, dz: float, mode: str) -> bool:
    """Whether the rows Δz ``dz`` reads are fewer than the whole source (then the graph crops rows)."""
    i, j, valid = _positions(src, dst, 1, torch.tensor([dz], dtype=torch.float64))
    spans = [_span(k, valid, size, _margin(mode)) for k, size in ((i, src.hogels[1]), (j, src.directions[1]))]
    return [(int(lo), int(hi)) for lo, hi in spans] != [(0, src.hogels[1]), (0, src.directions[1])]


def _grid(i: Tensor, j: Tensor, valid: Tensor, origin: tuple, size: tuple) -> Tensor:
    """The float32 GridSample grid ``(B, M, K, 2)`` reading positions ``(i, j)`` of a ``size`` plane whose
    first sample is ``origin``, normalised in float64 (``align_corners=False``: sample k -> (k + 0.5)/n·2 - 1)."""
    gi = (i - origin[0] + 0.5) * (2.0 / size[0]) - 1.0
    gj = (j - origin[1] + 0.5) * (2.0 / size[1]) - 1.0
    no_data = torch.full_like(gi, _NO_DATA)
    grid = torch.stack([torch.where(valid, gj, no_data), torch.where(valid, gi, no_data)], dim=-1)
    return grid.to(torch.float32)


def _grid_pass(planes: Tensor, grid: Tensor, valid: Tensor, mode: str) -> Tensor:
    """``planes (B, P, N, A)`` sampled at ``grid (B, M, K, 2)`` -> ``(B, P, M, K)``; 0 where not ``valid``."""
    if mode == "bilinear":
        return torch.nn.functional.grid_sample(planes, grid, mode=mode, padding_mode="zeros", align_corners=False)
    # Cubic taps reach beyond the band; border padding repeats the edge there, so rays without data are
    # zeroed by selection (a product would turn an inf in the source into NaN).
    out = torch.nn.functional.grid_sample(planes, grid, mode="bicubic", padding_mode="border", align_corners=False)
    return torch.where(valid.unsqueeze(1), out, torch.zeros_like(out[:1, :1, :1, :1]))


class TranslationGraph(nn.Module):
    """:class:`~lftorch.FrameTranslation` in the export-only formulation (see the module's notes), for
    :func:`lftorch.export.export_onnx` to trace. It also runs in torch (the tests compare the two).

    Args:
        src, dst: the frames; Δz is the ``dz`` input.
        mode: ``"nearest"``, ``"bilinear"`` or ``"bicubic"``.
        return_mask: also return the validity mask.
        crop_rows: read only the rows each call needs (see :func:`needs_row_window`).

    Shape:
        - lf: ``(B, C, Ny·Ay, Nx·Ax)`` float32; dz: ``(B,)``.
        - out: ``(B, C, N'y·A'y, N'x·A'x)``; mask: ``(B, 1, N'y·A'y, N'x·A'x)``.
    """

    def __init__(self, src: Frame, dst: Frame, mode: str = "bilinear", return_mask: bool = False,
                 crop_rows: bool = False):
        super().__init__()
        self.src, self.dst, self.mode, self.return_mask, self.crop_rows = src, dst, mode, return_mask, crop_rows

    def forward(self, lf: Tensor, dz: Tensor) -> Tensor | tuple[Tensor, Tensor]:
        dz = dz.to(torch.float64)
        out, valid_x, valid_y = (self._gather if self.mode == "nearest" else self._grid_sample)(lf, dz)
        if not self.return_mask:
            return out
        b = out.shape[0]
        mask = valid_y.reshape(b, 1, -1, 1) & valid_x.reshape(b, 1, 1, -1)
        return out, mask.to(out.dtype)

    def _gather(self, lf: Tensor, dz: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Nearest: the rows each output row reads, then the columns each output column reads, by index."""
        b, c, h, w = lf.shape
        (cols, valid_x), (rows, valid_y) = (self._lines(axis, dz) for axis in (0, 1))
        # One Gather over every (sample, channel, row): sample s, channel ch, row r is row (s·C + ch)·H + r.
        sample = (torch.ones_like(rows[:, :1]).cumsum(0) - 1) * (c * h)  # (B, 1)
        rows = rows[:, None, :] + sample[:, None, :] + torch.arange(c).view(1, c, 1) * h  # (B, C, H')
        out = lf.reshape(-1, w).index_select(0, rows.reshape(-1)).reshape(b, c, -1, w)
        # The columns as one Gather over the flattened rows (GatherElements would do, but onnx's reference
        # evaluator implements it with numpy.choose, which takes at most 64 columns).
        starts = (torch.ones_like(rows).reshape(-1).cumsum(0) - 1).reshape(*rows.shape, 1) * w  # (B, C, H', 1)
        index = (starts + cols[:, None, None, :]).reshape(-1)  # (B·C·H'·W'): row start + column
        out = out.reshape(-1).index_select(0, index).reshape(b, c, -1, cols.shape[1])
        mask = valid_y[:, None, :, None] & valid_x[:, None, None, :]
        return torch.where(mask, out, torch.zeros_like(out[:1, :1, :1, :1])), valid_x, valid_y

    def _lines(self, axis: int, dz: Tensor) -> tuple[Tensor, Tensor]:
        """Nearest's source line (int64 ``(B, M·K)``) of each destination line of ``axis``, and its validity."""
        i, j, valid = _positions(self.src, self.dst, axis, dz)
        slack = _slack(self.src, axis)
        lines = round_half_up(i, slack) * self.src.directions[axis] + round_half_up(j, slack)
        return lines.long().reshape(i.shape[0], -1), valid.reshape(i.shape[0], -1)

    def _grid_sample(self, lf: Tensor, dz: Tensor) -> tuple[Tensor, Tensor, Tensor]:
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
        grid_x = _grid(ix, jx, valid_x, (0, 0), (nx, ax))
        grid_y = _grid(iy, jy, valid_y, origin_y, size_y)
        lines = rows[0] * rows[1]
        planes = _grid_pass(lf.reshape(b, c * lines, nx, ax), grid_x, valid_x, self.mode)  # (b, c·R, Mx, Kx)
        # Swap (row line, output column) as a 3D transpose (a rank-6 permute of the same data is slower in
        # onnxruntime).
        planes = planes.reshape(b * c, lines, mx * kx).transpose(1, 2).reshape(b, c * mx * kx, rows[0], rows[1])
        planes = _grid_pass(planes, grid_y, valid_y, self.mode)  # (b, c·Mx·Kx, My, Ky)
        out = planes.reshape(b * c, mx * kx, my * ky).transpose(1, 2).reshape(b, c, my * ky, mx * kx)
        return out, valid_x, valid_y

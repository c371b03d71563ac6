"""The export-only formulation of frame translation: the computation :mod:`lftorch.export` writes to ONNX.

It shares the geometry with the torch kernel (:func:`~lftorch.translation.source_coordinates`, the frames'
affine maps) and nothing else, so either can change without the other. Per axis, the source position of
every destination (hogel, direction) is computed from the ``dz`` input in float64, as in DESIGN.md §2: the
edge band clamped to the edge sample, rays without data 0 (selected, never multiplied, so an ``inf`` in the
source stays out of them), nearest rounding half up. Each position is an exact integer (a constant) plus a
small float64 part computed from ``dz`` (:class:`_AxisMap`), so that a runtime without float64 rounds it by
float32's ε times its fraction, not times the index.

Two formulations of bilinear and bicubic (:data:`FORMULATIONS`; nearest always gathers):

- ``"gather"``: per axis, the int64 source lines of every tap (an integral-image row or column,
  ``hogel·A + direction``: 1, 4 or 16 per destination line) and their weights, computed in the graph from the
  positions' fractions; the rows of all taps in one ``Gather``, summed by weight, then the columns. Nearest's
  one tap is an exact copy (in onnxruntime 1.3–1.8× faster than nearest ``GridSample`` with its transposes).
  Weights from small numbers: it agrees with torch to 2e-6 or better in every runtime that computes in float32
  or better (4e-7 with float64), and the ONNX reference evaluator runs it as vectorised numpy (seconds, where
  its per-pixel ``GridSample`` takes half an hour to hours on the demo frames).
- ``"grid_sample"``: a column pass and a row pass, each one ``GridSample`` over the (hogel, direction) planes
  of its axis, its grid normalised in float64 and cast to float32 as the last step before sampling; the row
  pass reads only the rows each call's ``dz`` needs (ReduceMin/Max, Range, Gather), where the exported call
  needs less than the whole source. ``GridSample`` unnormalises the float32 grid in float32, so it agrees
  with torch to ~``n·ε₃₂`` on an axis of ``n`` samples (6e-6 bilinear, 9e-6 bicubic on the demo frames).

A non-finite ``dz`` puts no position in the band: every ray comes out 0 with mask 0.

Precision: a runtime that computes the graph's float arithmetic in bf16 (OpenVINO's CPU default where the
CPU has bf16) moves samples: bf16 holds 8 significant bits, so a fraction, a weight or a normalised coordinate
is off by up to 2⁻⁹ of its size; ask for float32 (:func:`lftorch.export.compile_openvino`). A runtime without
float64 (OpenVINO computes it in float32) rounds the positions' parts in float32; the band test and nearest's
ties take a slack (:func:`_slack`) so that they do not flicker there.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from .frame import Frame
from .kernels.taps import in_band, round_half_up
from .translation import source_coordinates

__all__ = ["TranslationGraph", "needs_row_window", "FORMULATIONS"]

# Index-space slack of the band test and of nearest's ties, in units of float32's ε times the axis's largest
# index: a ray on the band's edge, or a tie (k.5, common: a half-sample shift, an odd count of directions
# onto an even one) must not flicker in a runtime that computes the graph's float64 in float32, as OpenVINO's
# CPU plugin does. There the band test's position (whole + part) is rounded once, by at most 0.5 such units,
# and a tie's part by float32's ε of a small number; torch's float64 positions carry ~1e-13.
_SLACK_ULPS = 4
_NO_DATA = -2.0  # a grid position outside [-1, 1], where GridSample's zero padding reads exactly 0


def _slack(src: Frame, axis: int) -> float:
    return _SLACK_ULPS * float(torch.finfo(torch.float32).eps) * max(src.hogels[axis], src.directions[axis])


@dataclass(frozen=True)
class _AxisMap:
    """One axis's source positions as functions of Δz, split so that a float32 runtime keeps them exact.

    Position (hogel ``i``, direction ``j``) of destination ray ``(m, k)``:
    ``whole + (frac + Σₜ basisₜ(Δz)·slopeₜ)``, with ``whole`` an integer, ``frac`` in ``[0, 1)`` and the sum the
    change from the traced Δz₀ — all small numbers but the integer, so that a runtime computing the graph's
    float64 in float32 (OpenVINO's CPU plugin) rounds a position by float32's ε times its *fraction*, not times
    the index (1e-7 against 1e-5 on an axis of 100). The basis is ``Δz - Δz₀``, and where the destination's
    slopes change with its ``z`` (a convergent axis: ``c(z) = M_dst(z)[1, 0]``) also ``c - c₀`` and
    ``Δz·c - Δz₀·c₀``: per axis the position is
    ``M_src⁻¹·(x, t) - Δz·M_src⁻¹[:, 0]·t`` with ``x`` fixed and ``t`` affine in ``c``. :meth:`fit` takes the
    slopes from :func:`~lftorch.translation.source_coordinates` at a few Δz (least squares, float64) and checks
    the fit.
    """

    dst: Frame
    axis: int
    src_z: float
    c0: float | None  # the destination's c at Δz₀ where it changes with z (a convergent axis), else None
    whole: Tensor  # (2, M, K) float64 integers: (i, j) rounded down, at Δz₀
    frac: Tensor  # (2, M, K) float64 in [0, 1)
    slopes: Tensor  # (T, 2, M, K) float64

    @classmethod
    def fit(cls, src: Frame, dst: Frame, axis: int) -> "_AxisMap":
        positions = lambda dz: torch.stack(source_coordinates(src, dst, axis, dz), 1)  # noqa: E731  (B, 2, M, K)
        dz0 = dst.z - src.z
        c0 = float(_slope_gradient(dst, axis, torch.tensor(dst.z, dtype=torch.float64)))
        # Δz around Δz₀, at most a quarter of the way to the destination's convergence plane (-a/c from it)
        scale = 1.0 if c0 == 0 else min(1.0, 0.25 * abs(float(dst.affine(axis)[0, 0]) / c0))
        dz = dz0 + scale * torch.tensor([-1.0, -0.5, 0.5, 0.75, 1.0], dtype=torch.float64)
        convergent = bool((_slope_gradient(dst, axis, src.z + dz) != c0).any())
        base = positions(torch.tensor([dz0], dtype=torch.float64))[0]
        whole = base.floor()
        terms = _basis(dst, axis, src.z, c0 if convergent else None, dz)
        change = positions(dz) - base
        slopes = torch.linalg.lstsq(terms, change.reshape(len(dz), -1)).solution.reshape(-1, *base.shape)
        fitted = cls(dst, axis, src.z, c0 if convergent else None, whole, base - whole, slopes)
        residual = float((fitted.part(dz) - fitted.frac - change).abs().max())
        if not residual <= 1e-9 * (1 + float(base.abs().max())):  # a frame whose map left that form
            raise ValueError(f"axis {axis} of {src.name!r} -> {dst.name!r}: source positions are not in the span of "
                             f"(1, Δz, c, Δz·c) (residual {residual:.3g}); the export cannot split them")
        return fitted

    def part(self, dz: Tensor) -> Tensor:
        """``(B, 2, M, K)`` float64: position - :attr:`whole` at Δz ``(B,)``."""
        terms = _basis(self.dst, self.axis, self.src_z, self.c0, dz)
        return self.frac + sum(terms[:, t, None, None, None] * self.slopes[t] for t in range(len(self.slopes)))


def _slope_gradient(dst: Frame, axis: int, z: Tensor) -> Tensor:
    """``c`` (slope per hogel) of ``dst``'s ``axis`` placed at ``z`` (float64, any shape)."""
    return dst.affine(axis, z)[..., 1, 0]


def _basis(dst: Frame, axis: int, src_z: float, c0: float | None, dz: Tensor) -> Tensor:
    """``(B, T)`` float64: :class:`_AxisMap`'s basis terms at Δz ``(B,)``; ``c0`` None: ``Δz - Δz₀`` only."""
    dz0 = dst.z - src_z
    terms = [dz - dz0]
    if c0 is not None:
        c = _slope_gradient(dst, axis, src_z + dz)
        terms += [c - c0, dz * c - dz0 * c0]
    return torch.stack(terms, 1)


def _positions(src: Frame, axis_map: _AxisMap, dz: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Source ``(i, j)`` of one axis at Δz ``(B,)`` as ``whole (2, M, K)`` + ``part (B, 2, M, K)`` (float64, see
    :class:`_AxisMap`), clamped into the source, and whether each ray has data ``(B, M, K)``; rays without data
    (NaN ones among them) read position 0. The clamp bounds of ``part`` are integers, exact in float32 too."""
    axis = axis_map.axis
    whole, part = axis_map.whole, axis_map.part(dz)
    n, a = src.hogels[axis], src.directions[axis]
    sizes = torch.tensor([n, a], dtype=torch.float64).view(2, 1, 1)
    position = whole + part
    valid = in_band(position[:, 0], position[:, 1], n, a, _slack(src, axis))
    part = torch.where(valid[:, None], part, -whole)
    return whole, torch.minimum(torch.maximum(part, -whole), sizes - 1 - whole), valid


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
    whole, part, valid = _positions(src, _AxisMap.fit(src, dst, 1), torch.tensor([dz], dtype=torch.float64))
    position = whole + part
    sizes = (src.hogels[1], src.directions[1])
    spans = [_span(position[:, k], valid, size, _margin(mode)) for k, size in enumerate(sizes)]
    return [(int(lo), int(hi)) for lo, hi in spans] != [(0, size) for size in sizes]


def _grid(whole: Tensor, part: Tensor, valid: Tensor, origin: Tensor, size: Tensor) -> Tensor:
    """The float32 GridSample grid ``(B, M, K, 2)`` reading positions ``whole + part`` (``(2, M, K)``,
    ``(B, 2, M, K)``, see :func:`_positions`) of a ``size`` plane whose first sample is ``origin`` (both ``(2,)``
    float64), normalised (``align_corners=False``: sample k -> (k + 0.5)/n·2 - 1) in float64 and cast as the last
    step. ``whole - origin`` is an exact integer, so a float32 runtime rounds the position once, to float32 of
    the window's index, as torch's cast of the float64 grid does."""
    origin, size = origin.view(2, 1, 1), size.view(2, 1, 1)
    grid = ((whole - origin) + (part + 0.5)) * (2.0 / size) - 1.0  # (B, 2, M, K): (i, j)
    grid = torch.where(valid[:, None], grid, torch.full_like(grid[:1, :1, :1, :1], _NO_DATA))
    return grid.flip(1).permute(0, 2, 3, 1).to(torch.float32)  # GridSample's (x, y) is (direction, hogel)


def _grid_pass(planes: Tensor, grid: Tensor, valid: Tensor, mode: str) -> Tensor:
    """``planes (B, P, N, A)`` sampled at ``grid (B, M, K, 2)`` -> ``(B, P, M, K)``; 0 where not ``valid``."""
    if mode == "bilinear":
        return torch.nn.functional.grid_sample(planes, grid, mode=mode, padding_mode="zeros", align_corners=False)
    # Cubic taps reach beyond the band; border padding repeats the edge there, so rays without data are
    # zeroed by selection (a product would turn an inf in the source into NaN).
    out = torch.nn.functional.grid_sample(planes, grid, mode="bicubic", padding_mode="border", align_corners=False)
    return torch.where(valid.unsqueeze(1), out, torch.zeros_like(out[:1, :1, :1, :1]))


_KEYS = -0.75  # Keys' cubic convolution parameter, as torch's bicubic


def _weights_1d(frac: Tensor, mode: str) -> tuple[tuple[int, ...], Tensor]:
    """Tap offsets from ``floor(k)`` and their weights ``(..., taps)`` for fractions ``frac`` of positions ``k``."""
    if mode == "bilinear":
        return (0, 1), torch.stack([1 - frac, frac], -1)
    near = lambda t: ((_KEYS + 2) * t - (_KEYS + 3)) * t * t + 1  # noqa: E731  |t| <= 1
    far = lambda t: ((_KEYS * t - 5 * _KEYS) * t + 8 * _KEYS) * t - 4 * _KEYS  # noqa: E731  1 < |t| < 2
    return (-1, 0, 1, 2), torch.stack([far(frac + 1), near(frac), near(1 - frac), far(2 - frac)], -1)


def _axis_taps(whole: Tensor, part: Tensor, sizes: tuple[int, int], mode: str) -> tuple[Tensor, Tensor]:
    """The source lines (int64) and weights (float32), both ``(B, M·K, T)``, that interpolate the clamped positions
    ``whole + part`` of one axis (see :func:`_positions`); ``T`` is 4 or 16. The fraction is ``part`` less its
    floor — a small number, so a float32 runtime gets the weights to float32's ε; the clamped edge repeats."""
    floor = part.floor()
    offsets, weights = _weights_1d(part - floor, mode)  # (B, 2, M, K, t)
    top = torch.tensor(sizes, dtype=torch.float64).view(2, 1, 1, 1) - 1
    index = torch.minimum(torch.maximum((whole + floor)[..., None] + torch.tensor(offsets, dtype=torch.float64),
                                        torch.zeros_like(top)), top).long()
    b, t = part.shape[0], len(offsets)
    lines = (index[:, 0, ..., :, None] * sizes[1] + index[:, 1, ..., None, :]).reshape(b, -1, t * t)
    weights = (weights[:, 0, ..., :, None] * weights[:, 1, ..., None, :]).reshape(b, -1, t * t)
    return lines, weights.to(torch.float32)


def _sample_index(like: Tensor) -> Tensor:
    """``(B, 1)`` int64 ``0..B-1`` for a ``(B, …)`` tensor, as graph arithmetic (a traced ``arange`` would fix B)."""
    return torch.ones_like(like.reshape(like.shape[0], -1)[:, :1], dtype=torch.long).cumsum(0) - 1


def _gather_lines(lines2d: Tensor, lines: Tensor, weights: Tensor | None) -> Tensor:
    """Rows of ``lines2d (B, L, D)`` for each sample:
    ``(B, Q, D)`` = Σₜ ``weights[b, q, t]·lines2d[b, lines[b, q, t]]`` (``lines (B, Q, T)``; ``weights`` None:
    one tap, copied). One ``Gather`` of all taps over the flattened rows (sample b's row l is row ``b·L + l``),
    then ``Mul`` and ``ReduceSum`` over the taps, through a ``(B, Q, T, D)`` temporary (bicubic on the demo
    frames: 0.43 GB). Not a batched ``MatMul`` ``(1, T) @ (T, D)``, though onnxruntime runs that 1.5–1.8× faster
    (bicubic, demo frames and training batch): OpenVINO's CPU defaults run MatMul in bf16 (measured: 0.05 off),
    elementwise ops and reductions in float32."""
    b, count, width = lines2d.shape
    flat, start = lines2d.reshape(-1, width), _sample_index(lines) * count
    q, t = lines.shape[1:]
    taps = flat.index_select(0, (lines + start[:, :, None]).reshape(-1)).reshape(b, q, t, width)
    if weights is None:
        return taps.reshape(b, q, width)
    return (weights.unsqueeze(3) * taps).sum(2)


FORMULATIONS = ("grid_sample", "gather")


class TranslationGraph(nn.Module):
    """:class:`~lftorch.FrameTranslation` in the export-only formulation (see the module's notes), for
    :func:`lftorch.export.export_onnx` to trace. It also runs in torch (the tests compare the two).

    Args:
        src, dst: the frames; Δz is the ``dz`` input.
        mode: ``"nearest"``, ``"bilinear"`` or ``"bicubic"``.
        return_mask: also return the validity mask.
        crop_rows: read only the rows each call needs (see :func:`needs_row_window`; ``grid_sample`` only: the
            ``gather`` formulation reads only its rows anyway).
        formulation: how bilinear and bicubic sample, of :data:`FORMULATIONS` (nearest always gathers).

    Shape:
        - lf: ``(B, C, Ny·Ay, Nx·Ax)`` float32; dz: ``(B,)``.
        - out: ``(B, C, N'y·A'y, N'x·A'x)``; mask: ``(B, 1, N'y·A'y, N'x·A'x)``.
    """

    def __init__(self, src: Frame, dst: Frame, mode: str = "bilinear", return_mask: bool = False,
                 crop_rows: bool = False, formulation: str = "grid_sample"):
        super().__init__()
        if formulation not in FORMULATIONS:
            raise ValueError(f"formulation must be one of {FORMULATIONS}, got {formulation!r}")
        self.src, self.dst, self.mode, self.return_mask, self.crop_rows = src, dst, mode, return_mask, crop_rows
        self.formulation = "gather" if mode == "nearest" else formulation
        self.maps = [_AxisMap.fit(src, dst, axis) for axis in (0, 1)]  # constants of the graph

    def forward(self, lf: Tensor, dz: Tensor) -> Tensor | tuple[Tensor, Tensor]:
        dz = dz.to(torch.float64)
        out, valid_x, valid_y = (self._gather if self.formulation == "gather" else self._grid_sample)(lf, dz)
        if not self.return_mask:
            return out
        b = out.shape[0]
        mask = valid_y.reshape(b, 1, -1, 1) & valid_x.reshape(b, 1, 1, -1)
        return out, mask.to(out.dtype)

    def _gather(self, lf: Tensor, dz: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """The rows each output row reads, weighted, then the columns each output column reads (nearest: one
        tap, an exact copy; in onnxruntime 1.3–1.8× faster than nearest ``GridSample`` with its transposes)."""
        b, c, h, w = lf.shape
        (cols, weights_x, valid_x), (rows, weights_y, valid_y) = (self._taps(axis, dz) for axis in (0, 1))
        # rows: every (channel, row) of a sample is one line of the sample's (C·H, W)
        channel_rows = (rows[:, None] + (torch.arange(c) * h).view(1, c, 1, 1)).reshape(b, -1, rows.shape[2])
        weights_y = None if weights_y is None else weights_y.repeat(1, c, 1)
        out = _gather_lines(lf.reshape(b, c * h, w), channel_rows, weights_y)  # (B, C·H', W)
        # columns: as lines of the transposed (W, C·H')
        out = _gather_lines(out.transpose(1, 2), cols, weights_x).transpose(1, 2)  # (B, C·H', W')
        out = out.reshape(b, c, -1, cols.shape[1])
        mask = valid_y.reshape(b, 1, -1, 1) & valid_x.reshape(b, 1, 1, -1)
        return torch.where(mask, out, torch.zeros_like(out[:1, :1, :1, :1])), valid_x, valid_y

    def _taps(self, axis: int, dz: Tensor) -> tuple[Tensor, Tensor | None, Tensor]:
        """Source lines ``(B, M·K, T)`` and weights (None for nearest's one tap) of ``axis``, and its validity."""
        whole, part, valid = _positions(self.src, self.maps[axis], dz)
        sizes = (self.src.hogels[axis], self.src.directions[axis])
        if self.mode != "nearest":
            return (*_axis_taps(whole, part, sizes, self.mode), valid)
        index = whole + round_half_up(part, _slack(self.src, axis))  # (B, 2, M, K), exact integers
        lines = (index[:, 0] * sizes[1] + index[:, 1]).long().reshape(part.shape[0], -1, 1)
        return lines, None, valid

    def _grid_sample(self, lf: Tensor, dz: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Column pass over the (row hogel, row direction, channel) planes, then the row pass."""
        (nx, ny), (ax, ay) = self.src.hogels, self.src.directions
        (mx, my), (kx, ky) = self.dst.hogels, self.dst.directions
        b, c = lf.shape[:2]
        whole_x, part_x, valid_x = _positions(self.src, self.maps[0], dz)
        whole_y, part_y, valid_y = _positions(self.src, self.maps[1], dz)
        if self.crop_rows:
            position = whole_y + part_y
            (i0, i1), (j0, j1) = (_span(position[:, k], valid_y, size, _margin(self.mode))
                                  for k, size in enumerate((ny, ay)))
            hogels, dirs = torch.arange(i0, i1), torch.arange(j0, j1)
            lf = lf.index_select(2, (hogels[:, None] * ay + dirs[None, :]).reshape(-1))
            rows = (i1 - i0, j1 - j0)
            origin_y, size_y = torch.stack([i0, j0]).double(), torch.stack(rows).double()
        else:
            rows = (ny, ay)
            origin_y, size_y = torch.zeros(2, dtype=torch.float64), torch.tensor(rows, dtype=torch.float64)
        grid_x = _grid(whole_x, part_x, valid_x, torch.zeros(2, dtype=torch.float64),
                       torch.tensor((nx, ax), dtype=torch.float64))
        grid_y = _grid(whole_y, part_y, valid_y, origin_y, size_y)
        lines = rows[0] * rows[1]
        planes = _grid_pass(lf.reshape(b, c * lines, nx, ax), grid_x, valid_x, self.mode)  # (b, c·R, Mx, Kx)
        # Swap (row line, output column) as a 3D transpose (a rank-6 permute of the same data is slower in
        # onnxruntime).
        planes = planes.reshape(b * c, lines, mx * kx).transpose(1, 2).reshape(b, c * mx * kx, rows[0], rows[1])
        planes = _grid_pass(planes, grid_y, valid_y, self.mode)  # (b, c·Mx·Kx, My, Ky)
        out = planes.reshape(b * c, mx * kx, my * ky).transpose(1, 2).reshape(b, c, my * ky, mx * kx)
        return out, valid_x, valid_y

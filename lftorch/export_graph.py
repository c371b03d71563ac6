"""The export-only formulation of frame translation: the computation :mod:`lftorch.export` writes to ONNX.

It shares the geometry with the torch kernel (:func:`~lftorch.translation.source_coordinates`, the frames'
affine maps) and nothing else, so either can change without the other. Per axis, the source position of
every destination (hogel, direction) is computed from the ``dz`` input in float64, as the README's geometry says: the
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
  of its axis, its grid normalised in float64 and cast to float32 as the last step before sampling; given a
  ``dz_range``, the column pass reads only the source rows that range needs (:func:`row_window`, a ``Gather``
  by a constant index), and a sample whose Δz is outside it comes out NaN. ``GridSample`` unnormalises the
  float32 grid in float32, so it agrees with torch to ~``n·ε₃₂`` on an axis of ``n`` samples (6e-6 bilinear,
  9e-6 bicubic on the demo frames with the window; 1.3e-5 bilinear over every row in OpenVINO).

Every shape is fixed when the graph is built but the batch (engines such as tract need them at load time):
nothing is sized from ``lf``'s or ``dz``'s values. The first step (``dz_per_sample``) ties ``dz``'s count to
``lf``'s batch. The nodes are named after :data:`STEPS` (``/row_taps/Gather``), each a submodule.

A non-finite ``dz`` puts no position in the band: every ray comes out 0 with mask 0.

Precision: a runtime that computes the graph's float arithmetic in bf16 (OpenVINO's CPU default where the
CPU has bf16) moves samples: bf16 holds 8 significant bits, so a fraction, a weight or a normalised coordinate
is off by up to 2⁻⁹ of its size; ask for float32 (:func:`lftorch.export.compile_openvino`). A runtime without
float64 (OpenVINO computes it in float32) rounds the positions' parts in float32; the band test and nearest's
ties take a slack (:func:`_slack`) so that they do not flicker there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn

from .frame import Frame
from .kernels.taps import in_band, keys_far, keys_near, round_half_up, tap_offsets
from .translation import source_coordinates

__all__ = ["TranslationGraph", "row_window", "FORMULATIONS", "STEPS"]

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


def _span(k: Tensor, valid: Tensor, size: int, margin: int) -> tuple[int, int]:
    """Bounds ``[lo, hi)`` of the samples the valid positions ``k`` read, ``margin`` either side (``[0, 1)`` if
    none)."""
    if not bool(valid.any()):
        return 0, 1
    k = k[valid]
    lo = max(0, min(size - 1, math.floor(float(k.min())) - margin))
    return lo, max(lo + 1, min(size, math.ceil(float(k.max())) + margin + 1))


def _margin(mode: str) -> int:
    return 2 if mode == "bicubic" else 1


# Δz at which row_window evaluates the positions over a range (with both ends): a parallel axis's positions are
# affine in Δz, so its ends bound it; a convergent axis's are smooth and monotone between such samples, and
# the window's margin of a sample covers what lies between them.
_RANGE_SAMPLES = 257


def row_window(src: Frame, dst: Frame, dz_range: tuple[float, float], mode: str) -> tuple[tuple[int, int], ...] | None:
    """The source rows every Δz in ``dz_range`` reads, as ``((hogel lo, hi), (direction lo, hi))`` (half-open);
    None where that is every row (the graph then reads them all)."""
    lo, hi = dz_range
    dz = torch.linspace(lo, hi, _RANGE_SAMPLES if hi > lo else 1, dtype=torch.float64)
    whole, part, valid = _positions(src, _AxisMap.fit(src, dst, 1), dz)
    position = whole + part
    sizes = (src.hogels[1], src.directions[1])
    spans = tuple(_span(position[:, k], valid, size, _margin(mode)) for k, size in enumerate(sizes))
    return None if spans == tuple((0, size) for size in sizes) else spans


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


def _weights_1d(frac: Tensor, mode: str) -> tuple[tuple[int, ...], Tensor]:
    """Tap offsets from ``floor(k)`` and their weights ``(..., taps)`` for fractions ``frac`` of positions ``k``."""
    if mode == "bilinear":
        return tap_offsets(mode), torch.stack([1 - frac, frac], -1)
    # the taps at floor - 1 … floor + 2 lie at distances frac + 1, frac, 1 - frac, 2 - frac: far, near, near, far
    return tap_offsets(mode), torch.stack([keys_far(frac + 1), keys_near(frac), keys_near(1 - frac),
                                           keys_far(2 - frac)], -1)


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
    # float16 lines are weighted and summed in float32 (the weights' type): summed in float16, bicubic's 16 taps
    # drift 4e-3 in tract
    return (weights.unsqueeze(3) * taps.to(weights.dtype)).sum(2).to(lines2d.dtype)


FORMULATIONS = ("grid_sample", "gather")

# The graph's steps, in order, each a submodule of TranslationGraph: the exported nodes are named after them
# (``/row_taps/Gather``), so a reader of the graph (Netron, onnx.helper.printable_graph) sees where each is.
STEPS = ("dz_per_sample", "positions_x", "positions_y", "column_taps", "row_taps", "row_window", "grid_x", "grid_y",
         "row_pass", "column_pass", "mask", "no_data", "dz_range_check")


class _Step(nn.Module):
    """One named step of the graph: calls ``fn``; exists so that the exporter names its nodes ``/<name>/…``."""

    def __init__(self, fn):
        super().__init__()
        self.fn = fn

    def forward(self, *args):
        return self.fn(*args)


def _dz_per_sample(lf: Tensor, dz: Tensor) -> Tensor:
    """``dz`` as float64 ``(B,)`` for ``lf (B, …)``, or an error where its count is not ``B``: the sum of a
    ``Concat`` of ``dz (n, 1)`` with zeros ``(B, 1)``, which onnxruntime, the reference evaluator, tract and
    OpenVINO refuse unless ``n == B`` (a ``Reshape`` to ``lf``'s batch would do in the specification, but
    OpenVINO drops a rank-1 to rank-1 Reshape as a no-op and ran on with ``n`` samples). OpenVINO with one
    thread runs on past any failed shape check: :func:`lftorch.export.compile_openvino` checks its inputs first.
    No broadcast of a single Δz: a caller repeats it."""
    zeros = torch.zeros_like(lf[:, :1, 0, 0], dtype=torch.float64)  # (B, 1), from lf's shape only
    return torch.cat([dz.to(torch.float64).reshape(-1, 1), zeros], 1).sum(1)


class TranslationGraph(nn.Module):
    """:class:`~lftorch.FrameTranslation` in the export-only formulation (see the module's notes), for
    :func:`lftorch.export.export_onnx` to trace. It also runs in torch (the tests compare the two).

    Args:
        src, dst: the frames; Δz is the ``dz`` input.
        mode: ``"nearest"``, ``"bilinear"`` or ``"bicubic"``.
        return_mask: also return the validity mask.
        formulation: how bilinear and bicubic sample, of :data:`FORMULATIONS` (nearest always gathers).
        dz_range: ``(lo, hi)``: the ``grid_sample`` formulation reads only the source rows Δz in that range needs
            (:func:`row_window`, fixed when the graph is built, so every shape is known at load time); a sample
            whose Δz is outside it comes out NaN (``out`` only; the mask is the geometry's). None: every row, any
            Δz. The ``gather`` formulation reads only its rows whatever Δz is and ignores it.

    Shape:
        - lf: ``(B, C, Ny·Ay, Nx·Ax)`` float32 or float16 (``gather`` only: ``GridSample`` would need a float16
          grid, whose positions would be off by up to a sample); dz: ``(B,)``, float32.
        - out: ``(B, C, N'y·A'y, N'x·A'x)`` of ``lf``'s dtype; mask: ``(B, 1, N'y·A'y, N'x·A'x)``.
    """

    def __init__(self, src: Frame, dst: Frame, mode: str = "bilinear", return_mask: bool = False,
                 formulation: str = "grid_sample", dz_range: tuple[float, float] | None = None):
        super().__init__()
        if formulation not in FORMULATIONS:
            raise ValueError(f"formulation must be one of {FORMULATIONS}, got {formulation!r}")
        self.src, self.dst, self.mode, self.return_mask = src, dst, mode, return_mask
        self.formulation = "gather" if mode == "nearest" else formulation
        self.maps = [_AxisMap.fit(src, dst, axis) for axis in (0, 1)]  # constants of the graph
        dz_range = None if dz_range is None else _float32_bounds(dz_range)
        window = None if dz_range is None or self.formulation == "gather" else row_window(src, dst, dz_range, mode)
        self.window, self.dz_range = window, None if window is None else dz_range
        steps = {"dz_per_sample": _dz_per_sample, "mask": _mask,
                 "positions_x": lambda dz: _positions(src, self.maps[0], dz),
                 "positions_y": lambda dz: _positions(src, self.maps[1], dz),
                 "column_taps": lambda *positions: self._taps(0, *positions),
                 "row_taps": lambda *positions: self._taps(1, *positions),
                 "row_window": self._row_window, "dz_range_check": self._dz_range_check,
                 "grid_x": lambda w, p, v: _grid(w, p, v, torch.zeros(2, dtype=torch.float64),
                                                 torch.tensor(_plane(src, 0), dtype=torch.float64)),
                 "grid_y": self._grid_y, "row_pass": self._row_pass, "column_pass": self._column_pass,
                 "no_data": lambda out, mask: torch.where(mask, out, torch.zeros_like(out[:1, :1, :1, :1]))}
        for name in STEPS:
            setattr(self, name, _Step(steps[name]))

    def forward(self, lf: Tensor, dz: Tensor) -> Tensor | tuple[Tensor, Tensor]:
        dz = self.dz_per_sample(lf, dz)
        (*taps_x, valid_x), (*taps_y, valid_y) = self.positions_x(dz), self.positions_y(dz)
        if self.formulation == "gather":
            out = self.row_pass(lf, *self.row_taps(*taps_y, valid_y))
            out = self.column_pass(out, *self.column_taps(*taps_x, valid_x))
        else:
            out = self.column_pass(self.row_window(lf), self.grid_x(*taps_x, valid_x), valid_x)
            out = self.row_pass(out, self.grid_y(*taps_y, valid_y), valid_y)
        mask = self.mask(valid_x, valid_y) if self.return_mask or self.formulation == "gather" else None
        if self.formulation == "gather":  # rays without data 0, selected (an inf in the source stays out)
            out = self.no_data(out, mask)
        if self.dz_range is not None:
            out = self.dz_range_check(out, dz)
        return (out, mask.to(out.dtype)) if self.return_mask else out

    # the gather formulation: the rows each output row reads, weighted, then the columns each output column reads
    # (nearest: one tap, an exact copy; in onnxruntime 1.3–1.8× faster than nearest GridSample with its transposes)

    def _taps(self, axis: int, whole: Tensor, part: Tensor, valid: Tensor) -> tuple[Tensor, Tensor | None]:
        """Source lines ``(B, M·K, T)`` and weights (None for nearest's one tap) of ``axis``."""
        sizes = (self.src.hogels[axis], self.src.directions[axis])
        if self.mode != "nearest":
            return _axis_taps(whole, part, sizes, self.mode)
        index = whole + round_half_up(part, _slack(self.src, axis))  # (B, 2, M, K), exact integers
        return (index[:, 0] * sizes[1] + index[:, 1]).long().reshape(part.shape[0], -1, 1), None

    def _row_pass(self, data: Tensor, *taps) -> Tensor:
        """Gather: ``lf (B, C, H, W)`` -> ``(B, C·H', W)``, every (channel, row) of a sample one line of its
        ``(C·H, W)``. GridSample: the column pass's planes ``(B, C·M'x·A'x, Ry, Ay)`` -> ``(B, C, H', W')``."""
        if self.formulation != "gather":
            return self._grid_rows(data, *taps)
        rows, weights = taps
        b, c, h, w = data.shape
        channel_rows = (rows[:, None] + (torch.arange(c) * h).view(1, c, 1, 1)).reshape(b, -1, rows.shape[2])
        weights = None if weights is None else weights.repeat(1, c, 1)
        return _gather_lines(data.reshape(b, c * h, w), channel_rows, weights)

    def _column_pass(self, data: Tensor, *taps) -> Tensor:
        """Gather: ``(B, C·H', W)`` -> ``(B, C, H', W')``, as lines of the transposed ``(W, C·H')``. GridSample:
        the rows read ``(B, C, Ry·Ay, W)`` -> planes ``(B, C·M'x·A'x, Ry, Ay)`` for the row pass."""
        if self.formulation != "gather":
            return self._grid_columns(data, *taps)
        cols, weights = taps
        out = _gather_lines(data.transpose(1, 2), cols, weights).transpose(1, 2)  # (B, C·H', W')
        return out.reshape(data.shape[0], -1, self.dst.image_shape[0], cols.shape[1])

    # the grid_sample formulation: a column pass over the (row hogel, row direction, channel) planes, then the rows

    def _rows(self) -> tuple[tuple[int, int], tuple[int, int]]:
        """The (hogel, direction) bounds ``[lo, hi)`` of the source rows the GridSample formulation reads."""
        return self.window or ((0, self.src.hogels[1]), (0, self.src.directions[1]))

    def _row_window(self, lf: Tensor) -> Tensor:
        """``lf``'s rows of :attr:`window` (one ``Gather`` by a constant index), or ``lf``."""
        if self.window is None:
            return lf
        (i0, i1), (j0, j1) = self.window
        index = (torch.arange(i0, i1)[:, None] * self.src.directions[1] + torch.arange(j0, j1)[None, :]).reshape(-1)
        return lf.index_select(2, index)

    def _grid_y(self, whole: Tensor, part: Tensor, valid: Tensor) -> Tensor:
        (i0, i1), (j0, j1) = self._rows()
        return _grid(whole, part, valid, torch.tensor([i0, j0], dtype=torch.float64),
                     torch.tensor([i1 - i0, j1 - j0], dtype=torch.float64))

    def _grid_columns(self, lf: Tensor, grid_x: Tensor, valid_x: Tensor) -> Tensor:
        hogels, directions = (hi - lo for lo, hi in self._rows())
        b, c = lf.shape[:2]
        planes = _grid_pass(lf.reshape(b, c * hogels * directions, *_plane(self.src, 0)), grid_x, valid_x, self.mode)
        # Swap (row line, output column) as a 3D transpose (a rank-6 permute of the same data is slower in
        # onnxruntime): (B, C·R, M'x, A'x) -> (B, C·M'x·A'x, Ry, Ay)
        out_columns = self.dst.image_shape[1]
        planes = planes.reshape(b * c, hogels * directions, out_columns).transpose(1, 2)
        return planes.reshape(b, c * out_columns, hogels, directions)

    def _grid_rows(self, planes: Tensor, grid_y: Tensor, valid_y: Tensor) -> Tensor:
        (out_rows, out_columns), b = self.dst.image_shape, planes.shape[0]
        planes = _grid_pass(planes, grid_y, valid_y, self.mode)  # (B, C·W', M'y, A'y)
        planes = planes.reshape(-1, out_columns, out_rows).transpose(1, 2)
        return planes.reshape(b, -1, out_rows, out_columns)

    def _dz_range_check(self, out: Tensor, dz: Tensor) -> Tensor:
        """``out`` with every sample whose Δz is outside :attr:`dz_range` NaN (the rows it needs were not read)."""
        lo, hi = self.dz_range
        inside = (dz >= lo) & (dz <= hi)
        return torch.where(inside.view(-1, 1, 1, 1), out, torch.full_like(out[:1, :1, :1, :1], math.nan))


def _float32_bounds(dz_range: tuple[float, float]) -> tuple[float, float]:
    """``dz_range`` widened to float32 numbers: ``dz`` reaches the graph as float32, and a bound such as 0.7
    (float32 0.69999998) must stay inside its own range."""
    try:
        lo, hi = (float(v) for v in dz_range)
    except (TypeError, ValueError):
        raise ValueError(f"dz_range must be two numbers (lo, hi), got {dz_range!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise ValueError(f"dz_range must be finite (lo, hi) with lo <= hi, got {dz_range!r}")
    lo32, hi32 = np.float32(lo), np.float32(hi)
    lo32 = lo32 if float(lo32) <= lo else np.nextafter(lo32, np.float32(-np.inf))  # float(): NumPy 2 would
    # compare a Python float as float32
    hi32 = hi32 if float(hi32) >= hi else np.nextafter(hi32, np.float32(np.inf))
    return float(lo32), float(hi32)


def _plane(frame: Frame, axis: int) -> tuple[int, int]:
    """(hogels, directions) of ``frame``'s ``axis``: the (hogel, direction) plane a GridSample pass samples."""
    return frame.hogels[axis], frame.directions[axis]


def _mask(valid_x: Tensor, valid_y: Tensor) -> Tensor:
    """Where the rays have data, ``(B, 1, H', W')`` bool, from each axis's validity ``(B, M, K)``."""
    b = valid_x.shape[0]
    return valid_y.reshape(b, 1, -1, 1) & valid_x.reshape(b, 1, 1, -1)

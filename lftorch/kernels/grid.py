"""The ``grid_sample`` kernel: the differentiable path, and the fallback where the fused kernel cannot run.

The 4D resampling runs as two separable passes, each one ``torch.nn.functional.grid_sample`` over the
``(hogel, direction)`` planes of one axis (epipolar-plane images). :func:`plan_grid` builds both grids, picks the
part of the source each pass reads (a window) and the pass order that moves fewer elements; :func:`run_grid` runs
them, in chunks of samples and channels where the temporaries would exceed a budget.

Inside ``torch.compile`` and on a GPU the plan reads nothing back from tensors (no graph break, no device
synchronisation): the whole source, the order from the shapes.
(The ONNX export builds its own graph, :mod:`lftorch.export_graph`.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from ..checks import values_visible
from .taps import BAND_SLACK, in_band, round_half_up

__all__ = ["GridPlan", "plan_grid", "run_grid", "PassSizes", "Window"]

# Where rays without data are sent: far enough outside [-1, 1] that zero padding returns exactly 0.
_NO_DATA = -2.0


@dataclass(frozen=True)
class Window:
    """The part of one source axis a pass reads: hogels ``[i0, i1)`` and directions ``[j0, j1)``."""

    i0: int
    i1: int
    j0: int
    j1: int

    @classmethod
    def full(cls, n: int, a: int) -> "Window":
        return cls(0, n, 0, a)

    @classmethod
    def needed(cls, i: Tensor, j: Tensor, valid: Tensor, n: int, a: int, margin: int) -> "Window":
        """The smallest window holding every tap of the valid positions (``margin`` samples of slack)."""
        if not bool(valid.any()):
            return cls(0, 1, 0, 1)

        def span(k: Tensor, size: int) -> tuple[int, int]:
            lo = math.floor(float(k.detach()[valid].min())) - margin
            hi = math.ceil(float(k.detach()[valid].max())) + margin + 1
            return max(0, lo), min(size, hi)

        return cls(*span(i, n), *span(j, a))

    def is_full(self, n: int, a: int) -> bool:
        return (self.i0, self.i1, self.j0, self.j1) == (0, n, 0, a)


def _axis_grid(i: Tensor, j: Tensor, n: int, a: int, dtype: torch.dtype, mode: str,
               window: Window | str) -> tuple[Tensor, Tensor, str, Window]:
    """The ``grid_sample`` grid ``(B, M, K, 2)`` reading source indices ``(i, j)`` (each ``(B, M, K)``) of an
    axis with ``n`` hogels and ``a`` directions; its validity ``(B, M, K)``; the mode to sample it with;
    and the window of the source it reads: ``window`` itself, or with ``"needed"`` the part the positions
    need (:meth:`Window.needed`).

    Valid source positions are clamped into ``[0, n-1] × [0, a-1]`` (the edge band repeats the edge
    sample); invalid ones are sent to :data:`_NO_DATA`, where zero padding reads 0.

    Where every source position falls on a sample (a frame onto itself, integer shifts, flips), all modes
    agree with nearest sampling of the rounded positions, which reproduces the input bit for bit; that
    pass then runs as ``nearest``, unless gradients must flow to the positions.
    """
    valid = in_band(i, j, n, a)
    if mode != "nearest" and not i.requires_grad and _host_values(i) and _on_samples(i, j):
        mode = "nearest"
    if mode == "nearest":
        # Round here, in float64, so that the float32 grid lands on sample centres and the choice at exact ties
        # does not depend on how the grid was normalised (full source or a window). Ties go half up, as
        # scipy.ndimage's order 0 (floor(k + 0.5)); the slack keeps a tie computed as k.4999… a tie.
        i, j = round_half_up(i), round_half_up(j)
    if window == "needed":
        window = Window.needed(i, j, valid, n, a, margin=2 if mode == "bicubic" else 1)
    rows, cols = window.i1 - window.i0, window.j1 - window.j0
    # Normalised as grid_sample(align_corners=False) reads them: index k of n -> (k + 0.5) / n * 2 - 1.
    gi = (i.clamp(0, n - 1) - window.i0 + 0.5) * (2.0 / rows) - 1.0
    gj = (j.clamp(0, a - 1) - window.j0 + 0.5) * (2.0 / cols) - 1.0
    no_data = torch.full_like(gi, _NO_DATA)
    grid = torch.stack([torch.where(valid, gj, no_data), torch.where(valid, gi, no_data)], dim=-1)
    return grid.to(dtype), valid, mode, window


def _host_values(positions: Tensor) -> bool:
    """Whether decisions may read ``positions``' values: on the CPU (no device synchronisation) and outside
    ``torch.compile``. Elsewhere the plan is the one that reads nothing back: the whole source, no shortcut."""
    return positions.device.type == "cpu" and values_visible()


def _on_samples(i: Tensor, j: Tensor) -> bool:
    """Whether every position lies within :data:`BAND_SLACK` of an integer index (an empty batch does)."""
    return i.numel() == 0 or bool(((i - i.round()).abs().max() <= BAND_SLACK)
                                  & ((j - j.round()).abs().max() <= BAND_SLACK))


# Planes per grid_sample batch item on the plane-major path. torch's CPU grid_sample visits every channel of an
# item for each output point, so thousands of (hogel, direction) planes per item, each its own block of memory,
# thrash the cache; items of ~16 planes run 3-9× faster (measured on the Table 5.1 and training-batch passes).
_PLANES_PER_ITEM = 16


def _resample_planes(planes: Tensor, grid: Tensor, valid: Tensor, mode: str) -> Tensor:
    """One separable pass: ``planes (B·r, K, N, A)`` sampled at ``grid (B, N', A', 2)`` -> ``(B·r, K, N', A')``.

    Each of the ``B`` grids serves ``r`` consecutive items (the channels of one sample). A plane-major input
    (contiguous) is regrouped into items of :data:`_PLANES_PER_ITEM` planes; a channel-minor one (channel
    stride 1, the strided views of :func:`_two_passes`) already reads memory in order.
    """
    items, count = planes.shape[:2]
    repeat = items // grid.shape[0]
    per_item = count
    if planes.is_contiguous():
        per_item = next(d for d in range(min(_PLANES_PER_ITEM, count), 0, -1) if count % d == 0)
    groups = count // per_item
    repeat_grid = lambda t: t.unsqueeze(1).expand(t.shape[0], repeat * groups, *t.shape[1:]).reshape(  # noqa: E731
        items * groups, *t.shape[1:]) if repeat * groups > 1 else t
    planes = planes.reshape(items * groups, per_item, *planes.shape[2:]) if groups > 1 else planes
    if mode == "bicubic":
        # Cubic taps reach one sample beyond the band; border padding repeats the edge there (never 0),
        # so rays without data are zeroed explicitly, by selection: a product would turn an inf edge into NaN.
        out = F.grid_sample(planes, repeat_grid(grid), mode=mode, padding_mode="border", align_corners=False)
        out = torch.where(repeat_grid(valid).unsqueeze(1), out, out.new_zeros(()))
    else:
        out = F.grid_sample(planes, repeat_grid(grid), mode=mode, padding_mode="zeros", align_corners=False)
    return out.reshape(items, count, *out.shape[2:])


@dataclass(frozen=True)
class PassSizes:
    """Sizes of the two passes over windows ``win_x``/``win_y`` of a source ``(nx, ax, ny, ay)``."""

    win_x: Window
    win_y: Window
    out_x: tuple[int, int]
    out_y: tuple[int, int]
    source: tuple[int, int, int, int]

    def _sizes(self) -> tuple[int, int, int, int, bool]:
        """Per (sample, channel) plane: cropped input, x-first and y-first intermediates, output; cropped?"""
        wx, wy = self.win_x, self.win_y
        cx, bx, cy, by = wx.i1 - wx.i0, wx.j1 - wx.j0, wy.i1 - wy.i0, wy.j1 - wy.j0
        (mx, kx), (my, ky) = self.out_x, self.out_y
        nx, ax, ny, ay = self.source
        return (cx * bx * cy * by, cy * by * mx * kx, cx * bx * my * ky, mx * kx * my * ky,
                not (wx.is_full(nx, ax) and wy.is_full(ny, ay)))

    def cost(self, order: str) -> int:
        """Elements written and read per (sample, channel) plane, interpolated outputs weighted by their ~4 taps:
        the window's copy when cropped, both passes, and for ``"xy"`` the permuted copies of its intermediate
        and of the output (``"yx"`` reads strided views and writes the final layout)."""
        source, inter_x, inter_y, out, cropped = self._sizes()
        copy = 2 * source if cropped else 0
        return copy + (6 * inter_x + 6 * out if order == "xy" else 4 * inter_y + 4 * out)

    def elements_per_plane(self, order: str) -> int:
        """Temporary elements per (sample, channel) plane beyond input and output: the window's copy, the
        intermediate, and for ``"xy"`` the permuted copies of the intermediate and of the output."""
        source, inter_x, inter_y, out, cropped = self._sizes()
        return source * cropped + (2 * inter_x + out if order == "xy" else inter_y)


def _two_passes(lf: Tensor, plan: PassSizes, pass_x: tuple, pass_y: tuple, order: str) -> Tensor:
    """Both separable passes over ``lf (b, c, H, W)`` in ``order``; returns ``(b, c, My·Ky, Mx·Kx)``.

    ``"yx"`` needs no copy but the window's: each pass reads a strided view whose channels are the other axis's
    (hogel, direction) pairs, stride 1, and the second pass writes the final layout. ``"xy"`` resamples the
    x-planes first (plane-major) and permutes the intermediate and the output.
    """
    b, c = lf.shape[:2]
    nx, ax, ny, ay = plan.source
    (mx, kx), (my, ky) = plan.out_x, plan.out_y
    (grid_x, valid_x, mode_x, wx), (grid_y, valid_y, mode_y, wy) = pass_x, pass_y
    planes = lf.reshape(b, c, ny, ay, nx, ax)
    if not (wx.is_full(nx, ax) and wy.is_full(ny, ay)):
        planes = planes[:, :, wy.i0:wy.i1, wy.j0:wy.j1, wx.i0:wx.i1, wx.j0:wx.j1]
    cy, by, cx, bx = planes.shape[2:]
    compute = torch.promote_types(planes.dtype, torch.float32)
    if planes.dtype != compute:  # only the window is converted
        planes = planes.to(compute)
    if order == "xy":
        planes = _resample_planes(planes.reshape(b, c * cy * by, cx, bx), grid_x, valid_x, mode_x)
        planes = planes.view(b, c, cy, by, mx, kx).permute(0, 1, 4, 5, 2, 3).reshape(b, c * mx * kx, cy, by)
        planes = _resample_planes(planes, grid_y, valid_y, mode_y)  # (b, c·Mx·Kx, My, Ky)
        return planes.view(b, c, mx, kx, my, ky).permute(0, 1, 4, 5, 2, 3).reshape(b, c, my * ky, mx * kx)
    planes = planes.reshape(b * c, cy, by, cx * bx).permute(0, 3, 1, 2)  # (b·c, Cx·Bx, Cy, By), a view
    planes = _resample_planes(planes, grid_y, valid_y, mode_y)  # (b·c, Cx·Bx, My, Ky)
    planes = planes.view(b * c, cx, bx, my * ky).permute(0, 3, 1, 2)  # (b·c, My·Ky, Cx, Bx), a view
    planes = _resample_planes(planes, grid_x, valid_x, mode_x)  # (b·c, My·Ky, Mx, Kx): the final layout
    return planes.reshape(b, c, my * ky, mx * kx)


@dataclass(frozen=True)
class GridPlan:
    """Both ``grid_sample`` passes of one call: grids, validities, modes, windows, their sizes and order."""

    pass_x: tuple  # (grid (B, Mx, Kx, 2), valid (B, Mx, Kx), mode, window), as _axis_grid returns them
    pass_y: tuple
    sizes: PassSizes
    order: str


def plan_grid(hogels: tuple[int, int], directions: tuple[int, int], coords_x: tuple[Tensor, Tensor],
              coords_y: tuple[Tensor, Tensor], mode: str, dtype: torch.dtype, *, crop: bool = True,
              order: str | None = None) -> GridPlan:
    """Plan both passes over a source of ``hogels``/``directions`` (``(x, y)``) at positions ``coords_x`` /
    ``coords_y`` (each ``(i, j)``, float64 ``(B, M, K)``), computing in ``dtype``; see :func:`sample_rays` for
    ``crop`` and ``order``. Inside ``torch.compile`` ``crop`` is ignored: the window needs the positions' values."""
    (nx, ny), (ax, ay) = hogels, directions
    (mx, kx), (my, ky) = coords_x[0].shape[1:], coords_y[0].shape[1:]
    crop = crop and _host_values(coords_x[0])
    pass_x = _axis_grid(*coords_x, nx, ax, dtype, mode, "needed" if crop else Window.full(nx, ax))
    pass_y = _axis_grid(*coords_y, ny, ay, dtype, mode, "needed" if crop else Window.full(ny, ay))
    sizes = PassSizes(pass_x[3], pass_y[3], (mx, kx), (my, ky), (nx, ax, ny, ay))
    # Cropping copies the window; where it is nearly the whole source that copy costs more than it saves.
    whole = PassSizes(Window.full(nx, ax), Window.full(ny, ay), (mx, kx), (my, ky), (nx, ax, ny, ay))
    orders = (order,) if order else ("xy", "yx")
    best = None  # (cost, order, sizes): the cheapest, the cropped plan and "xy" first among equals
    for candidate in (sizes, whole):
        for o in orders:
            if best is None or candidate.cost(o) < best[0]:
                best = (candidate.cost(o), o, candidate)
    _, order, chosen = best
    if chosen is whole and sizes != whole:
        pass_x = _axis_grid(*coords_x, nx, ax, dtype, mode, whole.win_x)
        pass_y = _axis_grid(*coords_y, ny, ay, dtype, mode, whole.win_y)
        sizes = whole
    return GridPlan(pass_x, pass_y, sizes, order)


def run_grid(lf: Tensor, plan: GridPlan, memory_budget: int | None = None) -> Tensor:
    """Run ``plan`` on ``lf (B, C, H, W)``; returns ``(B, C, My·Ky, Mx·Kx)`` in ``lf``'s dtype.

    ``memory_budget``: elements the temporaries may take at once besides input and output (default: as many as
    input and output together); beyond it the work runs in chunks of channels and samples.
    """
    batch, channels = lf.shape[:2]
    (mx, kx), (my, ky) = plan.sizes.out_x, plan.sizes.out_y
    if lf.numel() == 0:  # B = 0 or C = 0: nothing to sample
        return lf.new_zeros(batch, channels, my * ky, mx * kx)
    pass_x, pass_y, order = plan.pass_x, plan.pass_y, plan.order
    budget = memory_budget or (lf.numel() + batch * channels * my * ky * mx * kx)
    units = max(1, budget // plan.sizes.elements_per_plane(order))  # (sample, channel) planes per chunk
    if units >= batch * channels:
        out = _two_passes(lf, plan.sizes, pass_x, pass_y, order)
        return out if out.dtype == lf.dtype else out.to(lf.dtype)
    out = lf.new_empty(batch, channels, my * ky, mx * kx)
    samples, group = (max(1, units // channels), channels) if units >= channels else (1, units)
    per_sample = lambda t: t.expand(batch, *t.shape[1:])  # noqa: E731 - grids shared by every sample (one Δz)
    (grid_x, valid_x, mode_x, win_x), (grid_y, valid_y, mode_y, win_y) = pass_x, pass_y
    for b in range(0, batch, samples):
        rows = slice(b, b + samples)
        part_x = (per_sample(grid_x)[rows], per_sample(valid_x)[rows], mode_x, win_x)
        part_y = (per_sample(grid_y)[rows], per_sample(valid_y)[rows], mode_y, win_y)
        for c in range(0, channels, group):
            out[rows, c:c + group] = _two_passes(lf[rows, c:c + group], plan.sizes, part_x, part_y, order)
    return out

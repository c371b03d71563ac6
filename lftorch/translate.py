"""Frame translation: re-sample a light field onto a frame moved along its normal (DESIGN.md §2).

For an output pixel ``(i', j')`` of the destination frame, per axis, the source sample is::

    (i, j, 1) = M_src⁻¹ · Shear(-Δz) · M_dst · (i', j', 1)

an affine map built in float64 (:func:`source_coordinates`). The 4D resampling factors into an x-pass
over the ``(hogel, direction)`` planes of the columns and a y-pass over those of the rows, each one
``torch.nn.functional.grid_sample`` (:func:`sample_rays` picks their order, the part of the source to read
and the memory layout); separable interpolation in both passes is exactly 4D nearest / multilinear /
bicubic (tensor-product) interpolation.

Rays whose source falls outside ``[-0.5, N-0.5] × [-0.5, A-0.5]`` carry no data: they come out 0 and the
mask says so. Inside that band the source position is clamped to the edge samples, never blended with
zeros, so a frame translated onto itself is the identity.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .frame import Frame

__all__ = ["translate", "FrameTranslation", "source_coordinates", "sample_rays", "MODES", "NoSourceRayWarning"]

MODES = ("nearest", "bilinear", "bicubic")

# Index-space slack when deciding whether a source position lies in the band: the float64 maps carry
# rounding of ~1e-13, and a ray exactly on the band's edge must not flicker in and out.
_BAND_SLACK = 1e-9
# Where rays without data are sent: far enough outside [-1, 1] that zero padding returns exactly 0.
_NO_DATA = -2.0
# Supersampling beyond 16×16 rays per axis (65536 per output sample) buys nothing a smaller factor does not.
_MAX_ANTIALIAS = 16
# Below this estimate a call is not checked against the available memory (no /proc read in training loops).
_UNCHECKED_BYTES = 256 * 2**20


class NoSourceRayWarning(UserWarning):
    """A destination frame sees no ray of the source: its output is all zeros (the CLI makes this an error)."""


def _as_dz(dz: Tensor | float | None, src: Frame, dst: Frame, batch: int, device) -> Tensor:
    """Δz per sample as a float64 tensor ``(B,)``; checked to be finite."""
    if dz is None:
        return torch.full((batch,), dst.z - src.z, dtype=torch.float64, device=device)
    dz = torch.as_tensor(dz, device=device)
    if dz.ndim > 1 or (dz.ndim == 1 and dz.shape[0] not in (1, batch)):
        raise ValueError(f"dz must be a scalar or a tensor of shape ({batch},) (one Δz per sample), "
                         f"got shape {tuple(dz.shape)}")
    if not torch.jit.is_tracing() and not bool(torch.isfinite(dz).all()):
        raise ValueError(f"dz must be finite, got {dz.detach().cpu().tolist()}")
    if not torch.jit.is_tracing() and dst.convergence is not None and bool((src.z + dz == dst.convergence).any()):
        raise ValueError(f"dz = {dz.detach().cpu().tolist()} puts {dst.describe()} on its own convergence plane "
                         f"z = {dst.convergence:g}, where its rays are undefined")
    return dz.to(torch.float64).expand(batch)


def source_coordinates(src: Frame, dst: Frame, axis: int, dz: Tensor) -> tuple[Tensor, Tensor]:
    """Source indices ``(i, j)`` sampled by each destination pixel of one axis.

    Args:
        src, dst: the frames; ``dst`` is placed at ``src.z + dz`` (its own ``z`` is not used).
        axis: 0 for x (columns), 1 for y (rows).
        dz: Δz per sample, float64 ``(B,)``; gradients flow through it.

    Returns:
        ``(i, j)``, float64 tensors of shape ``(B, N', A')`` (destination hogels × directions), in the
        source's index space.
    """
    to_source = src.inverse_affine(axis).to(dz.device) @ _shear(dz) @ dst.affine(axis, src.z + dz)
    n, a = dst.hogels[axis], dst.directions[axis]
    i = torch.arange(n, dtype=torch.float64, device=dz.device).view(1, n, 1)
    j = torch.arange(a, dtype=torch.float64, device=dz.device).view(1, 1, a)
    rows = to_source[:, :2, :, None, None]  # (B, 2, 3, 1, 1)
    coords = rows[:, :, 0] * i + rows[:, :, 1] * j + rows[:, :, 2]
    return coords[:, 0], coords[:, 1]


def _shear(dz: Tensor) -> Tensor:
    """``(B, 3, 3)`` homogeneous shear ``x -> x - Δz·t`` that carries rays from ``z + Δz`` back to ``z``."""
    zero, one = torch.zeros_like(dz), torch.ones_like(dz)
    rows = [[one, -dz, zero], [zero, one, zero], [zero, zero, one]]
    return torch.stack([torch.stack(row, dim=-1) for row in rows], dim=-2)


@dataclass(frozen=True)
class _Window:
    """The part of one source axis a pass reads: hogels ``[i0, i1)`` and directions ``[j0, j1)``.

    Bounds are ints, or 0-dim int64 tensors while tracing for export, so that the exported graph crops to
    what each call's Δz needs rather than baking one window in.
    """

    i0: int | Tensor
    i1: int | Tensor
    j0: int | Tensor
    j1: int | Tensor

    @classmethod
    def full(cls, n: int, a: int) -> "_Window":
        return cls(0, n, 0, a)

    @classmethod
    def needed(cls, i: Tensor, j: Tensor, valid: Tensor, n: int, a: int, margin: int) -> "_Window":
        """The smallest window holding every tap of the valid positions (``margin`` samples of slack)."""
        if not bool(valid.any()):
            return cls(0, 1, 0, 1)

        def span(k: Tensor, size: int) -> tuple[int, int]:
            lo = math.floor(float(k.detach()[valid].min())) - margin
            hi = math.ceil(float(k.detach()[valid].max())) + margin + 1
            return max(0, lo), min(size, hi)

        return cls(*span(i, n), *span(j, a))

    @classmethod
    def traced(cls, i: Tensor, j: Tensor, valid: Tensor, n: int, a: int, margin: int) -> "_Window":
        """:meth:`needed` as graph operations, for export; the whole axis where the traced call needs all of it
        (cropping would only add a copy: a training batch, the same frame in and out)."""
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            if cls.needed(i, j, valid, n, a, margin).is_full(n, a):
                return cls.full(n, a)
        return cls(*_traced_span(i, valid, n, margin), *_traced_span(j, valid, a, margin))

    def is_full(self, n: int, a: int) -> bool:
        return all(isinstance(v, int) for v in (self.i0, self.i1, self.j0, self.j1)) and (
            self.i0, self.i1, self.j0, self.j1) == (0, n, 0, a)


def _traced_span(k: Tensor, valid: Tensor, size: int, margin: int) -> tuple[Tensor, Tensor]:
    """:meth:`_Window.needed`'s bounds of one index as graph operations (``[0, 1)`` if nothing is valid)."""
    far = float(size + margin + 1)
    lo = torch.where(valid, k, torch.full_like(k, far)).amin().floor() - margin
    hi = torch.where(valid, k, torch.full_like(k, -far)).amax().ceil() + margin + 1
    lo = lo.clamp(0, size - 1)
    hi = torch.maximum(hi.clamp(1, size), lo + 1)
    return lo.long(), hi.long()


def _window_lines(window: _Window, directions: int) -> Tensor:
    """Integral-image lines (rows or columns, ``hogel·A + direction``) inside a traced window, hogel-major."""
    hogels = torch.arange(window.i0, window.i1, device=window.i0.device)
    dirs = torch.arange(window.j0, window.j1, device=window.j0.device)
    return (hogels[:, None] * directions + dirs[None, :]).reshape(-1)


def _axis_grid(i: Tensor, j: Tensor, n: int, a: int, dtype: torch.dtype, mode: str,
               window: _Window | str) -> tuple[Tensor, Tensor, str, _Window]:
    """The ``grid_sample`` grid ``(B, M, K, 2)`` reading source indices ``(i, j)`` (each ``(B, M, K)``) of an
    axis with ``n`` hogels and ``a`` directions; its validity ``(B, M, K)``; the mode to sample it with;
    and the window of the source it reads: ``window`` itself, or with ``"needed"`` the part the positions
    need (:meth:`_Window.needed`), with ``"traced"`` the same as graph operations (:meth:`_Window.traced`).

    Valid source positions are clamped into ``[0, n-1] × [0, a-1]`` (the edge band repeats the edge
    sample); invalid ones are sent to :data:`_NO_DATA`, where zero padding reads 0.

    Where every source position falls on a sample (a frame onto itself, integer shifts, flips), all modes
    agree with nearest sampling of the rounded positions, which reproduces the input bit for bit; that
    pass then runs as ``nearest``, unless gradients must flow to the positions.
    """
    valid = ((i >= -0.5 - _BAND_SLACK) & (i <= n - 0.5 + _BAND_SLACK)
             & (j >= -0.5 - _BAND_SLACK) & (j <= a - 0.5 + _BAND_SLACK))
    if mode != "nearest" and not i.requires_grad and not torch.jit.is_tracing() and _on_samples(i, j):
        mode = "nearest"
    if mode == "nearest":
        # Round here, in float64, so that the float32 grid lands on sample centres and the choice at exact ties
        # does not depend on how the grid was normalised (full source or a window). Ties go half up, as
        # scipy.ndimage's order 0 (floor(k + 0.5)); the slack keeps a tie computed as k.4999… a tie.
        i, j = _round_half_up(i), _round_half_up(j)
    if window in ("needed", "traced"):
        window = getattr(_Window, window)(i, j, valid, n, a, margin=2 if mode == "bicubic" else 1)
    rows, cols = (v.double() if isinstance(v, Tensor) else v for v in (window.i1 - window.i0, window.j1 - window.j0))
    # Normalised as grid_sample(align_corners=False) reads them: index k of n -> (k + 0.5) / n * 2 - 1.
    gi = (i.clamp(0, n - 1) - window.i0 + 0.5) * (2.0 / rows) - 1.0
    gj = (j.clamp(0, a - 1) - window.j0 + 0.5) * (2.0 / cols) - 1.0
    no_data = torch.full_like(gi, _NO_DATA)
    grid = torch.stack([torch.where(valid, gj, no_data), torch.where(valid, gi, no_data)], dim=-1)
    return grid.to(dtype), valid, mode, window


def _round_half_up(k: Tensor) -> Tensor:
    """``floor(k + 0.5)``, with ties within :data:`_BAND_SLACK` going up: the one tie rule of ``nearest``."""
    return torch.floor(k + (0.5 + _BAND_SLACK))


def _on_samples(i: Tensor, j: Tensor) -> bool:
    """Whether every position lies within :data:`_BAND_SLACK` of an integer index (an empty batch does)."""
    return i.numel() == 0 or bool(((i - i.round()).abs().max() <= _BAND_SLACK)
                                  & ((j - j.round()).abs().max() <= _BAND_SLACK))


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
    if planes.is_contiguous() and not torch.jit.is_tracing():  # an exported graph keeps the plain form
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


def sample_rays(
    lf: Tensor, frame: Frame, coords_x: tuple[Tensor, Tensor], coords_y: tuple[Tensor, Tensor], mode: str,
    *, crop: bool = True, order: str | None = None, memory_budget: int | None = None,
) -> tuple[Tensor, Tensor, Tensor]:
    """Look rays up in a light field, axis by axis: the kernel behind :func:`translate` and ``view.render``.

    Args:
        lf: integral image of ``frame``, ``(B, C, Ny·Ay, Nx·Ax)``, any float dtype: the part read is computed in
            at least float32 and the output comes back in ``lf``'s dtype.
        frame: its frame.
        coords_x: source ``(i, j)`` indices along x, float64, each ``(B, Mx, Kx)``.
        coords_y: source ``(i, j)`` indices along y, float64, each ``(B, My, Ky)``.
        mode: ``"nearest"``, ``"bilinear"`` or ``"bicubic"``.
        crop: read only the hogels and directions the rays need (the fast path; the y-window also cuts the
            number of planes the x-pass resamples). ``False`` is the straightforward path over the whole source.
        order: ``"xy"`` (x-pass first) or ``"yx"``; by default the one that moves fewer elements.
        memory_budget: elements the temporaries may take at once besides input and output (default: as many
            as input and output together); beyond it the work runs in chunks of channels and samples.

    Returns:
        ``out (B, C, My·Ky, Mx·Kx)`` — the sample for ``(my, ky, mx, kx)`` at row ``my·Ky + ky``, column
        ``mx·Kx + kx`` — and the validity of each axis, ``(B, Mx, Kx)`` and ``(B, My, Ky)`` (bool).
    """
    batch, channels = lf.shape[:2]
    (nx, ny), (ax, ay) = frame.hogels, frame.directions
    (mx, kx), (my, ky) = coords_x[0].shape[1:], coords_y[0].shape[1:]
    static = torch.jit.is_tracing()  # an exported graph keeps one plan, cropping with graph operations
    compute = torch.promote_types(lf.dtype, torch.float32)
    # Exported graphs crop rows only: a window of rows is one contiguous copy and cuts the planes the x-pass
    # resamples, while gathering columns costs onnxruntime more than it saves.
    pass_x = _axis_grid(*coords_x, nx, ax, compute, mode,
                        _Window.full(nx, ax) if static or not crop else "needed")
    pass_y = _axis_grid(*coords_y, ny, ay, compute, mode,
                        ("traced" if static else "needed") if crop else _Window.full(ny, ay))
    if lf.numel() == 0:  # B = 0 or C = 0: nothing to sample (the validity holds all the same)
        return lf.new_zeros(batch, channels, my * ky, mx * kx), pass_x[1], pass_y[1]
    plan = _Plan(pass_x[3], pass_y[3], (mx, kx), (my, ky), (nx, ax, ny, ay))
    if static:
        order = order or "xy"
    else:
        # Cropping copies the window; where it is nearly the whole source that copy costs more than it saves.
        whole = _Plan(_Window.full(nx, ax), _Window.full(ny, ay), (mx, kx), (my, ky), (nx, ax, ny, ay))
        orders = (order,) if order else ("xy", "yx")
        _, order, use_whole = min((p.cost(o), o, p is whole) for p in (plan, whole) for o in orders)
        if use_whole and plan != whole:
            pass_x = _axis_grid(*coords_x, nx, ax, compute, mode, whole.win_x)
            pass_y = _axis_grid(*coords_y, ny, ay, compute, mode, whole.win_y)
            plan = whole
    budget = memory_budget or (lf.numel() + batch * channels * my * ky * mx * kx)
    units = max(1, budget // plan.elements_per_plane(order))  # (sample, channel) planes per chunk
    if static or units >= batch * channels:
        out = _two_passes(lf, plan, pass_x, pass_y, order)
        return (out if out.dtype == lf.dtype else out.to(lf.dtype)), pass_x[1], pass_y[1]
    out = lf.new_empty(batch, channels, my * ky, mx * kx)
    samples, group = (max(1, units // channels), channels) if units >= channels else (1, units)
    for b in range(0, batch, samples):
        rows = slice(b, b + samples)
        part_x = (pass_x[0][rows], pass_x[1][rows], pass_x[2], pass_x[3])
        part_y = (pass_y[0][rows], pass_y[1][rows], pass_y[2], pass_y[3])
        for c in range(0, channels, group):
            out[rows, c:c + group] = _two_passes(lf[rows, c:c + group], plan, part_x, part_y, order)
    return out, pass_x[1], pass_y[1]


@dataclass(frozen=True)
class _Plan:
    """Sizes of the two passes over windows ``win_x``/``win_y`` of a source ``(nx, ax, ny, ay)``."""

    win_x: _Window
    win_y: _Window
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


def _two_passes(lf: Tensor, plan: _Plan, pass_x: tuple, pass_y: tuple, order: str) -> Tensor:
    """Both separable passes over ``lf (b, c, H, W)`` in ``order``; returns ``(b, c, My·Ky, Mx·Kx)``.

    ``"yx"`` needs no copy but the window's: each pass reads a strided view whose channels are the other axis's
    (hogel, direction) pairs, stride 1, and the second pass writes the final layout. ``"xy"`` resamples the
    x-planes first (plane-major) and permutes the intermediate and the output.
    """
    b, c = lf.shape[:2]
    nx, ax, ny, ay = plan.source
    (mx, kx), (my, ky) = plan.out_x, plan.out_y
    (grid_x, valid_x, mode_x, wx), (grid_y, valid_y, mode_y, wy) = pass_x, pass_y
    if isinstance(wy.i0, Tensor):  # traced: gather the window's rows (the x axis is kept whole)
        lf = lf.index_select(2, _window_lines(wy, ay))
        cy, by, cx, bx = wy.i1 - wy.i0, wy.j1 - wy.j0, nx, ax
        planes = lf.reshape(b, c, cy, by, cx, bx)
    else:
        planes = lf.reshape(b, c, ny, ay, nx, ax)
        if not (wx.is_full(nx, ax) and wy.is_full(ny, ay)):
            planes = planes[:, :, wy.i0:wy.i1, wy.j0:wy.j1, wx.i0:wx.i1, wx.j0:wx.j1]
        cy, by, cx, bx = planes.shape[2:]
    compute = torch.promote_types(planes.dtype, torch.float32)
    if planes.dtype != compute:  # only the window is converted (and an exported graph gets no no-op Cast)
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


def _check_lf(lf: Tensor, src: Frame) -> None:
    if not isinstance(lf, Tensor):
        raise TypeError(f"lf must be a torch.Tensor, got {type(lf).__name__}")
    if lf.ndim not in (3, 4):
        raise ValueError(f"lf must be an integral image (B, C, H, W) or (C, H, W), got shape {tuple(lf.shape)}")
    if not lf.is_floating_point():
        raise TypeError(f"lf must be a floating-point tensor, got {lf.dtype}")
    if tuple(lf.shape[-2:]) != src.image_shape:
        (nx, ny), (ax, ay) = src.hogels, src.directions
        raise ValueError(
            f"lf has shape {tuple(lf.shape)}, but the source {src.describe()} needs (..., {ny * ay}, {nx * ax}) "
            f"= (hogels_y·directions_y, hogels_x·directions_x)"
        )


def translate(
    lf: Tensor,
    src: Frame,
    dst: Frame,
    *,
    mode: str = "bilinear",
    dz: Tensor | float | None = None,
    return_mask: bool = False,
    antialias: int = 1,
    optimize: bool = True,
    memory_limit: int | None = None,
) -> Tensor | tuple[Tensor, Tensor]:
    """Re-sample an integral image from frame ``src`` onto frame ``dst``.

    Args:
        lf: integral image of ``src``, ``(B, C, Ny·Ay, Nx·Ax)`` or ``(C, Ny·Ay, Nx·Ax)``, any float dtype
            (float16/bfloat16 are computed in float32 and returned in their own dtype).
        src: the frame ``lf`` is sampled on.
        dst: the frame to sample onto; it sits at ``dst.z`` unless ``dz`` is given.
        mode: ``"nearest"``, ``"bilinear"`` (4D multilinear) or ``"bicubic"`` (4D tensor-product cubic).
        dz: Δz per sample overriding ``dst.z - src.z``: a float or a tensor ``(B,)``; differentiable.
        return_mask: also return where the output rays had data.
        antialias: supersampling factor ``k``: each output sample is the mean of ``k×k`` rays spread over its
            hogel and its direction, per axis (``k⁴`` rays in all), among those with data — a box prefilter for
            destinations that sample the source more coarsely. 1 (the default) point-samples; at most 16.
        optimize: read only the part of the source the output needs (``False``: the straightforward path
            over the whole source; both agree to float32 rounding, see the tests).
        memory_limit: bytes the call may allocate (output, mask and temporaries, estimated before any work);
            default: the memory available now (of the tensor's CUDA device, or the machine's). Above it the call
            fails at once with a :class:`MemoryError` giving the figure in GiB; ``math.inf`` skips the check.

    Warns:
        NoSourceRayWarning: where a sample's destination sees no ray of the source (its output is all zeros).

    Returns:
        ``out`` of shape ``(B, C, N'y·A'y, N'x·A'x)`` (no batch dimension if ``lf`` had none) and, with
        ``return_mask``, ``mask`` of shape ``(B, 1, N'y·A'y, N'x·A'x)`` (``(1, H', W')``), 1 where the ray
        had data and 0 where the output is 0 for lack of it.

    Example:
        >>> src = Frame(hogels=20, directions=6, fov_deg=60, size=10)
        >>> dst = src.replace(z=1.0, hogels=10, directions=3, fov_deg=30, size=6)
        >>> translate(torch.rand(2, 3, 120, 120), src, dst).shape
        torch.Size([2, 3, 30, 30])
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if isinstance(antialias, bool) or not isinstance(antialias, int) or not 1 <= antialias <= _MAX_ANTIALIAS:
        raise ValueError(f"antialias must be an integer >= 1 and at most {_MAX_ANTIALIAS}, got {antialias!r}")
    _check_lf(lf, src)
    unbatched = lf.ndim == 3
    x = lf.unsqueeze(0) if unbatched else lf
    if memory_limit != math.inf:
        _check_memory(x, _supersampled_frame(dst, antialias), return_mask or antialias > 1, memory_limit,
                      f"translate onto {dst.describe()}" + (f" with antialias={antialias}" if antialias > 1 else ""))
    if antialias > 1:  # checked above for the whole call
        return _supersampled(lf, src, dst, antialias, mode=mode, dz=dz, return_mask=return_mask, optimize=optimize,
                             memory_limit=math.inf)
    batch = x.shape[0]
    dzs = _as_dz(dz, src, dst, batch, x.device)
    coords_x = source_coordinates(src, dst, 0, dzs)
    coords_y = source_coordinates(src, dst, 1, dzs)
    out, valid_x, valid_y = sample_rays(x, src, coords_x, coords_y, mode, crop=optimize)
    if batch and not torch.jit.is_tracing():
        blind = ~(valid_x.flatten(1).any(1) & valid_y.flatten(1).any(1))
        if bool(blind.any()):
            warnings.warn(NoSourceRayWarning(
                f"{dst.describe()} sees no ray of the source {src.describe()} at Δz = "
                f"{dzs[blind].tolist()}: the output there is all zeros"), stacklevel=2)
    if unbatched:
        out = out[0]
    if not return_mask:
        return out
    mask = _mask(valid_x, valid_y).to(lf.dtype)
    return out, (mask[0] if unbatched else mask)


def _check_memory(lf: Tensor, dst: Frame, return_mask: bool, limit: int | None, what: str) -> None:
    """Fail at once where translating ``lf (B, C, H, W)`` onto ``dst`` would allocate more than ``limit`` bytes
    (default: the memory available now). The estimate counts the output, the mask, the float64 sampling
    positions, and the temporaries :func:`sample_rays` allows itself (as many elements as input and output)."""
    if limit is not None and not (isinstance(limit, (int, float)) and not isinstance(limit, bool) and limit > 0):
        raise ValueError(f"memory_limit must be a positive number of bytes, got {limit!r}")
    batch, channels = lf.shape[:2]
    (mx, my), (kx, ky) = dst.hogels, dst.directions
    rays = my * ky * mx * kx
    compute = torch.empty((), dtype=torch.promote_types(lf.dtype, torch.float32)).element_size()
    needed = (batch * channels * rays * (lf.element_size() + compute) + lf.numel() * compute
              + batch * (mx * kx + my * ky) * 64 + (batch * rays * (1 + lf.element_size()) if return_mask else 0))
    if limit is None and needed < _UNCHECKED_BYTES:
        return
    available = _available_bytes(lf.device) if limit is None else limit
    if available is not None and needed > available:
        gib = lambda b: f"{b / 2**30:.3g} GiB"  # noqa: E731
        raise MemoryError(
            f"{what} would allocate about {gib(needed)} ({batch}×{channels}×{my * ky}×{mx * kx} output samples "
            f"and their temporaries), more than the {gib(available)} "
            f"{'available' if limit is None else 'memory_limit'}; use a smaller destination or batch, "
            f"or raise memory_limit (bytes)")


def _available_bytes(device: torch.device) -> int | None:
    """Memory free for new tensors on ``device``: the CUDA device's, else the machine's ``MemAvailable``."""
    if device.type == "cuda":
        return torch.cuda.mem_get_info(device)[0]
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def _supersampled_frame(dst: Frame, k: int) -> Frame:
    """``dst`` with ``k`` times the hogels and directions per axis: the sub-rays of each output sample."""
    if k == 1:
        return dst
    return dst.replace(hogels=tuple(n * k for n in dst.hogels), directions=tuple(a * k for a in dst.directions))


def _supersampled(lf: Tensor, src: Frame, dst: Frame, k: int, **kwargs) -> Tensor | tuple[Tensor, Tensor]:
    """:func:`translate` onto ``dst`` with ``k`` times the hogels and directions per axis (the sub-rays of
    each output sample), averaged back over the sub-rays that have data."""
    fine = _supersampled_frame(dst, k)
    return_mask = kwargs.pop("return_mask")
    out, mask = translate(lf, src, fine, return_mask=True, **kwargs)
    (mx, my), (bx, by) = dst.hogels, dst.directions
    lead = out.shape[:-2]
    # fine row (hy·k + sy)·(A'y·k) + ay·k + ty -> (hy, sy, ay, ty); likewise the columns
    def pool(t: Tensor) -> Tensor:
        t = t.reshape(*lead[:-1], t.shape[-3], my, k, by, k, mx, k, bx, k)
        t = t.to(torch.promote_types(t.dtype, torch.float32))
        return t.sum(dim=(-7, -5, -3, -1)).reshape(*lead[:-1], t.shape[-9], my * by, mx * bx)
    count = pool(mask)
    out = (pool(out) / count.clamp(min=1)).to(lf.dtype)
    mask = (count > 0).to(lf.dtype)
    return (out, mask) if return_mask else out


def _mask(valid_x: Tensor, valid_y: Tensor) -> Tensor:
    """``(B, 1, My·Ky, Mx·Kx)`` bool: a ray has data where both of its axes do."""
    return valid_y.flatten(1)[:, None, :, None] & valid_x.flatten(1)[:, None, None, :]


class FrameTranslation(nn.Module):
    """:func:`translate` as a module: ``FrameTranslation(src, dst)(lf, dz=None)``.

    Args:
        src: the frame of the input light fields.
        dst: the frame of the output; Δz defaults to ``dst.z - src.z``.
        mode: ``"nearest"``, ``"bilinear"`` or ``"bicubic"``.
        return_mask: return ``(out, mask)`` instead of ``out``.

    Shape:
        - lf: ``(B, C, Ny·Ay, Nx·Ax)`` or ``(C, Ny·Ay, Nx·Ax)``; dz: ``(B,)`` (optional).
        - out: ``(B, C, N'y·A'y, N'x·A'x)``; mask: ``(B, 1, N'y·A'y, N'x·A'x)``.

    Example:
        >>> src = Frame(hogels=20, directions=6, fov_deg=60, size=10)
        >>> op = FrameTranslation(src, src.replace(z=0.5))
        >>> op(torch.rand(2, 3, 120, 120), dz=torch.tensor([0.1, -0.2])).shape
        torch.Size([2, 3, 120, 120])
    """

    def __init__(self, src: Frame, dst: Frame, mode: str = "bilinear", return_mask: bool = False):
        super().__init__()
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self.src, self.dst, self.mode, self.return_mask = src, dst, mode, return_mask

    def forward(self, lf: Tensor, dz: Tensor | None = None) -> Tensor | tuple[Tensor, Tensor]:
        return translate(lf, self.src, self.dst, mode=self.mode, dz=dz, return_mask=self.return_mask)

    def extra_repr(self) -> str:
        return f"src={self.src.describe()}, dst={self.dst.describe()}, mode={self.mode!r}"

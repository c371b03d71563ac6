"""Frame translation: re-sample a light field onto a frame moved along its normal (README: the geometry).

For an output pixel ``(i', j')`` of the destination frame, per axis, the source sample is::

    (i, j, 1) = M_src⁻¹ · Shear(-Δz) · M_dst · (i', j', 1)

an affine map built in float64 (:func:`source_coordinates`). Separable interpolation over the
``(hogel, direction)`` planes of the columns and of the rows is exactly 4D nearest / multilinear / bicubic
(tensor-product) interpolation.

A call runs in two steps:

1. **plan** (:func:`plan_translation`, :func:`plan_sampling`): from the frames and Δz, the source positions of
   both axes and what the chosen kernel needs — the fused kernel's tables of taps, or the ``grid_sample``
   path's grids, windows and pass order. A plan is a value, kept for calls that repeat its arguments
   (:mod:`lftorch.plan_cache`): :class:`FrameTranslation` keeps its own, :func:`translate` shares
   :data:`PLANS`.
2. **run** (:func:`run_plan`) on a kernel of :mod:`lftorch.kernels`: ``"fused"`` (C++, both passes in one sweep,
   no gradients) wherever no gradient is needed and it is built, else ``"grid_sample"`` (differentiable).

Rays whose source falls outside ``[-0.5, N-0.5] × [-0.5, A-0.5]`` carry no data: they come out 0 and the
mask says so. Inside that band the source position is clamped to the edge samples, never blended with
zeros, so a frame translated onto itself is the identity.
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass
from typing import Callable

import torch
from torch import Tensor, nn

from .checks import (MODES, check_antialias, check_light_field, check_memory, check_mode, check_out, checked_dz,
                     values_visible)
from .frame import Frame
from .kernels import fused
from .kernels.grid import GridPlan, plan_grid, run_grid
from .kernels.output import new_output
from .kernels.taps import TAPS_PER_AXIS
from .plan_cache import PlanCache

__all__ = ["translate", "FrameTranslation", "source_coordinates", "sample_rays", "MODES", "NoSourceRayWarning",
           "SamplingPlan", "plan_translation", "plan_sampling", "run_plan", "choose_kernel", "check_light_field",
           "ray_mask", "KERNELS", "PLANS"]

KERNELS = ("fused", "grid_sample")


class NoSourceRayWarning(UserWarning):
    """A destination frame sees no ray of the source: its output is all zeros (the CLI makes this an error)."""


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
    to_source = _inverse_affine(src, axis).to(dz.device) @ _shear(dz) @ dst.affine(axis, src.z + dz)
    n, a = dst.hogels[axis], dst.directions[axis]
    i = torch.arange(n, dtype=torch.float64, device=dz.device).view(1, n, 1)
    j = torch.arange(a, dtype=torch.float64, device=dz.device).view(1, 1, a)
    rows = to_source[:, :2, :, None, None]  # (B, 2, 3, 1, 1)
    coords = rows[:, :, 0] * i + rows[:, :, 1] * j + rows[:, :, 2]
    return coords[:, 0], coords[:, 1]


def _inverse_affine(frame: Frame, axis: int) -> Tensor:
    """:meth:`Frame.inverse_affine`; inside ``torch.compile``, which cannot trace its host arithmetic, the same
    matrix inverted by graph operations (equal to float64 rounding)."""
    return torch.linalg.inv(frame.affine(axis)) if torch.compiler.is_compiling() else frame.inverse_affine(axis)


def _shear(dz: Tensor) -> Tensor:
    """``(B, 3, 3)`` homogeneous shear ``x -> x - Δz·t`` that carries rays from ``z + Δz`` back to ``z``."""
    zero, one = torch.zeros_like(dz), torch.ones_like(dz)
    rows = [[one, -dz, zero], [zero, one, zero], [zero, zero, one]]
    return torch.stack([torch.stack(row, dim=-1) for row in rows], dim=-2)


@dataclass(frozen=True)
class SamplingPlan:
    """How a call samples a source of ``hogels`` × ``directions`` (``(x, y)`` pairs): built by
    :func:`plan_sampling`, run by :func:`run_plan`.

    ``batch`` is the number of samples the plan holds positions for: the input's batch, or 1 where every sample
    has the same Δz (the plan then serves any batch size). ``dz`` is that Δz where the plan comes from
    :func:`plan_translation` (for messages). Exactly one of ``tables`` (the fused kernel's, built eagerly),
    ``positions`` (the fused kernel inside ``torch.compile``, which builds its tables in the op) and ``grid``
    (the ``grid_sample`` path) is set.
    """

    kernel: str
    mode: str
    hogels: tuple[int, int]
    directions: tuple[int, int]
    out_shape: tuple[int, int]  # (My·Ky, Mx·Kx)
    batch: int
    valid_x: Tensor  # (batch, Mx, Kx) bool
    valid_y: Tensor  # (batch, My, Ky) bool
    tables: fused.FusedTables | None = None
    positions: tuple[Tensor, Tensor, Tensor, Tensor] | None = None
    grid: GridPlan | None = None
    dz: Tensor | None = None

    def blind(self) -> Tensor:
        """``(batch,)`` bool: samples whose output sees no source ray at all."""
        return ~(self.valid_x.flatten(1).any(1) & self.valid_y.flatten(1).any(1))

    @functools.cached_property
    def any_blind(self) -> bool:
        """Whether some sample sees no source ray (:meth:`blind`); worked out once per plan, where values are
        visible (not inside ``torch.compile``)."""
        return bool(self.blind().any())


def choose_kernel(lf: Tensor, *positions: Tensor, kernel: str | None = None) -> str:
    """The kernel for sampling ``lf`` at ``positions``: ``kernel`` if given (``"fused"`` only where it can run),
    else ``"fused"`` wherever no gradient must flow and it is built for ``lf``'s device and dtype, else
    ``"grid_sample"``."""
    if kernel is not None and kernel not in KERNELS:
        raise ValueError(f"kernel must be one of {KERNELS}, got {kernel!r}")
    needs_grad = torch.is_grad_enabled() and any(t.requires_grad for t in (lf, *positions))
    can_fuse = (not needs_grad and lf.device.type == "cpu" and lf.dtype in fused.DTYPES
                and not torch.jit.is_tracing() and fused.available())
    if kernel == "fused" and not can_fuse:
        raise ValueError(f"the fused kernel cannot run here ({lf.dtype} on {lf.device}"
                         f"{', gradients needed' if needs_grad else ''}, or not built); use kernel='grid_sample'")
    return kernel or ("fused" if can_fuse else "grid_sample")


def plan_sampling(hogels: tuple[int, int], directions: tuple[int, int], coords_x: tuple[Tensor, Tensor],
                  coords_y: tuple[Tensor, Tensor], mode: str, *, kernel: str, dtype: torch.dtype, crop: bool = True,
                  order: str | None = None, dz: Tensor | None = None, antialias: int = 1) -> SamplingPlan:
    """Plan sampling a source of ``hogels``/``directions`` at the source positions of both axes.

    Args:
        hogels, directions: the source frame's ``(x, y)`` counts.
        coords_x, coords_y: source ``(i, j)`` indices of each axis, float64 ``(B, M, K)`` (``(B, M·k, K·k)``, the
            sub-rays of each output sample, with ``antialias=k``).
        mode: ``"nearest"``, ``"bilinear"`` or ``"bicubic"``.
        kernel: ``"fused"`` or ``"grid_sample"`` (:func:`choose_kernel`).
        dtype: the light field's dtype.
        crop, order: the ``grid_sample`` path's window and pass order (see :func:`sample_rays`).
        dz: the Δz the positions come from, kept for messages.
        antialias: ``k``: each output sample the mean of its sub-rays with data, folded into the fused kernel's
            tables (the fused kernel only, outside ``torch.compile``).
    """
    (mx, kx), (my, ky) = (s // antialias for s in coords_x[0].shape[1:]), (s // antialias for s in coords_y[0].shape[1:])
    common = dict(mode=mode, hogels=tuple(hogels), directions=tuple(directions), out_shape=(my * ky, mx * kx),
                  batch=coords_x[0].shape[0], dz=dz)
    if antialias > 1 and not (kernel == "fused" and values_visible()):
        raise ValueError("antialias > 1 is planned on the fused kernel outside torch.compile only (translate pools "
                         "the sub-rays of a finer frame elsewhere)")
    if kernel == "fused":
        if not values_visible():  # torch.compile: the tables' sizes depend on the positions' values
            from .kernels.taps import in_band

            return SamplingPlan("fused", **common, valid_x=in_band(*coords_x, hogels[0], directions[0]),
                                valid_y=in_band(*coords_y, hogels[1], directions[1]),
                                positions=(*coords_x, *coords_y))
        tables = fused.build_tables(coords_x, coords_y, hogels, directions, mode, dtype, antialias)
        return SamplingPlan("fused", **common, valid_x=tables.valid_x, valid_y=tables.valid_y, tables=tables)
    compute = torch.promote_types(dtype, torch.float32)
    grid = plan_grid(hogels, directions, coords_x, coords_y, mode, compute, crop=crop, order=order)
    return SamplingPlan("grid_sample", **common, valid_x=grid.pass_x[1], valid_y=grid.pass_y[1], grid=grid)


def plan_translation(src: Frame, dst: Frame, dz: Tensor, mode: str, *, kernel: str, dtype: torch.dtype,
                     crop: bool = True, antialias: int = 1) -> SamplingPlan:
    """The plan of translating ``src`` onto ``dst`` placed at ``src.z + dz`` (float64 ``(B,)``): a pure function of
    the frames and Δz. Where every sample has the same Δz (and it needs no gradient), the plan holds it once and
    serves any batch size. ``antialias``: see :func:`plan_sampling` (the fused kernel only)."""
    if values_visible() and not (torch.is_grad_enabled() and dz.requires_grad) and dz.device.type == "cpu" \
            and dz.numel() > 1 and bool((dz == dz[0]).all()):
        dz = dz[:1]
    fine = _supersampled_frame(dst, antialias)
    coords = [source_coordinates(src, fine, axis, dz) for axis in (0, 1)]
    return plan_sampling(src.hogels, src.directions, *coords, mode, kernel=kernel, dtype=dtype, crop=crop, dz=dz,
                         antialias=antialias)


# The plans :func:`translate` keeps for calls that repeat their frames, Δz, mode, kernel and dtype (a loop over
# images): thread-safe, the 8 least recently used, at most 64 MiB of tables (one Table 5.1 plan takes 0.2 MB).
# ``PLANS.clear()`` forgets them; ``PLANS.size = 0`` stops keeping any.
PLANS = PlanCache(plan_translation, 8, max_bytes=64 << 20)


def run_plan(lf: Tensor, plan: SamplingPlan, *, out: Tensor | None = None,
             memory_budget: int | None = None) -> Tensor:
    """Sample ``lf (B, C, H, W)`` as ``plan`` says; returns ``(B, C, My·Ky, Mx·Kx)`` in ``lf``'s dtype, written into
    ``out`` where given (the fused kernel writes it directly). ``memory_budget``: see :func:`sample_rays`.

    ``lf`` and ``out`` are checked against the plan before any kernel touches them: a clear error, never a read
    or a write out of bounds."""
    if not isinstance(plan, SamplingPlan):
        raise TypeError(f"plan must be a SamplingPlan, got {type(plan).__name__}")
    if not isinstance(lf, Tensor) or lf.ndim != 4 or not lf.is_floating_point():
        raise ValueError(f"lf must be a floating-point tensor (B, C, H, W), got "
                         f"{tuple(lf.shape) if isinstance(lf, Tensor) else type(lf).__name__}")
    (nx, ny), (ax, ay) = plan.hogels, plan.directions
    if tuple(lf.shape[-2:]) != (ny * ay, nx * ax):
        raise ValueError(f"the plan samples a source of {plan.hogels} hogels × {plan.directions} directions, "
                         f"(B, C, {ny * ay}, {nx * ax}); got lf of shape {tuple(lf.shape)}")
    batch, channels = lf.shape[:2]
    if out is not None:
        check_out(out, lf, (batch, channels, *plan.out_shape))
    if plan.batch not in (1, batch):
        raise ValueError(f"a plan for a batch of {plan.batch} cannot sample a batch of {batch}")
    return _run_plan(lf, plan, out, memory_budget, fused.run)


def _run_plan(lf: Tensor, plan: SamplingPlan, out: Tensor | None, memory_budget: int | None,
              run_fused: Callable[..., Tensor]) -> Tensor:
    """:func:`run_plan` after its checks: ``run_fused`` is :func:`fused.run <lftorch.kernels.fused.run>`, or its
    unchecked launch where the caller built the plan for ``lf``'s dtype and checked ``out`` (:func:`translate`)."""
    batch, channels = lf.shape[:2]
    if lf.numel() == 0:  # B = 0 or C = 0: nothing to sample
        result = lf.new_zeros(batch, channels, *plan.out_shape)
    elif plan.tables is not None:
        dense = lf if lf.stride(-1) == 1 else lf.contiguous()  # the kernel reads rows as dense runs
        if out is not None and out.stride(-1) == 1:
            return run_fused(dense, plan.tables, out)
        output, untouched = new_output((batch, channels, *plan.out_shape), lf.dtype)
        result = run_fused(dense, plan.tables, output, fresh=untouched)
    elif plan.positions is not None:
        result = fused.fused_sample(lf, *plan.positions, list(plan.hogels), list(plan.directions), plan.mode)
    else:
        result = run_grid(lf, plan.grid, memory_budget)
    return result if out is None else out.copy_(result)


def sample_rays(
    lf: Tensor, frame: Frame, coords_x: tuple[Tensor, Tensor], coords_y: tuple[Tensor, Tensor], mode: str,
    *, crop: bool = True, order: str | None = None, memory_budget: int | None = None, kernel: str | None = None,
    out: Tensor | None = None,
) -> tuple[Tensor, Tensor, Tensor]:
    """Look rays up in a light field, axis by axis: :func:`plan_sampling` and :func:`run_plan` in one call, behind
    :func:`translate` and ``view.render``.

    Args:
        lf: integral image of ``frame``, ``(B, C, Ny·Ay, Nx·Ax)``, any float dtype: computed in at least float32
            and returned in ``lf``'s dtype.
        frame: its frame.
        coords_x: source ``(i, j)`` indices along x, float64, each ``(B, Mx, Kx)``.
        coords_y: source ``(i, j)`` indices along y, float64, each ``(B, My, Ky)``.
        mode: ``"nearest"``, ``"bilinear"`` or ``"bicubic"``.
        crop: on the ``grid_sample`` path, read only the hogels and directions the rays need (the y-window also
            cuts the planes the x-pass resamples). ``False`` is the straightforward path over the whole source.
        order: on the ``grid_sample`` path, ``"xy"`` (x-pass first) or ``"yx"``; by default the one that moves
            fewer elements.
        memory_budget: on the ``grid_sample`` path, elements the temporaries may take at once besides input and
            output (default: as many as input and output together); beyond it the work runs in chunks.
        kernel: ``"fused"`` or ``"grid_sample"``; by default :func:`choose_kernel`'s choice.
        out: a tensor ``(B, C, My·Ky, Mx·Kx)`` of ``lf``'s dtype to write the result into.

    Returns:
        ``out (B, C, My·Ky, Mx·Kx)`` — the sample for ``(my, ky, mx, kx)`` at row ``my·Ky + ky``, column
        ``mx·Kx + kx`` — and the validity of each axis, ``(B, Mx, Kx)`` and ``(B, My, Ky)`` (bool).
    """
    check_light_field(lf, frame)
    if lf.ndim != 4:
        raise ValueError(f"lf must be (B, C, H, W), got shape {tuple(lf.shape)}")
    shapes = [tuple(t.shape) if isinstance(t, Tensor) else None for t in (*coords_x, *coords_y)]
    if (None in shapes or any(len(s) != 3 for s in shapes) or shapes[0] != shapes[1] or shapes[2] != shapes[3]
            or shapes[0][0] != shapes[2][0] or shapes[0][0] not in (1, lf.shape[0])):
        raise ValueError(f"coords_x and coords_y must be (i, j) tensor pairs (B, M, K) of one shape per axis, with B "
                         f"the light field's {lf.shape[0]} (or 1); got shapes {shapes}")
    kernel = choose_kernel(lf, *coords_x, *coords_y, kernel=kernel)
    plan = plan_sampling(frame.hogels, frame.directions, coords_x, coords_y, mode, kernel=kernel, dtype=lf.dtype,
                         crop=crop, order=order)
    return run_plan(lf, plan, out=out, memory_budget=memory_budget), plan.valid_x, plan.valid_y


def ray_mask(valid_x: Tensor, valid_y: Tensor, batch: int | None = None) -> Tensor:
    """``(B, 1, My·Ky, Mx·Kx)`` bool from the validity of each axis (``(B, Mx, Kx)``, ``(B, My, Ky)``, or a batch of
    1 expanded to ``batch``): a ray has data where both of its axes do."""
    mask = valid_y.flatten(1)[:, None, :, None] & valid_x.flatten(1)[:, None, None, :]
    return mask if batch is None or mask.shape[0] == batch else mask.expand(batch, -1, -1, -1).contiguous()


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
    out: Tensor | None = None,
    kernel: str | None = None,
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
            destinations that sample the source more coarsely. 1 (the default) point-samples; at most 16. The
            fused kernel folds the mean into its taps (``k²`` times the taps per line); the ``grid_sample`` path
            samples the sub-rays on a ``k``-times finer frame and pools them.
        optimize: on the ``grid_sample`` path, read only the part of the source the output needs (``False``: the
            straightforward path over the whole source; both agree to float32 rounding, see the tests).
        memory_limit: bytes the call may allocate (output, mask and temporaries, estimated before any work);
            default: the memory available now (of the tensor's CUDA device, or the machine's). Above it the call
            fails at once with a :class:`MemoryError` giving the figure in GiB; ``math.inf`` skips the check.
        out: a tensor of the output's shape and ``lf``'s dtype to write into (no fresh output; not with autograd).
        kernel: ``"fused"`` or ``"grid_sample"``; by default the fused kernel wherever no gradient is needed
            (:func:`choose_kernel`). Both give the same results to float32 rounding.

    Calls that repeat the frames, Δz's values, mode, kernel and dtype reuse their plan (the fused kernel's tables or
    the ``grid_sample`` grids; :data:`PLANS`, a few kept per process). A fresh output is ``torch.empty``'s, its
    large untouched pages asked for as huge pages (:func:`lftorch.kernels.output.new_output`).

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
    return _translate(lf, src, dst, PLANS.plan, mode=mode, dz=dz, return_mask=return_mask, antialias=antialias,
                      optimize=optimize, memory_limit=memory_limit, out=out, kernel=kernel)


def _translate(lf: Tensor, src: Frame, dst: Frame, planner: Callable[..., SamplingPlan], *, mode: str,
               dz: Tensor | float | None, return_mask: bool, antialias: int, optimize: bool,
               memory_limit: int | None, out: Tensor | None, kernel: str | None) -> Tensor | tuple[Tensor, Tensor]:
    """:func:`translate`, with the plan made by ``planner`` (:func:`plan_translation`'s signature): the function's
    :data:`PLANS`, or a :class:`FrameTranslation`'s own cache."""
    check_mode(mode)
    check_antialias(antialias)
    check_light_field(lf, src)
    unbatched = lf.ndim == 3
    x = lf.unsqueeze(0) if unbatched else lf
    batch = x.shape[0]
    if out is not None:
        check_out(out, lf, (*lf.shape[:-2], *dst.image_shape))
        out = out.unsqueeze(0) if unbatched else out
    dzs, values = checked_dz(dz, src, dst, batch, x.device, copy=False)  # the plan caches keep copies of their own
    visible = values_visible()
    kernel = choose_kernel(x, dzs, kernel=kernel)
    # The fused kernel folds antialiasing into its tables; elsewhere the sub-rays are sampled and pooled.
    pooled = antialias > 1 and not (kernel == "fused" and visible)
    if memory_limit != math.inf and visible:  # a compiled graph would only bake in one answer
        fine = _supersampled_frame(dst, antialias)
        # The fused kernel's temporaries are a row per thread and its tables: per line of the fine frame (k² per
        # output line with antialias=k) its positions and taps, an index and a weight each, held about three
        # times over while the builder merges sub-rays; in elements of 4 bytes.
        taps = TAPS_PER_AXIS[mode] ** 2
        small = (batch * sum(h * a for h, a in zip(fine.hogels, fine.directions)) * (9 * taps + 8)
                 if kernel == "fused" else None)

        def what() -> str:  # the error's words, made only where it is raised
            return f"translate onto {dst.describe()}" + (f" with antialias={antialias}" if antialias > 1 else "")

        check_memory(x, fine if pooled else dst, return_mask or pooled, memory_limit, what, temporaries=small)
    if pooled:  # checked above for the whole call
        image, mask = _supersampled(x, src, dst, antialias, mode=mode, dz=dz, optimize=optimize, kernel=kernel)
        image = image if out is None else out.copy_(image)
    else:
        # (the caches keep point-sampling plans: an antialiased call plans afresh)
        plan = (planner(src, dst, dzs, mode, kernel=kernel, dtype=x.dtype, crop=optimize, values=values)
                if antialias == 1 else
                plan_translation(src, dst, dzs, mode, kernel=kernel, dtype=x.dtype, antialias=antialias))
        # lf and out were checked against src and dst, of which the plan is (for x's dtype)
        image = _run_plan(x, plan, out, None, fused._launch)
        if batch and visible and plan.any_blind:
            warnings.warn(NoSourceRayWarning(
                f"{dst.describe()} sees no ray of the source {src.describe()} at Δz = "
                f"{plan.dz[plan.blind()].tolist()}: the output there is all zeros"), stacklevel=3)
        mask = ray_mask(plan.valid_x, plan.valid_y, batch).to(lf.dtype) if return_mask else None
    if unbatched:
        image, mask = image[0], (None if mask is None else mask[0])
    return (image, mask) if return_mask else image


def _supersampled_frame(dst: Frame, k: int) -> Frame:
    """``dst`` with ``k`` times the hogels and directions per axis: the sub-rays of each output sample."""
    if k == 1:
        return dst
    return dst.replace(hogels=tuple(n * k for n in dst.hogels), directions=tuple(a * k for a in dst.directions))


def _supersampled(lf: Tensor, src: Frame, dst: Frame, k: int, **kwargs) -> tuple[Tensor, Tensor]:
    """:func:`translate` onto ``dst`` with ``k`` times the hogels and directions per axis (the sub-rays of
    each output sample), averaged back over the sub-rays that have data; returns ``(out, mask)``."""
    fine = _supersampled_frame(dst, k)
    out, mask = translate(lf, src, fine, return_mask=True, memory_limit=math.inf, **kwargs)
    (mx, my), (bx, by) = dst.hogels, dst.directions
    lead = out.shape[:-2]
    # fine row (hy·k + sy)·(A'y·k) + ay·k + ty -> (hy, sy, ay, ty); likewise the columns
    def pool(t: Tensor) -> Tensor:
        t = t.reshape(*lead[:-1], t.shape[-3], my, k, by, k, mx, k, bx, k)
        t = t.to(torch.promote_types(t.dtype, torch.float32))
        return t.sum(dim=(-7, -5, -3, -1)).reshape(*lead[:-1], t.shape[-9], my * by, mx * bx)
    count = pool(mask)
    out = (pool(out) / count.clamp(min=1)).to(lf.dtype)
    return out, (count > 0).to(lf.dtype)


class FrameTranslation(nn.Module):
    """:func:`translate` as a module: ``FrameTranslation(src, dst)(lf, dz=None)``.

    The module keeps the plans of its frames (the fused kernel's tables, or the ``grid_sample`` grids) and
    reuses them while Δz stays the same: the default ``dst.z - src.z`` (one plan for every batch size), or
    the values of a ``dz`` tensor on the CPU. Plans are not kept where ``dz`` needs a gradient.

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
        >>> buffer = torch.empty(2, 3, 120, 120)
        >>> op(torch.rand(2, 3, 120, 120), out=buffer) is buffer  # no fresh output, the plan kept
        True
    """

    # Plans kept per module: a few alternating Δz (say, a validation and a training setting) stay cached.
    PLANS_KEPT = 4

    def __init__(self, src: Frame, dst: Frame, mode: str = "bilinear", return_mask: bool = False):
        super().__init__()
        check_mode(mode)
        self.src, self.dst, self.mode, self.return_mask = src, dst, mode, return_mask
        # thread-safe (one module may serve DataLoader threads, a server's), pickled and copied empty
        self._plans = PlanCache(plan_translation, self.PLANS_KEPT)

    def __setstate__(self, state: dict) -> None:
        super().__setstate__(state)
        if not isinstance(self._plans, PlanCache):  # pickled by an lftorch before PlanCache: an empty OrderedDict
            self._plans = PlanCache(plan_translation, self.PLANS_KEPT)

    def forward(self, lf: Tensor, dz: Tensor | None = None, out: Tensor | None = None) -> Tensor | tuple[Tensor, Tensor]:
        planner = self.plan
        if type(self).plan is not FrameTranslation.plan:  # a subclass's plan() of the signature before ``values``
            planner = lambda *args, values=None, **kwargs: self.plan(*args, **kwargs)  # noqa: E731
        return _translate(lf, self.src, self.dst, planner, mode=self.mode, dz=dz, return_mask=self.return_mask,
                          antialias=1, optimize=True, memory_limit=None, out=out, kernel=None)

    def plan(self, src: Frame, dst: Frame, dz: Tensor, mode: str, *, kernel: str, dtype: torch.dtype,
             crop: bool = True, values: tuple[float, ...] | None = None) -> SamplingPlan:
        """:func:`plan_translation`, kept for the next call with the same frames, Δz values, mode, kernel and dtype
        (:meth:`PlanCache.plan <lftorch.plan_cache.PlanCache.plan>`, ``values`` as there)."""
        return self._plans.plan(src, dst, dz, mode, kernel=kernel, dtype=dtype, crop=crop, values=values)

    def extra_repr(self) -> str:
        return f"src={self.src.describe()}, dst={self.dst.describe()}, mode={self.mode!r}"

"""Frame translation: re-sample a light field onto a frame moved along its normal (DESIGN.md §2).

For an output pixel ``(i', j')`` of the destination frame, per axis, the source sample is::

    (i, j, 1) = M_src⁻¹ · Shear(-Δz) · M_dst · (i', j', 1)

an affine map built in float64 (:func:`source_coordinates`). The 4D resampling factors into an x-pass
over the ``(hogel, direction)`` planes of the columns and a y-pass over those of the rows, each one
``torch.nn.functional.grid_sample``; separable interpolation in both passes is exactly 4D
nearest / multilinear / bicubic (tensor-product) interpolation.

Rays whose source falls outside ``[-0.5, N-0.5] × [-0.5, A-0.5]`` carry no data: they come out 0 and the
mask says so. Inside that band the source position is clamped to the edge samples, never blended with
zeros, so a frame translated onto itself is the identity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .frame import Frame

__all__ = ["translate", "FrameTranslation", "source_coordinates", "sample_rays", "MODES"]

MODES = ("nearest", "bilinear", "bicubic")

# Index-space slack when deciding whether a source position lies in the band: the float64 maps carry
# rounding of ~1e-13, and a ray exactly on the band's edge must not flicker in and out.
_BAND_SLACK = 1e-9
# Where rays without data are sent: far enough outside [-1, 1] that zero padding returns exactly 0.
_NO_DATA = -2.0


def _as_dz(dz: Tensor | float | None, src: Frame, dst: Frame, batch: int, device) -> Tensor:
    """Δz per sample as a float64 tensor ``(B,)``; checked to be finite."""
    if dz is None:
        return torch.full((batch,), dst.z - src.z, dtype=torch.float64, device=device)
    dz = torch.as_tensor(dz, device=device)
    if dz.ndim > 1 or (dz.ndim == 1 and dz.shape[0] not in (1, batch)):
        raise ValueError(f"dz must be a scalar or a tensor of shape ({batch},) (one Δz per sample), "
                         f"got shape {tuple(dz.shape)}")
    if not dz.is_floating_point():
        dz = dz.to(torch.float64)
    if not torch.jit.is_tracing() and not bool(torch.isfinite(dz).all()):
        raise ValueError(f"dz must be finite, got {dz.detach().cpu().tolist()}")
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
    """The part of one source axis a pass reads: hogels ``[i0, i1)`` and directions ``[j0, j1)``."""

    i0: int
    i1: int
    j0: int
    j1: int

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


def _axis_grid(i: Tensor, j: Tensor, n: int, a: int, dtype: torch.dtype, mode: str,
               window: _Window | None) -> tuple[Tensor, Tensor, str, _Window]:
    """The ``grid_sample`` grid ``(B, M, K, 2)`` reading source indices ``(i, j)`` (each ``(B, M, K)``) of an
    axis with ``n`` hogels and ``a`` directions; its validity ``(B, M, K)``; the mode to sample it with;
    and the window of the source it reads (the whole axis, or with ``window=None`` the part it needs).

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
        # Round here, in float64 (half to even), so that the float32 grid lands on sample centres and the
        # choice at exact ties does not depend on how the grid was normalised (full source or a window).
        i, j = i.round(), j.round()
    if window is None:
        window = _Window.needed(i, j, valid, n, a, margin=2 if mode == "bicubic" else 1)
    rows, cols = window.i1 - window.i0, window.j1 - window.j0
    # Normalised as grid_sample(align_corners=False) reads them: index k of n -> (k + 0.5) / n * 2 - 1.
    gi = (i.clamp(0, n - 1) - window.i0 + 0.5) * (2.0 / rows) - 1.0
    gj = (j.clamp(0, a - 1) - window.j0 + 0.5) * (2.0 / cols) - 1.0
    no_data = torch.full_like(gi, _NO_DATA)
    grid = torch.stack([torch.where(valid, gj, no_data), torch.where(valid, gi, no_data)], dim=-1)
    return grid.to(dtype), valid, mode, window


def _on_samples(i: Tensor, j: Tensor) -> bool:
    """Whether every position lies within :data:`_BAND_SLACK` of an integer index."""
    return bool(((i - i.round()).abs().max() <= _BAND_SLACK) & ((j - j.round()).abs().max() <= _BAND_SLACK))


def _resample_planes(planes: Tensor, grid: Tensor, valid: Tensor, mode: str) -> Tensor:
    """One separable pass: ``planes (B, K, N, A)`` sampled at ``grid (B, N', A', 2)`` -> ``(B, K, N', A')``."""
    if mode == "bicubic":
        # Cubic taps reach one sample beyond the band; border padding repeats the edge there (never 0),
        # so rays without data are zeroed explicitly.
        out = F.grid_sample(planes, grid, mode=mode, padding_mode="border", align_corners=False)
        return out * valid.unsqueeze(1).to(out.dtype)
    return F.grid_sample(planes, grid, mode=mode, padding_mode="zeros", align_corners=False)


def sample_rays(
    lf: Tensor, frame: Frame, coords_x: tuple[Tensor, Tensor], coords_y: tuple[Tensor, Tensor], mode: str,
    *, crop: bool = True,
) -> tuple[Tensor, Tensor, Tensor]:
    """Look rays up in a light field, axis by axis: the kernel behind :func:`translate` and ``view.render``.

    Args:
        lf: integral image of ``frame``, ``(B, C, Ny·Ay, Nx·Ax)``, float32 or float64.
        frame: its frame.
        coords_x: source ``(i, j)`` indices along x, float64, each ``(B, Mx, Kx)``.
        coords_y: source ``(i, j)`` indices along y, float64, each ``(B, My, Ky)``.
        mode: ``"nearest"``, ``"bilinear"`` or ``"bicubic"``.
        crop: read only the hogels and directions the rays need (the fast path; the y-window also cuts the
            number of planes the x-pass resamples). ``False`` is the straightforward path over the whole source.

    Returns:
        ``out (B, C, My·Ky, Mx·Kx)`` — the sample for ``(my, ky, mx, kx)`` at row ``my·Ky + ky``, column
        ``mx·Kx + kx`` — and the validity of each axis, ``(B, Mx, Kx)`` and ``(B, My, Ky)`` (bool).
    """
    batch, channels = lf.shape[:2]
    (nx, ny), (ax, ay) = frame.hogels, frame.directions
    (mx, kx), (my, ky) = coords_x[0].shape[1:], coords_y[0].shape[1:]
    crop = crop and not torch.jit.is_tracing()  # an exported graph keeps static shapes
    grid_x, valid_x, mode_x, win_x = _axis_grid(*coords_x, nx, ax, lf.dtype, mode, None if crop else _Window.full(nx, ax))
    grid_y, valid_y, mode_y, win_y = _axis_grid(*coords_y, ny, ay, lf.dtype, mode, None if crop else _Window.full(ny, ay))
    cx, bx = win_x.i1 - win_x.i0, win_x.j1 - win_x.j0
    cy, by = win_y.i1 - win_y.i0, win_y.j1 - win_y.j0
    planes = lf.reshape(batch, channels, ny, ay, nx, ax)
    if (cx, bx, cy, by) != (nx, ax, ny, ay):
        planes = planes[:, :, win_y.i0:win_y.i1, win_y.j0:win_y.j1, win_x.i0:win_x.i1, win_x.j0:win_x.j1]
    planes = _resample_planes(planes.reshape(batch, channels * cy * by, cx, bx), grid_x, valid_x, mode_x)
    planes = planes.view(batch, channels, cy, by, mx, kx).permute(0, 1, 4, 5, 2, 3)
    planes = planes.reshape(batch, channels * mx * kx, cy, by)
    planes = _resample_planes(planes, grid_y, valid_y, mode_y)  # (B, C·Mx·Kx, My, Ky)
    out = planes.view(batch, channels, mx, kx, my, ky).permute(0, 1, 4, 5, 2, 3)
    return out.reshape(batch, channels, my * ky, mx * kx), valid_x, valid_y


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
            destinations that sample the source more coarsely. 1 (the default) point-samples.
        optimize: read only the part of the source the output needs (``False``: the straightforward path
            over the whole source; both agree to float32 rounding, see the tests).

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
    if not isinstance(antialias, int) or antialias < 1:
        raise ValueError(f"antialias must be an integer >= 1, got {antialias!r}")
    _check_lf(lf, src)
    if antialias > 1:
        return _supersampled(lf, src, dst, antialias, mode=mode, dz=dz, return_mask=return_mask, optimize=optimize)
    unbatched = lf.ndim == 3
    x = lf.unsqueeze(0) if unbatched else lf
    batch = x.shape[0]
    dzs = _as_dz(dz, src, dst, batch, x.device)
    compute = torch.promote_types(x.dtype, torch.float32)
    coords_x = source_coordinates(src, dst, 0, dzs)
    coords_y = source_coordinates(src, dst, 1, dzs)
    out, valid_x, valid_y = sample_rays(x.to(compute), src, coords_x, coords_y, mode, crop=optimize)
    out = out.to(lf.dtype)
    if unbatched:
        out = out[0]
    if not return_mask:
        return out
    mask = _mask(valid_x, valid_y).to(lf.dtype)
    return out, (mask[0] if unbatched else mask)


def _supersampled(lf: Tensor, src: Frame, dst: Frame, k: int, **kwargs) -> Tensor | tuple[Tensor, Tensor]:
    """:func:`translate` onto ``dst`` with ``k`` times the hogels and directions per axis (the sub-rays of
    each output sample), averaged back over the sub-rays that have data."""
    fine = dst.replace(hogels=tuple(n * k for n in dst.hogels), directions=tuple(a * k for a in dst.directions))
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
    batch = valid_x.shape[0]
    return valid_y.reshape(batch, 1, -1, 1) & valid_x.reshape(batch, 1, 1, -1)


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

"""Integral image ↔ views (sub-aperture images), DESIGN.md §3.

- integral image ``(B, C, Ny·Ay, Nx·Ax)``: pixel ``[hy·Ay + ay, hx·Ax + ax]``, hogel-major;
- views ``(B, C, Ay, Ax, Ny, Nx)``: view ``(ay, ax)`` is the image of one direction.

The batch dimension is optional in both. The two functions are exact inverses (pure reindexing).
"""

from __future__ import annotations

from torch import Tensor

from .frame import Frame

__all__ = ["to_views", "to_integral"]


def to_views(lf: Tensor, frame: Frame) -> Tensor:
    """Integral image ``(..., C, Ny·Ay, Nx·Ax)`` of ``frame`` -> views ``(..., C, Ay, Ax, Ny, Nx)``.

    Example:
        >>> import torch
        >>> f = Frame(hogels=(4, 3), directions=(2, 5), fov_deg=40, size=1)
        >>> to_views(torch.rand(2, 3, 15, 8), f).shape
        torch.Size([2, 3, 5, 2, 3, 4])
    """
    if lf.ndim not in (3, 4) or tuple(lf.shape[-2:]) != frame.image_shape:
        raise ValueError(f"to_views: expected (B, C, {frame.image_shape[0]}, {frame.image_shape[1]}) or "
                         f"(C, ...) for {frame.describe()}, got shape {tuple(lf.shape)}")
    (nx, ny), (ax, ay) = frame.hogels, frame.directions
    lead = lf.shape[:-2]
    d = len(lead)
    return lf.reshape(*lead, ny, ay, nx, ax).permute(*range(d), d + 1, d + 3, d, d + 2)


def to_integral(views: Tensor) -> Tensor:
    """Views ``(..., C, Ay, Ax, Ny, Nx)`` -> integral image ``(..., C, Ny·Ay, Nx·Ax)``."""
    if views.ndim not in (5, 6):
        raise ValueError(f"to_integral: expected views (B, C, Ay, Ax, Ny, Nx) or (C, Ay, Ax, Ny, Nx), "
                         f"got shape {tuple(views.shape)}")
    *lead, ay, ax, ny, nx = views.shape
    d = len(lead)
    return views.permute(*range(d), d + 2, d, d + 3, d + 1).reshape(*lead, ny * ay, nx * ax)

"""Integral image ↔ views ↔ sub-aperture mosaic, and the two orders of views (DESIGN.md §3).

- integral image ``(B, C, Ny·Ay, Nx·Ax)``: pixel ``[hy·Ay + ay, hx·Ax + ax]``, hogel-major;
- views ``(B, C, Ay, Ax, Ny, Nx)``: view ``(ay, ax)`` is the image of one direction;
- mosaic ``(B, C, Ay·Ny, Ax·Nx)``: the views tiled view-major, pixel ``[ay·Ny + hy, ax·Nx + hx]`` — the 2D
  sub-aperture layout that BasicLFSR and DistgSSR train on.

**Orders.** lftorch indexes views by *direction*: a larger index is a larger ray slope. A camera to the right
of (below) another sees each point of the frame with a smaller slope, so in a camera array the direction index
runs against the camera index: direction ``(ay, ax)`` is camera ``(Ay-1-row, Ax-1-col)``. Training codes
(EPINET, LFattNet, BasicLFSR, …) index views in *camera* order — HCI's ``input_Cam000.png`` first, Lytro's view
``(1, 1)`` first. Views and mosaics take the order as an argument: ``"direction"`` (lftorch) or ``"camera"``.
In camera order a disparity (hogels per +1 index) changes sign: HCI's disparity equals lftorch's in direction
order.

The batch dimension is optional everywhere. All functions are pure reindexing and exact inverses.
"""

from __future__ import annotations

from torch import Tensor

from .frame import Frame

__all__ = ["ORDERS", "to_views", "to_integral", "to_mosaic", "from_mosaic"]

ORDERS = ("direction", "camera")


def _in_order(views: Tensor, order: str) -> Tensor:
    """Views ``(..., Ay, Ax, Ny, Nx)`` between direction and camera order (the reversal is its own inverse)."""
    if order not in ORDERS:
        raise ValueError(f"order must be one of {ORDERS}, got {order!r}")
    return views if order == "direction" else views.flip(-4, -3)


def to_views(lf: Tensor, frame: Frame, order: str = "direction") -> Tensor:
    """Integral image ``(..., C, Ny·Ay, Nx·Ax)`` of ``frame`` -> views ``(..., C, Ay, Ax, Ny, Nx)``.

    Args:
        lf: the integral image, with or without a batch dimension.
        frame: its frame.
        order: ``"direction"`` (lftorch's index, the default) or ``"camera"`` (index ``0`` is the first camera:
            HCI's ``input_Cam000``); see the module docstring.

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
    return _in_order(lf.reshape(*lead, ny, ay, nx, ax).permute(*range(d), d + 1, d + 3, d, d + 2), order)


def to_integral(views: Tensor, order: str = "direction") -> Tensor:
    """Views ``(..., C, Ay, Ax, Ny, Nx)`` in ``order`` -> integral image ``(..., C, Ny·Ay, Nx·Ax)``."""
    if views.ndim not in (5, 6):
        raise ValueError(f"to_integral: expected views (B, C, Ay, Ax, Ny, Nx) or (C, Ay, Ax, Ny, Nx), "
                         f"got shape {tuple(views.shape)}")
    views = _in_order(views, order)
    *lead, ay, ax, ny, nx = views.shape
    d = len(lead)
    return views.permute(*range(d), d + 2, d, d + 3, d + 1).reshape(*lead, ny * ay, nx * ax)


def to_mosaic(lf: Tensor, frame: Frame, *, order: str) -> Tensor:
    """Integral image ``(..., C, Ny·Ay, Nx·Ax)`` -> sub-aperture mosaic ``(..., C, Ay·Ny, Ax·Nx)`` in ``order``.

    Tile ``(u, v)`` of the mosaic (rows ``u·Ny … u·Ny+Ny-1``) is view ``(u, v)`` in that order; BasicLFSR's
    ``'u v h w -> (u h) (v w)'`` with ``order="camera"``.

    Example:
        >>> import torch
        >>> f = Frame(hogels=(4, 3), directions=(2, 5), fov_deg=40, size=1)
        >>> lf = torch.rand(1, 15, 8)
        >>> mosaic = to_mosaic(lf, f, order="camera")
        >>> mosaic.shape
        torch.Size([1, 15, 8])
        >>> bool((mosaic[:, 0:3, 0:4] == to_views(lf, f)[:, 4, 1]).all())   # camera (0, 0) = direction (4, 1)
        True
    """
    views = to_views(lf, frame, order)
    *lead, ay, ax, ny, nx = views.shape
    d = len(lead)
    return views.permute(*range(d), d, d + 2, d + 1, d + 3).reshape(*lead, ay * ny, ax * nx)


def from_mosaic(mosaic: Tensor, frame: Frame, *, order: str) -> Tensor:
    """Sub-aperture mosaic ``(..., C, Ay·Ny, Ax·Nx)`` in ``order`` -> integral image of ``frame``."""
    (nx, ny), (ax, ay) = frame.hogels, frame.directions
    if mosaic.ndim not in (3, 4) or tuple(mosaic.shape[-2:]) != frame.image_shape:
        raise ValueError(f"from_mosaic: expected (B, C, {ay}·{ny}, {ax}·{nx}) or (C, ...) for {frame.describe()}, "
                         f"got shape {tuple(mosaic.shape)}")
    lead = mosaic.shape[:-2]
    d = len(lead)
    views = mosaic.reshape(*lead, ay, ny, ax, nx).permute(*range(d), d, d + 2, d + 1, d + 3)
    return to_integral(views, order)

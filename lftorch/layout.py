"""Integral image ↔ views ↔ sub-aperture mosaic, and the two orders of views (index semantics below).

- integral image ``(B, C, Ny·Ay, Nx·Ax)``: pixel ``[hy·Ay + ay, hx·Ax + ax]``, hogel-major;
- views ``(B, C, Ay, Ax, Ny, Nx)``: view ``(ay, ax)`` is the image of one direction;
- mosaic ``(B, C, Ay·Ny, Ax·Nx)``: the views tiled view-major, pixel ``[ay·Ny + hy, ax·Nx + hx]`` — the 2D
  sub-aperture layout that BasicLFSR and DistgSSR train on.

**Orders.** lftorch indexes views by *direction*: a larger index is a larger ray slope. A camera to the right
of (below) another sees each point of the frame with a smaller slope, so in a camera array the direction index
runs against the camera index: direction ``(ay, ax)`` is camera ``(Ay-1-row, Ax-1-col)``. Training codes
(EPINET, LFattNet, BasicLFSR, …) index views in *camera* order — HCI's ``input_Cam000.png`` first, Lytro's view
``(1, 1)`` first. In camera order a disparity (hogels per +1 index) changes sign: HCI's disparity equals
lftorch's in direction order.

**The order travels with the frame.** A light field read in camera order (``read_hci(..., order="camera")``)
has a frame with ``flip_directions``: its direction index already runs the cameras' way (:func:`frame_order`).
Views and mosaics take ``order`` as the order *wanted*: ``"direction"``, ``"camera"``, or ``None`` (the
frame's own, no reordering); each axis is reversed only where the frame's order differs from it, so no call
can apply an order twice.

The batch dimension is optional everywhere. All functions are pure reindexing and exact inverses.
"""

from __future__ import annotations

from torch import Tensor

from .frame import Frame

__all__ = ["ORDERS", "frame_order", "to_views", "to_integral", "to_mosaic", "from_mosaic"]

ORDERS = ("direction", "camera")


def frame_order(frame: Frame | None) -> tuple[str, str]:
    """The order of ``frame``'s direction index per axis ``(x, y)``: ``"camera"`` where it grows towards smaller
    slopes (``flip_directions``), else ``"direction"``; ``None`` stands for a frame in direction order."""
    if frame is None:
        return ("direction", "direction")
    return tuple("camera" if flip else "direction" for flip in frame.flip_directions)


def _reorder(views: Tensor, have: tuple[str, str], want: tuple[str, str]) -> Tensor:
    """Views ``(..., Ay, Ax, Ny, Nx)`` whose axes are in orders ``have`` ``(x, y)``, put in orders ``want``: each
    axis reversed where the two differ (a reversal is its own inverse)."""
    for name in (*have, *want):
        if name not in ORDERS:
            raise ValueError(f"order must be one of {ORDERS} or None, got {name!r}")
    dims = [dim for dim, mine, wanted in ((-3, have[0], want[0]), (-4, have[1], want[1])) if mine != wanted]
    return views.flip(dims) if dims else views


def to_views(lf: Tensor, frame: Frame, order: str | None = None) -> Tensor:
    """Integral image ``(..., C, Ny·Ay, Nx·Ax)`` of ``frame`` -> views ``(..., C, Ay, Ax, Ny, Nx)``.

    Args:
        lf: the integral image, with or without a batch dimension.
        frame: its frame; its direction order (:func:`frame_order`) says how ``lf`` is indexed.
        order: the order of the views returned: ``None`` (the frame's own, the default), ``"direction"``
            (lftorch's index) or ``"camera"`` (index ``0`` is the first camera: HCI's ``input_Cam000``),
            whatever order the frame has; see the module docstring.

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
    views = lf.reshape(*lead, ny, ay, nx, ax).permute(*range(d), d + 1, d + 3, d, d + 2)
    return views if order is None else _reorder(views, frame_order(frame), (order, order))


def to_integral(views: Tensor, order: str | None = None, *, frame: Frame | None = None) -> Tensor:
    """Views ``(..., C, Ay, Ax, Ny, Nx)`` in ``order`` -> integral image ``(..., C, Ny·Ay, Nx·Ax)`` of ``frame``.

    Args:
        views: the views, with or without a batch dimension.
        order: their order, ``"direction"`` or ``"camera"``; ``None``: already in the frame's order.
        frame: the frame of the integral image returned: its direction order (:func:`frame_order`) is the one
            the result is laid out in, and its counts are checked; ``None``: direction order.
    """
    if views.ndim not in (5, 6):
        raise ValueError(f"to_integral: expected views (B, C, Ay, Ax, Ny, Nx) or (C, Ay, Ax, Ny, Nx), "
                         f"got shape {tuple(views.shape)}")
    if frame is not None and tuple(views.shape[-4:]) != (*frame.directions[::-1], *frame.hogels[::-1]):
        raise ValueError(f"to_integral: views of shape {tuple(views.shape)} are not (…, Ay, Ax, Ny, Nx) = (…, "
                         f"{frame.directions[1]}, {frame.directions[0]}, {frame.hogels[1]}, {frame.hogels[0]}) of "
                         f"the {frame.describe()}")
    if order is not None:  # from ``order`` to the frame's: each axis reversed where they differ
        views = _reorder(views, (order, order), frame_order(frame))
    *lead, ay, ax, ny, nx = views.shape
    d = len(lead)
    return views.permute(*range(d), d + 2, d, d + 3, d + 1).reshape(*lead, ny * ay, nx * ax)


def to_mosaic(lf: Tensor, frame: Frame, *, order: str | None) -> Tensor:
    """Integral image ``(..., C, Ny·Ay, Nx·Ax)`` -> sub-aperture mosaic ``(..., C, Ay·Ny, Ax·Nx)`` in ``order``
    (``"direction"``, ``"camera"``, or ``None``: the frame's own; the frame's order is honoured, as in
    :func:`to_views`).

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


def from_mosaic(mosaic: Tensor, frame: Frame, *, order: str | None) -> Tensor:
    """Sub-aperture mosaic ``(..., C, Ay·Ny, Ax·Nx)`` in ``order`` -> integral image of ``frame``, laid out in the
    frame's order (``None``: the mosaic is in it already)."""
    (nx, ny), (ax, ay) = frame.hogels, frame.directions
    if mosaic.ndim not in (3, 4) or tuple(mosaic.shape[-2:]) != frame.image_shape:
        raise ValueError(f"from_mosaic: expected (B, C, {ay}·{ny}, {ax}·{nx}) or (C, ...) for {frame.describe()}, "
                         f"got shape {tuple(mosaic.shape)}")
    lead = mosaic.shape[:-2]
    d = len(lead)
    views = mosaic.reshape(*lead, ay, ny, ax, nx).permute(*range(d), d, d + 2, d + 1, d + 3)
    return to_integral(views, order, frame=frame)

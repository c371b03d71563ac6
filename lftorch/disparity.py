"""Disparity under a change of frame: how far a scene point's image moves per direction step, and how that changes
when the frame moves (the label geometry of refocusing; :mod:`lftorch.augment` and :mod:`lftorch.plan` use it).

**Disparity** is lftorch's: how many hogels a point's image moves from one direction to the next (+1 in direction
index) along an axis. It depends only on the frame's affine map (:meth:`Frame.affine`) and the point's depth, so it
lives with the frame; it equals the HCI benchmark's on a frame read in direction order and is its negative in
camera order (``flip_directions``).
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor

from .frame import Frame

__all__ = ["disparity", "disparity_shift", "translated_disparity"]


def disparity(frame: Frame, z_point: Tensor | float, axis: int = 0, z: Tensor | float | None = None) -> Tensor:
    """Disparity of a scene point at depth ``z_point`` on ``frame``: how many hogels its image moves from one
    direction to the next (``+1`` in direction index) along ``axis``.

    With the axis' map ``x = x0 + a·i + b·j``, ``t = t0 + c·i + d·j`` (:meth:`Frame.affine`) a point at distance
    ``s = z_point - z`` is seen where ``x + t·s`` is constant, so ``di/dj = -(b + d·s) / (a + c·s)``: for a
    parallel frame ``-Δt·s/p``, for one converging on ``z_c`` that times ``(z_c - z)/(z_c - z_point)``.
    ``z`` overrides the frame's position (a tensor broadcasts against ``z_point``).
    """
    z = frame.z if z is None else z
    m = frame.affine(axis, z)
    s = torch.as_tensor(z_point, dtype=torch.float64) - torch.as_tensor(z, dtype=torch.float64)
    return -(m[..., 0, 1] + m[..., 1, 1] * s) / (m[..., 0, 0] + m[..., 1, 0] * s)


def disparity_shift(frame: Frame, dz: Tensor | float, z_point: Tensor | float | None = None) -> Tensor:
    """How much translating ``frame`` by ``dz`` changes a disparity (:func:`disparity`): ``(..., 2)`` for (x, y).

    For a parallel frame it is ``dz·Δt/p`` whatever the depth. A convergent frame's change depends on the point's
    depth, which must then be given as ``z_point`` (broadcast against ``dz``); :func:`translated_disparity`
    finds it from the disparity itself.
    """
    dz = torch.as_tensor(dz, dtype=torch.float64)
    if any(zc is not None for zc in frame.convergence_z) and z_point is None:
        raise ValueError("disparity_shift: a convergent frame's disparity change depends on depth; pass z_point "
                         "or use translated_disparity")
    z_point = torch.zeros(()) if z_point is None else z_point  # any depth: a parallel frame's shift is uniform
    return torch.stack([disparity(frame, z_point, axis, frame.z + dz) - disparity(frame, z_point, axis)
                        for axis in (0, 1)], dim=-1)


def translated_disparity(src: Frame, disparity: Tensor, dst: Frame | Sequence[Frame], axis: int = 0) -> Tensor:
    """The disparity on ``dst`` (``src`` moved, e.g. ``src.moved(dz, keep=…)``) of the points that have
    ``disparity`` on ``src``.

    Exact for parallel and convergent frames: the point's depth follows from its disparity (``s = -(b + D·a) /
    (D·c + d)`` with ``src``'s map, see :func:`disparity`) and ``dst``'s map gives the new one. Written as one
    ratio of terms linear in ``D``, it stays finite for points at infinity.

    Args:
        src: the frame the disparities are measured on.
        disparity: ``(B, ...)`` (any shape for a single ``dst``).
        dst: the frame to measure on, or one per sample.
        axis: the axis the disparities are measured along.

    Returns:
        the disparities on ``dst``, float64, shaped as ``disparity``.

    Example:
        >>> f = Frame(hogels=8, directions=5, fov_deg=20, size=1.0)            # parallel: a uniform shift
        >>> d = translated_disparity(f, torch.tensor([0.0, 1.0]), f.replace(z=0.5))
        >>> torch.allclose(d - torch.tensor([0.0, 1.0]), disparity_shift(f, 0.5)[0])
        True
    """
    d = disparity.double()
    dsts = [dst] if isinstance(dst, Frame) else list(dst)
    new = torch.stack([f.affine(axis) for f in dsts]).to(d.device)  # (B, 3, 3)
    dz = torch.tensor([f.z - src.z for f in dsts], dtype=torch.float64, device=d.device)
    if not isinstance(dst, Frame):
        if len(dsts) != d.shape[0]:
            raise ValueError(f"translated_disparity: {len(dsts)} frames for a batch of {d.shape[0]}")
        new, dz = new.reshape(-1, *([1] * (d.ndim - 1)), 3, 3), dz.reshape(-1, *([1] * (d.ndim - 1)))
    else:
        new, dz = new[0], dz[0]
    a, b, c, e = src.affine(axis).to(d.device)[:2, :2].reshape(4)
    na, nb, nc, ne = new[..., 0, 0], new[..., 0, 1], new[..., 1, 0], new[..., 1, 1]
    num, den = -(b + d * a), d * c + e  # the point's distance from src is num / den ...
    moved = num - dz * den  # ... and from dst, times den
    return -(nb * den + ne * moved) / (na * den + nc * moved)

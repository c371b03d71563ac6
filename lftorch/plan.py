"""Model only what a scene requires: depth of field and frame placement (shared/DESIGN.md §6).

A frame with hogel pitch ``p = W/N`` and angular step ``Δt = 2·tan(fov/2)/A`` keeps full spatial resolution
for scene points within ``|z_point − z| ≤ p/Δt``. A scene spanning ``[z_near, z_far]`` is therefore kept at
full detail by a frame at the middle of the range with only ``A = ceil((z_far − z_near)·tan(fov/2)/p)``
directions per axis; left at a capture plane far from the scene it needs many more.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from .frame import Frame
from .scene import Scene

__all__ = ["depth_of_field", "frame_for_depth", "depth_range", "frame_for_depth_map", "frame_for_disparity",
           "frame_for_scene", "pixel_count"]


def depth_of_field(frame: Frame) -> tuple[float, float]:
    """``(z_near, z_far)``: where ``frame`` keeps full spatial resolution on both axes."""
    return frame.depth_of_field


def frame_for_depth(frame: Frame, z_near: float, z_far: float) -> Frame:
    """The frame that keeps a scene in ``[z_near, z_far]`` at full detail with the fewest directions.

    Same hogels, size, fov and centre as ``frame`` (and the same convergence point, if any); ``z`` at the
    middle of the range; per axis ``max(1, ceil((z_far − z_near)·tan(fov/2)/pitch))`` directions.
    """
    if not (math.isfinite(z_near) and math.isfinite(z_far)) or z_near > z_far:
        raise ValueError(f"need finite z_near <= z_far, got {z_near}, {z_far}")
    span = z_far - z_near
    # a hair of slack so that a span that is an exact multiple of the pitch does not round up
    directions = tuple(max(1, math.ceil(span * t / p - 1e-9)) for t, p in zip(frame.slope_range, frame.hogel_pitch))
    return frame.replace(z=(z_near + z_far) / 2, directions=directions)


def depth_range(depth: Tensor, percentiles: tuple[float, float] = (1.0, 99.0)) -> tuple[float, float]:
    """A robust ``(z_near, z_far)`` of a depth map: the given percentiles of its finite values."""
    values = torch.as_tensor(depth, dtype=torch.float64).flatten()
    values = values[torch.isfinite(values)]
    if values.numel() == 0:
        raise ValueError("the depth map has no finite value")
    lo, hi = torch.quantile(values, torch.tensor([p / 100 for p in percentiles], dtype=torch.float64)).tolist()
    return lo, hi


def frame_for_depth_map(frame: Frame, depth: Tensor, percentiles: tuple[float, float] = (1.0, 99.0)) -> Frame:
    """:func:`frame_for_depth` for the robust range (:func:`depth_range`) of a depth map."""
    return frame_for_depth(frame, *depth_range(depth, percentiles))


def frame_for_disparity(frame: Frame, disparity: Tensor, params: dict,
                        percentiles: tuple[float, float] = (1.0, 99.0)) -> Frame:
    """:func:`frame_for_depth_map` for an HCI benchmark disparity map (``params`` from ``parameters.cfg``)."""
    from .data import hci_disparity_to_depth

    return frame_for_depth_map(frame, hci_disparity_to_depth(torch.as_tensor(disparity, dtype=torch.float64),
                                                             params), percentiles)


def frame_for_scene(frame: Frame, scene: Scene) -> Frame:
    """:func:`frame_for_depth` for the depth range of an analytic scene's rectangles."""
    return frame_for_depth(frame, *scene.depth_range)


def pixel_count(frame: Frame) -> int:
    """Samples of one channel of ``frame``'s light field: ``Nx·Ny·Ax·Ay``."""
    return math.prod(frame.hogels) * math.prod(frame.directions)

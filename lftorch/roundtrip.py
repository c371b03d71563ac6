"""What a reduced frame keeps of a dense light field: translate onto it and back, and score the difference.

The dense light field is its own ground truth: a frame with fewer directions (or hogels) at another plane
keeps what survives the round trip ``dense -> reduced -> dense``. Rays the reduced frame cannot carry back
(no data on the way there, or on the way back) are not scored: the mask of the first translation travels
with the light field as one more channel, and a ray counts only where both masks are whole. The score is
PSNR over all views at once, optionally with a border of each view cut (the views' edges see past the
reduced frame's hogels).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from .frame import Frame, crop_light_field
from .metrics import psnr_of_mse
from .depth_translation import depth_translate
from .translation import translate

__all__ = ["round_trip", "round_trip_psnr"]

# A ray's composed mask is whole where every interpolation tap had data; rounding leaves it a hair below 1.
_WHOLE = 1 - 1e-4


def round_trip(lf: Tensor, frame: Frame, reduced: Frame, *, mode: str = "bilinear",
               back_onto: Frame | None = None, disparity: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """``lf`` on ``frame`` translated onto ``reduced`` and back.

    Args:
        lf: integral image ``(C, H, W)`` of ``frame``.
        frame: its frame.
        reduced: the frame to keep it on.
        mode: interpolation both ways.
        back_onto: the frame to come back onto, by default ``frame`` (e.g. a crop of it: :meth:`Frame.crop`).
        disparity: the scene's disparity on ``frame``'s centre view, ``(Ny, Nx)`` or ``(1, 1, Ny, Nx)``: the way
            back is then depth-guided (:func:`lftorch.depth_translation.depth_translate`), the way there planar.

    Returns:
        ``(back (C, H', W'), mask (1, H', W') bool)``: the light field as ``reduced`` gives it back, and where
        each ray had data both ways.
    """
    if lf.ndim != 3:
        raise ValueError(f"round_trip takes one integral image (C, H, W), got shape {tuple(lf.shape)}")
    there, there_mask = translate(lf, frame, reduced, mode=mode, return_mask=True)
    stacked, onto = torch.cat([there, there_mask]), back_onto or frame
    if disparity is None:
        back, back_mask = translate(stacked, reduced, onto, mode=mode, return_mask=True)
        return back[:-1], (back_mask > 0) & (back[-1:] >= _WHOLE)
    # depth-guided: a ray that comes back without data is 0 in every channel, the mask's too
    back = depth_translate(stacked, reduced, onto, disparity, frame, mode=mode)
    return back[:-1], back[-1:] >= _WHOLE


def round_trip_psnr(lf: Tensor, frame: Frame, reduced: Frame, *, border: int = 0, mode: str = "bilinear",
                    peak: float = 1.0, views: tuple[int, int, int, int] | None = None,
                    disparity: Tensor | None = None) -> float:
    """PSNR (dB) of :func:`round_trip` against ``lf`` itself, over all views and the rays with data.

    Args:
        lf, frame, reduced, mode: as for :func:`round_trip`.
        border: hogels cut from each side of every view before scoring.
        peak: the signal's peak value.
        views: score only these views, a window ``(x0, x1, y0, y1)`` of direction indices (half-open), which
            costs that fraction of the way back.
        disparity: the scene's disparity on ``frame``'s centre view: a depth-guided way back (:func:`round_trip`).

    Example:
        >>> f = Frame(hogels=16, directions=4, fov_deg=20, size=4.0, z=5.0, convergence=0.0)
        >>> lf = torch.rand(1, *f.image_shape)
        >>> round_trip_psnr(lf, f, f) == math.inf  # onto itself and back: nothing lost
        True
    """
    (nx, ny), (ax, ay) = frame.hogels, frame.directions
    if 2 * border >= min(nx, ny):
        raise ValueError(f"a border of {border} hogels leaves nothing of the {nx}×{ny} views")
    dense, onto = (lf, frame) if views is None else crop_light_field(lf, frame, directions=views)
    back, mask = round_trip(lf, frame, reduced, mode=mode, back_onto=onto, disparity=disparity)
    (ax, ay) = onto.directions
    # in the integral layout, row hy·Ay + ay holds hogel row hy: the border is a band of whole hogels
    inside = lambda n, a: ((torch.arange(n * a, device=lf.device) // a - border) % n) < n - 2 * border  # noqa: E731
    weight = mask[0] & inside(ny, ay)[:, None] & inside(nx, ax)[None, :]
    count = int(weight.sum()) * lf.shape[0]
    if count == 0:
        raise ValueError(f"no ray survives the round trip onto {reduced.describe()} (border {border})")
    err = float(torch.where(weight, (back - dense).square_(), 0.0).sum(dtype=torch.float64)) / count
    return psnr_of_mse(err, peak)

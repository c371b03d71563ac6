"""plan.depth_of_field against the disparity itself, on every kind of frame: the depths it returns are exactly
those where |disparity| <= 1 hogel on both axes, next to the depth of zero disparity.

Before, a frame whose own plane sees a disparity above one hogel (|b| > |a| in its map, as a calibrated plenoptic
frame) got an interval where the disparity was up to 188 hogels: the README's Lytro F01 frame among them.
"""

import math
from pathlib import Path

import numpy as np
import pytest
import torch

import reference
from lftorch import Frame
from lftorch.augment import disparity
from lftorch.plan import depth_of_field

LYTRO = Path("../shared/data/lytro/IMG_0001/CalInfo.json")


def _worst(frame: Frame, z) -> float:
    """The larger |disparity| of the two axes at depth(s) z."""
    z = torch.as_tensor(z, dtype=torch.float64)
    return float(torch.stack([disparity(frame, z, axis).abs() for axis in (0, 1)]).amax())


def _check(frame: Frame) -> None:
    near, far = depth_of_field(frame)
    assert near < far
    lo = near if math.isfinite(near) else far - 1e3 if math.isfinite(far) else frame.z - 1e3
    hi = far if math.isfinite(far) else lo + 1e3 + abs(lo)
    inside = torch.linspace(lo, hi, 2001, dtype=torch.float64)[1:-1]
    assert _worst(frame, inside) <= 1 + 1e-9
    for edge, outward in ((near, -1), (far, 1)):  # a boundary is where one axis reaches 1 hogel, and beyond it more
        if math.isfinite(edge):
            assert _worst(frame, edge) == pytest.approx(1, abs=1e-9)
            step = 1e-6 * max(1.0, abs(edge - frame.z))
            assert _worst(frame, edge + outward * step) > 1


@pytest.mark.skipif(not LYTRO.exists(), reason=f"{LYTRO} (shared/data) is not here")
def test_the_lytro_frame():
    from lftorch.lftoolbox import read_calinfo

    frame = Frame.from_lftoolbox(read_calinfo(LYTRO), hogels=(379, 379), directions=(11, 11))
    assert _worst(frame, frame.z) > 1  # its own plane is far from full detail: the case that was wrong
    _check(frame)


@pytest.mark.parametrize("seed", range(40))
def test_random_general_frames(seed):
    rng = np.random.default_rng(seed)
    frame = reference.random_general_frame(rng, z=float(rng.uniform(-2, 2)))
    try:
        near, far = depth_of_field(frame)
    except ValueError as exc:  # no depth at full detail on both axes: then truly none
        assert "no depth keeps both axes" in str(exc)
        grid = torch.linspace(frame.z - 50, frame.z + 50, 20001, dtype=torch.float64)
        per_depth = torch.stack([disparity(frame, grid, axis).abs() for axis in (0, 1)]).amax(0)
        assert float(per_depth.min()) > 1 - 1e-9  # truly no depth where both axes are within a hogel
        return
    _check(frame)


@pytest.mark.parametrize("convergence", [None, -6.0, 9.0])
def test_parallel_and_convergent_frames_keep_their_closed_forms(convergence):
    frame = Frame(hogels=(40, 30), directions=(7, 5), fov_deg=(20, 14), size=(4.0, 3.0), z=1.0,
                  convergence=convergence)
    near, far = depth_of_field(frame)
    if convergence is None:  # z ± p/Δt, the tighter axis
        reach = min(frame.full_resolution_depth)
        assert (near, far) == pytest.approx((frame.z - reach, frame.z + reach), rel=1e-12)
    _check(frame)

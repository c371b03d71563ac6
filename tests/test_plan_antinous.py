"""Planning on a real capture (HCI antinous, issue 13): the planners against a sweep of planes.

The suite runs on a small version (the central 256×256 pixels of every view, averaged 2×2: 128×128 hogels,
all 81 cameras); the full-size check of the issue's figures is marked slow.
"""

import numpy as np
import pytest
import torch

from lftorch.augment import disparity
from lftorch.data import hci_disparity_to_depth, read_hci, read_hci_parameters, read_pfm
from lftorch.frame import crop_light_field
from lftorch.layout import to_integral, to_views
from lftorch.plan import (frame_for_depth_map, frame_for_disparity, frame_for_light_field, plane_at_disparity,
                          reduced_frame)
from lftorch.roundtrip import round_trip_psnr
from test_data import HCI, needs_data

pytestmark = needs_data


def _halved(lf, frame, disparity_map):
    """Every view and the disparity map averaged 2×2: a frame with half the hogels over the same plane."""
    (nx, ny), (ax, ay) = frame.hogels, frame.directions
    views = torch.nn.functional.avg_pool2d(to_views(lf, frame).reshape(-1, ny, nx), 2)
    small = frame.replace(hogels=(nx // 2, ny // 2))
    lf = to_integral(views.reshape(lf.shape[0], ay, ax, ny // 2, nx // 2))
    return lf, small, torch.nn.functional.avg_pool2d(disparity_map[None, None].double(), 2)[0, 0]


@pytest.fixture(scope="module")
def small_antinous():
    lf, frame = read_hci(HCI)
    params = read_hci_parameters(HCI / "parameters.cfg")
    gt = read_pfm(HCI / "gt_disp_lowres.pfm")
    lf, frame = crop_light_field(lf, frame, hogels=(128, 384, 128, 384))
    lf, small, gt = _halved(lf.contiguous(), frame, gt[128:384, 128:384])
    # the benchmark's disparity is in full-size pixels; as depth it holds at any scale
    return lf, small, hci_disparity_to_depth(gt, params)


def _sweep(lf, frame, directions, values, border):
    """Round-trip PSNR of the planes at these disparities of ``frame``, directions kept on the cameras."""
    out = []
    for value in values:
        reduced = reduced_frame(frame, plane_at_disparity(frame, value), directions)
        out.append(round_trip_psnr(lf, frame, reduced, border=border))
    return out


@pytest.fixture(scope="module")
def sweep_of_3(small_antinous):
    lf, frame, _ = small_antinous
    return _sweep(lf, frame, 3, np.linspace(-2, 2, 25), BORDER)


BORDER = 8


def test_light_field_planner_against_a_sweep(small_antinous, sweep_of_3):
    lf, frame, _ = small_antinous
    best = max(sweep_of_3)
    at_capture = round_trip_psnr(lf, frame, frame.replace(directions=3), border=BORDER)
    assert best > at_capture + 2  # where the frame sits matters on this scene ...
    from_lf = frame_for_light_field(lf, frame, directions=3, border=BORDER)
    assert from_lf.directions == (3, 3)
    assert round_trip_psnr(lf, frame, from_lf, border=BORDER) > best - 0.5  # ... and the planner finds it


def test_depth_map_planner_against_a_sweep(small_antinous, sweep_of_3):
    lf, frame, depth = small_antinous
    from_depth = frame_for_depth_map(frame, depth, directions=3, image=to_views(lf, frame)[:, 4, 4])
    assert round_trip_psnr(lf, frame, from_depth, border=BORDER) > max(sweep_of_3) - 1.5
    # most texture sits nearer than the middle of the depth range: the planned plane is in front of it
    middle = (float(disparity(frame, depth.max())) + float(disparity(frame, depth.min()))) / 2
    assert float(disparity(frame, from_depth.z)) > middle + 0.5


def test_a_target_needs_no_more_directions_than_a_sweep(small_antinous):
    lf, frame, _ = small_antinous
    target = 33.0
    planned = frame_for_light_field(lf, frame, psnr=target, border=BORDER)
    assert round_trip_psnr(lf, frame, planned, border=BORDER) >= target
    count = planned.directions[0]
    assert count > 1 and max(_sweep(lf, frame, count - 1, np.linspace(-2, 2, 13), BORDER)) < target


@pytest.mark.slow
def test_issue_13_figures_on_the_full_capture():
    """The issue's criteria on the 512×512×9×9 capture, 3×3 budget, 32 px border, a 25-plane sweep (minutes)."""
    lf, frame = read_hci(HCI)
    params = read_hci_parameters(HCI / "parameters.cfg")
    gt = read_pfm(HCI / "gt_disp_lowres.pfm")
    planes = np.linspace(-3, 3, 25)
    best = max(_sweep(lf, frame, 3, planes, 32))
    from_lf = frame_for_light_field(lf, frame, directions=3, border=32)
    assert round_trip_psnr(lf, frame, from_lf, border=32) > best - 0.5
    from_disparity = frame_for_disparity(frame, gt, params, directions=3, image=to_views(lf, frame)[:, 4, 4])
    assert round_trip_psnr(lf, frame, from_disparity, border=32) > best - 1.5
    planned = frame_for_light_field(lf, frame, psnr=33.0, border=32)
    fewer = planned.directions[0] - 1  # a sweep needs at least as many (13 planes: 1×1 stays ~3 dB short)
    assert fewer == 0 or max(_sweep(lf, frame, fewer, np.linspace(-3, 3, 13), 32)) < 33.0

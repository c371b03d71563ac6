"""The round trip onto a reduced frame and back: which rays are scored, and the score itself."""

import numpy as np
import pytest
import torch

from lftorch import Frame
from lftorch.frame import crop_light_field
from lftorch.layout import to_views
from lftorch.metrics import psnr
from lftorch.roundtrip import round_trip, round_trip_psnr
from reference import source_index

CAPTURE = Frame(hogels=(12, 10), directions=(5, 4), fov_deg=(12, 10), size=(6.0, 5.0), z=10.0, convergence=0.0)
# farther away, 3×2 directions on the same cameras, a smaller window: some rays have no data one way or the other
REDUCED = CAPTURE.moved(2.3, keep="convergence").replace(directions=(3, 2), size=(5.0, 4.6), center=(0.4, -0.2))


def _reference_mask() -> np.ndarray:
    """Where a ray of CAPTURE has data after the trip, from §2's formulas: per axis, its source on REDUCED lies in
    the band and every interpolation tap there had data from CAPTURE."""
    axes = []
    for axis in (0, 1):
        there_i, there_j = source_index(CAPTURE, REDUCED, axis, REDUCED.z - CAPTURE.z)
        n, a = CAPTURE.hogels[axis], CAPTURE.directions[axis]
        had_data = (there_i >= -0.5) & (there_i <= n - 0.5) & (there_j >= -0.5) & (there_j <= a - 0.5)
        back_i, back_j = source_index(REDUCED, CAPTURE, axis, CAPTURE.z - REDUCED.z)
        m, b = REDUCED.hogels[axis], REDUCED.directions[axis]
        valid = (back_i >= -0.5) & (back_i <= m - 0.5) & (back_j >= -0.5) & (back_j <= b - 0.5)
        taps = lambda u, size: {int(np.floor(u)), int(np.ceil(u))} if 0 < u < size - 1 else {  # noqa: E731
            int(np.clip(np.rint(u), 0, size - 1))}
        for index in np.ndindex(valid.shape):
            if valid[index]:
                valid[index] = all(had_data[ti, tj] for ti in taps(back_i[index], m) for tj in taps(back_j[index], b))
        axes.append(valid.reshape(-1))  # hogel-major: integral-image column / row order
    return axes[1][:, None] & axes[0][None, :]


def test_rays_without_data_either_way_are_not_scored():
    lf = torch.full((2, *CAPTURE.image_shape), 0.25, dtype=torch.float64)
    back, mask = round_trip(lf, CAPTURE, REDUCED)
    want = _reference_mask()
    assert 0.2 < want.mean() < 0.9  # the case loses rays both ways
    np.testing.assert_array_equal(mask[0].numpy(), want)
    # a constant comes back exactly where the mask says so: no ray blended with a missing one is scored
    torch.testing.assert_close(back[:, mask[0]], torch.full_like(back[:, mask[0]], 0.25))
    assert round_trip_psnr(lf, CAPTURE, REDUCED) > 200  # rounding only


def test_round_trip_psnr_is_the_masked_psnr_of_all_views():
    gen = torch.Generator().manual_seed(3)
    lf = torch.rand(3, *CAPTURE.image_shape, generator=gen, dtype=torch.float64)
    back, mask = round_trip(lf, CAPTURE, REDUCED)
    cut = lambda t: to_views(t, CAPTURE)[..., 2:-2, 2:-2]  # noqa: E731
    want = psnr(cut(back), cut(lf), cut(mask.double()))
    assert round_trip_psnr(lf, CAPTURE, REDUCED, border=2) == pytest.approx(want, rel=1e-9)
    # a window of views scores exactly those views
    window = (1, 4, 0, 2)
    back_w, _ = crop_light_field(back, CAPTURE, directions=window)
    lf_w, small = crop_light_field(lf, CAPTURE, directions=window)
    mask_w, _ = crop_light_field(mask.double(), CAPTURE, directions=window)
    cut_w = lambda t: to_views(t, small)[..., 2:-2, 2:-2]  # noqa: E731
    want_w = psnr(cut_w(back_w), cut_w(lf_w), cut_w(mask_w))
    assert round_trip_psnr(lf, CAPTURE, REDUCED, border=2, views=window) == pytest.approx(want_w, rel=1e-9)
    with pytest.raises(ValueError, match="leaves nothing"):
        round_trip_psnr(lf, CAPTURE, REDUCED, border=5)


def test_a_frame_onto_itself_loses_nothing():
    lf = torch.rand(3, *CAPTURE.image_shape)
    back, mask = round_trip(lf, CAPTURE, CAPTURE)
    assert bool(mask.all())
    torch.testing.assert_close(back, lf)

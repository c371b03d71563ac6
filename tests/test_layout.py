"""Integral image ↔ views: index semantics of DESIGN.md §3 and exact inverses."""

import pytest
import torch

from lftorch import Frame
from lftorch.layout import to_integral, to_views

FRAME = Frame(hogels=(4, 3), directions=(2, 5), fov_deg=40, size=1)


@pytest.mark.parametrize("lead", [(), (2,)])
def test_round_trip_and_indexing(lead):
    lf = torch.rand(*lead, 3, *FRAME.image_shape)
    views = to_views(lf, FRAME)
    assert views.shape == (*lead, 3, 5, 2, 3, 4)
    assert torch.equal(to_integral(views), lf)
    flat_lf, flat_views = lf.reshape(-1, 3, 15, 8), views.reshape(-1, 3, 5, 2, 3, 4)
    for hy in range(3):
        for ay in range(5):
            for hx in range(4):
                for ax in range(2):
                    assert torch.equal(flat_views[..., ay, ax, hy, hx], flat_lf[..., hy * 5 + ay, hx * 2 + ax])
    views2 = torch.rand(*lead, 3, 5, 2, 3, 4)
    assert torch.equal(to_views(to_integral(views2), FRAME), views2)


def test_shape_errors():
    with pytest.raises(ValueError, match=r"expected \(B, C, 15, 8\).*got shape \(3, 15, 9\)"):
        to_views(torch.rand(3, 15, 9), FRAME)
    with pytest.raises(ValueError, match="to_integral"):
        to_integral(torch.rand(3, 5, 2))

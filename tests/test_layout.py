"""Integral image ↔ views ↔ mosaic: index semantics of DESIGN.md §3, camera order, exact inverses."""

import pytest
import torch

from lftorch import Frame
from lftorch.layout import from_mosaic, to_integral, to_mosaic, to_views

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


@pytest.mark.parametrize("lead", [(), (2,)])
def test_camera_order_and_mosaic_by_index(lead):
    lf = torch.rand(*lead, 3, *FRAME.image_shape)
    flat_lf = lf.reshape(-1, 3, 15, 8)
    cams = to_views(lf, FRAME, order="camera").reshape(-1, 3, 5, 2, 3, 4)
    mosaic = {order: to_mosaic(lf, FRAME, order=order).reshape(-1, 3, 15, 8) for order in ("camera", "direction")}
    for row in range(5):
        for col in range(2):
            ay, ax = 4 - row, 1 - col  # camera (row, col) is direction (Ay-1-row, Ax-1-col)
            for hy in range(3):
                for hx in range(4):
                    pixel = flat_lf[..., hy * 5 + ay, hx * 2 + ax]
                    assert torch.equal(cams[..., row, col, hy, hx], pixel)
                    assert torch.equal(mosaic["camera"][..., row * 3 + hy, col * 4 + hx], pixel)
                    assert torch.equal(mosaic["direction"][..., ay * 3 + hy, ax * 4 + hx], pixel)
    for order in ("camera", "direction"):
        assert torch.equal(to_integral(to_views(lf, FRAME, order), order), lf)
        assert torch.equal(from_mosaic(to_mosaic(lf, FRAME, order=order), FRAME, order=order), lf)


def test_shape_and_order_errors():
    with pytest.raises(ValueError, match=r"expected \(B, C, 15, 8\).*got shape \(3, 15, 9\)"):
        to_views(torch.rand(3, 15, 9), FRAME)
    with pytest.raises(ValueError, match="to_integral"):
        to_integral(torch.rand(3, 5, 2))
    with pytest.raises(ValueError, match="order must be one of"):
        to_views(torch.rand(3, 15, 8), FRAME, "row-major")
    with pytest.raises(ValueError, match=r"from_mosaic: expected .*got shape \(3, 16, 8\)"):
        from_mosaic(torch.rand(3, 16, 8), FRAME, order="camera")

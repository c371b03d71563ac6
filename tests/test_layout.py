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


# --------------------------------------------------------------------------- the order travels with the frame

from data_paths import HCI, REASON  # noqa: E402

from lftorch.layout import frame_order  # noqa: E402


@pytest.mark.parametrize("flip", [(True, True), (True, False), (False, True)])
def test_a_frame_in_camera_order_is_never_reordered_twice(flip):
    """The same light field laid out in both orders (``flip_directions`` on some axes) gives the same views for
    each order asked, and every layout round trip is exact."""
    flipped = FRAME.replace(flip_directions=flip)
    lf = torch.rand(2, 3, *FRAME.image_shape)
    views = to_views(lf, FRAME)  # direction order
    dims = [d for d, f in ((3, flip[0]), (2, flip[1])) if f]
    lf_flipped = to_integral(views.flip(dims))  # the same rays, indexed as the flipped frame indexes them
    assert frame_order(flipped) == tuple("camera" if f else "direction" for f in flip)
    for order in ("direction", "camera"):
        assert torch.equal(to_views(lf_flipped, flipped, order), to_views(lf, FRAME, order))
        assert torch.equal(to_mosaic(lf_flipped, flipped, order=order), to_mosaic(lf, FRAME, order=order))
        assert torch.equal(to_integral(to_views(lf, FRAME, order), order, frame=flipped), lf_flipped)
        assert torch.equal(from_mosaic(to_mosaic(lf, FRAME, order=order), flipped, order=order), lf_flipped)
    assert torch.equal(to_views(lf_flipped, flipped), views.flip(dims))  # None: the frame's own order
    assert torch.equal(to_integral(to_views(lf_flipped, flipped), frame=flipped), lf_flipped)
    with pytest.raises(ValueError, match="are not"):
        to_integral(views, frame=FRAME.replace(hogels=(3, 4)))


@pytest.mark.skipif(not HCI.is_dir(), reason=REASON)
def test_hci_in_camera_order_matches_the_file_numbering_view_by_view():
    from lftorch import io
    from lftorch.data import HCIDataset, read_hci
    from lftorch.frame import crop_light_field
    from lftorch.metrics import photo_consistency

    item = HCIDataset(HCI, order="camera")[0]
    lf, frame = item["lf"], item["frame"]
    by_direction, direction_frame = read_hci(HCI)
    cams = to_views(lf, frame, order="camera")
    mosaic = to_mosaic(lf, frame, order="camera")
    assert torch.equal(to_views(by_direction, direction_frame, order="camera"), cams)
    for row in range(9):
        for col in range(9):  # input_CamNNN.png with NNN = 9·row + col (SOURCES.md)
            image = io.read_image(HCI / f"input_Cam{9 * row + col:03d}.png")
            assert torch.equal(cams[:, row, col], image), (row, col)
            assert torch.equal(mosaic[:, row * 512:(row + 1) * 512, col * 512:(col + 1) * 512], image)
            assert torch.equal(to_views(lf, frame)[:, row, col], image)  # the frame's own order is the cameras'
    # the labels are lftorch's disparity on the camera-order frame: HCI's negated, and photo-consistent as given
    direction_item = HCIDataset(HCI)[0]
    assert torch.equal(item["disparity"], -direction_item["disparity"]) and bool(item["disparity"].abs().max() > 0)
    window = (200, 264, 200, 264)
    part, crop = crop_light_field(lf, frame, hogels=window)
    labels = item["disparity"][:, window[2]:window[3], window[0]:window[1]][None]
    right, negated = photo_consistency(part[None], torch.cat([labels, -labels], 1), crop)[0]
    assert right < 0.5 * negated, (right, negated)

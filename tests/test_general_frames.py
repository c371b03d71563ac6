"""General frames (per-axis convergence, oblique central rays, hogel depth, flipped indices, crops) through every
part of lftorch that reads a frame, against the independent reference (tests/reference.py) or an exact invariant."""


import numpy as np
import pytest
import torch

from lftorch import Frame, FrameTranslation, translate
from lftorch.augment import (RandomLightFieldHorizontalFlip, RandomLightFieldTranspose, RandomLightFieldVerticalFlip,
                             disparity)
from lftorch.data import hci_disparity_to_depth, hci_frame, read_hci, read_hci_parameters
from lftorch.export import check_against_torch, export_onnx, parity_tolerance
from lftorch.frame import crop_light_field
from lftorch.scene import Rectangle, Scene, random_texture, render
from lftorch.view import render as render_view
from reference import (random_general_frame, rays_at, rays_inside, translate_map_coordinates,
                       translate_tensor_product)
from test_scene import _brute_force


def _pair(seed):
    """A random general source and a random general destination elsewhere, with other counts."""
    rng = np.random.default_rng(100 + seed)
    src = random_general_frame(rng, z=0.0, name="src")
    dst = random_general_frame(rng, z=float(rng.uniform(-0.6, 0.6)), name="dst")
    return src, dst


def _lf(frame, batch=1, channels=2, seed=0):
    return torch.rand(batch, channels, *frame.image_shape, generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("mode,order", [("nearest", 0), ("bilinear", 1)])
def test_translate_matches_map_coordinates(seed, mode, order):
    src, dst = _pair(seed)
    lf = _lf(src, seed=seed)
    out, mask = translate(lf, src, dst, mode=mode, return_mask=True)
    ref, ref_mask = translate_map_coordinates(lf[0].numpy(), src, dst, dst.z - src.z, order=order)
    assert np.array_equal(mask[0, 0].numpy() == 1, ref_mask) and ref_mask.any()
    np.testing.assert_allclose(out[0].numpy(), ref, atol=1e-4, rtol=0)


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("mode", ["nearest", "bilinear", "bicubic"])
def test_translate_matches_tensor_product(seed, mode):
    src, dst = _pair(seed)
    lf = _lf(src, channels=1, seed=seed + 10)
    ref = translate_tensor_product(lf[0].numpy(), src, dst, dst.z - src.z, mode)
    np.testing.assert_allclose(translate(lf, src, dst, mode=mode)[0].numpy(), ref, atol=1e-4, rtol=0)


@pytest.mark.parametrize("mode", ["nearest", "bilinear", "bicubic"])
def test_crops_of_general_frames_match_the_reference_and_per_sample_dz(mode):
    src, dst = _pair(7)
    lf = _lf(src, batch=2)
    part, cropped = crop_light_field(lf, src, hogels=(1, src.hogels[0] - 1, 0, src.hogels[1] - 2),
                                     directions=(0, src.directions[0] - 1, 1, src.directions[1]))
    ref = translate_tensor_product(part[0].numpy(), cropped, dst, dst.z - src.z, mode)
    np.testing.assert_allclose(translate(part, cropped, dst, mode=mode)[0].numpy(), ref, atol=1e-4, rtol=0)
    dz = torch.tensor([0.3, -0.45])
    batched = FrameTranslation(cropped, dst, mode=mode)(part, dz=dz)
    for b in range(2):
        one = translate(part[b], cropped, dst.replace(z=src.z + float(dz[b])), mode=mode)
        torch.testing.assert_close(batched[b], one, atol=1e-6, rtol=0)


@pytest.mark.parametrize("seed", range(3))
def test_general_frame_onto_itself_is_bit_exact(seed):
    frame, _ = _pair(seed)
    lf = _lf(frame, batch=2)
    for mode in ("nearest", "bilinear", "bicubic"):
        assert torch.equal(translate(lf, frame, frame, mode=mode), lf)


def test_scene_renders_general_frames_like_brute_force():
    scene = Scene((Rectangle(0.6, (0.1, -0.1), (1.2, 0.9), random_texture(1, 3.0)),
                   Rectangle(2.5, (0.0, 0.0), (6.0, 5.0), random_texture(2, 1.0))), background=(0.1, 0.2, 0.3))
    frame = random_general_frame(np.random.default_rng(3), z=0.1)
    got = render(scene, frame, rows_per_chunk=3).numpy()
    np.testing.assert_allclose(got, _brute_force(scene, frame), atol=1e-6)
    assert np.ptp(got) > 0.1


def test_view_of_a_crop_is_the_view_of_the_whole_where_the_crop_sees():
    frame = Frame(hogels=(16, 12), directions=(7, 5), fov_deg=(40, 30), size=(3.2, 2.4), z=1.0, convergence=-4.0)
    lf = _lf(frame, channels=3)
    part, cropped = crop_light_field(lf, frame, hogels=(3, 13, 2, 10), directions=(1, 6, 0, 4))
    assert cropped.slope_center != (0.0, 0.0)
    eye = (0.1, -0.05, -1.5)
    whole = render_view(lf, frame, eye, 80.0, (40, 30), mode="nearest")
    view, mask = render_view(part, cropped, eye, 80.0, (40, 30), mode="nearest", return_mask=True)
    seen = mask[0, 0].bool()
    assert 0.05 < float(seen.float().mean()) < 1
    torch.testing.assert_close(view[0][:, seen], whole[0][:, seen], atol=0, rtol=0)


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("axis", [0, 1])
def test_disparity_is_how_far_a_point_moves_per_direction(seed, axis):
    frame = random_general_frame(np.random.default_rng(seed), z=0.2)
    z_point, point = 1.3, 0.05
    s = z_point - frame.z

    def hogel_through_point(j):  # rays are affine in i: solve x(i, j) + t(i, j)·s = point for i
        (x0, t0), (x1, t1) = rays_at(frame, axis, 0.0, j), rays_at(frame, axis, 1.0, j)
        return (point - x0 - t0 * s) / ((x1 - x0) + (t1 - t0) * s)

    want = hogel_through_point(2.0) - hogel_through_point(1.0)
    assert float(disparity(frame, z_point, axis)) == pytest.approx(want, rel=1e-9)


def test_flips_and_transpose_refuse_frames_they_would_not_map_onto_themselves():
    crop = Frame(hogels=12, directions=5, fov_deg=30, size=2.0, convergence=-4.0).crop(hogels=(0, 6, 3, 9))
    assert crop.slope_center[1] == 0 and crop.slope_center[0] != 0
    with pytest.raises(ValueError, match="RandomLightFieldHorizontalFlip: .* oblique"):
        RandomLightFieldHorizontalFlip(crop)
    RandomLightFieldVerticalFlip(crop)  # its y axis is centred
    symmetric = Frame(hogels=6, directions=5, fov_deg=30, size=1.0, hogel_depth=0.2)
    RandomLightFieldTranspose(symmetric)
    with pytest.raises(ValueError, match="RandomLightFieldTranspose needs a frame that is the same along x and y"):
        RandomLightFieldTranspose(symmetric.replace(hogel_depth=(0.2, 0.1)))


@pytest.mark.parametrize("mode", ["nearest", "bilinear", "bicubic"])
def test_onnx_export_of_general_frames_agrees_with_torch(tmp_path, mode):
    src, dst = _pair(4)
    src = src.crop(hogels=(1, src.hogels[0], 0, src.hogels[1] - 1))
    export_onnx(src, dst, tmp_path / "general.onnx", mode=mode)
    for batch in (1, 3):
        assert check_against_torch(tmp_path / "general.onnx", src, dst, mode=mode, batch=batch, seed=batch) <= 1e-5


from data_paths import HCI_ROOT as DATA, REASON  # noqa: E402

needs_hci = pytest.mark.skipif(not DATA.is_dir(), reason=REASON)


def _direction_columns_with_data(src, dst):
    """How many of ``dst``'s direction indices along x carry data for some hogel, after translating onto it."""
    lf = torch.ones(1, *src.image_shape)
    _, mask = translate(lf, src, dst, return_mask=True)
    (nx, ny), (ax, ay) = dst.hogels, dst.directions
    return int(mask[0].reshape(ny, ay, nx, ax).amax(dim=(0, 1, 2)).sum())


@needs_hci
def test_a_camera_array_moved_keeping_its_cameras_keeps_every_direction():
    """HCI backgammon on its focus plane, moved where the disparity is -1.5 (11.6 m) and to 5× the focus distance:
    keeping the fov, the outer directions' rays miss the cameras; keeping the convergence, every direction has data."""
    params = read_hci_parameters(DATA / "parameters" / "stratified" / "backgammon" / "parameters.cfg")
    frame = hci_frame(params).replace(hogels=(64, 64))  # the same fan of rays at 1/8 of the hogels: cheap
    for dz, kept_by_fov in ((float(hci_disparity_to_depth(-1.5, params)) - frame.z, 7), (4 * frame.z, 1)):
        assert _direction_columns_with_data(frame, frame.moved(dz, keep="fov")) == kept_by_fov
        assert _direction_columns_with_data(frame, frame.moved(dz, keep="convergence")) == 9


@needs_hci
@pytest.mark.slow
def test_a_random_crop_of_a_real_capture_translates_as_the_whole():
    lf, src = read_hci(DATA / "antinous")
    rng = np.random.default_rng(12)
    x0, y0, w, h = int(rng.integers(0, 300)), int(rng.integers(0, 300)), int(rng.integers(96, 200)), 120
    part, cropped = crop_light_field(lf, src, hogels=(x0, x0 + w, y0, y0 + h), directions=(1, 8, 0, 7))
    dst = src.moved(-600.0, keep="convergence").crop(hogels=(x0, x0 + w, y0, y0 + h))
    dst = dst.replace(hogels=(w * 3 // 4, h * 3 // 4))
    for mode in ("nearest", "bilinear"):
        whole = translate(lf, src, dst, mode=mode)
        out, mask = translate(part, cropped, dst, mode=mode, return_mask=True)
        both = torch.from_numpy(rays_inside(cropped, dst, dst.z - src.z, mode))
        assert both.float().mean() > 0.2 and bool(mask[0][both].all())
        # nearest picks the same samples; linear weights differ by the float32 grid's index rounding, which depends
        # on the window each call reads (the bound the ONNX parity check uses for the same reason)
        torch.testing.assert_close(out[:, both], whole[:, both], rtol=0,
                                   atol=parity_tolerance(src) if mode == "bilinear" else 0)

"""Benchmark metrics against independent constructions: per-view Y PSNR/SSIM (numpy + scipy, from integral-image
indices) and HCI's BadPix / MSE×100 on the ground-truth disparity of ../shared/data/hci/antinous."""

import math

import numpy as np
import pytest
import torch
from scipy import ndimage

from lftorch import Frame
from lftorch.data import read_pfm
from lftorch.metrics import bad_pixels, disparity_mse_x100, light_field_psnr_ssim, luma, photo_consistency

from data_paths import HCI, REASON  # noqa: E402

needs_data = pytest.mark.skipif(not HCI.is_dir(), reason=REASON)
FRAME = Frame(hogels=(24, 20), directions=(3, 2), fov_deg=20, size=1.0)


def _view_y(lf: np.ndarray, ay: int, ax: int) -> np.ndarray:
    """View (ay, ax) of an integral image (C, Ny·Ay, Nx·Ax), straight from the pixel indices, as MATLAB's Y."""
    (a_x, a_y) = FRAME.directions
    view = lf[:, ay::a_y, ax::a_x]
    return (16 + 65.481 * view[0] + 128.553 * view[1] + 24.966 * view[2]) / 255


def _ssim_wang(a: np.ndarray, b: np.ndarray) -> float:
    """SSIM of Wang et al. 2004: Gaussian σ = 1.5 window of 11 taps, mean over the pixels where it fits."""
    blur = lambda x: ndimage.gaussian_filter(x, 1.5, truncate=3.5)  # noqa: E731 - radius 5: 11 taps
    c1, c2 = 0.01**2, 0.03**2
    ma, mb = blur(a), blur(b)
    va, vb, cov = blur(a * a) - ma**2, blur(b * b) - mb**2, blur(a * b) - ma * mb
    s = (2 * ma * mb + c1) * (2 * cov + c2) / ((ma**2 + mb**2 + c1) * (va + vb + c2))
    return float(s[5:-5, 5:-5].mean())


def test_light_field_psnr_ssim_per_view_on_y_averaged_per_scene():
    gen = torch.Generator().manual_seed(0)
    target = torch.rand(2, 3, *FRAME.image_shape, generator=gen, dtype=torch.float64)
    pred = (target + 0.05 * torch.randn(target.shape, generator=gen, dtype=torch.float64)).clamp(0, 1)
    pred[1] = target[1] + 0.01 * torch.randn(target[1].shape, generator=gen, dtype=torch.float64)
    got_psnr, got_ssim = light_field_psnr_ssim(pred, target, FRAME)
    for b in range(2):
        psnrs, ssims = [], []
        for ay in range(2):
            for ax in range(3):
                p, t = _view_y(pred[b].numpy(), ay, ax), _view_y(target[b].numpy(), ay, ax)
                psnrs.append(10 * math.log10(1 / np.mean((p - t) ** 2)))
                ssims.append(_ssim_wang(p, t))
        assert float(got_psnr[b]) == pytest.approx(np.mean(psnrs), abs=1e-9)
        assert float(got_ssim[b]) == pytest.approx(np.mean(ssims), abs=1e-6)
    assert float(got_psnr[1]) > float(got_psnr[0]) + 10  # less noise, higher PSNR
    single = light_field_psnr_ssim(pred[0], target[0], FRAME)
    assert single[0].shape == () and float(single[0]) == pytest.approx(float(got_psnr[0]))


def test_luma_is_matlab_rgb2ycbcr_y():
    assert luma(torch.ones(3, 1, 1)).item() == pytest.approx(235 / 255)
    assert luma(torch.zeros(3, 1, 1)).item() == pytest.approx(16 / 255)
    grey = torch.rand(1, 2, 2)
    assert torch.equal(luma(grey), grey)
    with pytest.raises(ValueError, match="1 or 3 channels"):
        luma(torch.rand(2, 4, 4))


@needs_data
def test_bad_pixels_and_mse_on_the_hci_ground_truth():
    gt = read_pfm(HCI / "gt_disp_lowres.pfm")[None, None]  # (1, 1, 512, 512)
    assert float(bad_pixels(gt, gt)) == 0.0 and float(disparity_mse_x100(gt, gt)) == 0.0
    assert float(bad_pixels(gt + 0.069, gt)) == 0.0 and float(bad_pixels(gt - 0.071, gt)) == 100.0
    assert float(disparity_mse_x100(gt + 0.1, gt)) == pytest.approx(1.0, rel=1e-5)
    # errors inside the 15-pixel border do not count; a block of 48×48 interior pixels is 48²/482² of the score
    wrong = gt.clone()
    wrong[..., :15, :] += 1.0
    wrong[..., :, -15:] -= 1.0
    assert float(bad_pixels(wrong, gt)) == 0.0 and float(disparity_mse_x100(wrong, gt)) == 0.0
    wrong[..., 100:148, 200:248] += 0.5
    assert float(bad_pixels(wrong, gt)) == pytest.approx(100 * 48**2 / 482**2)
    assert float(disparity_mse_x100(wrong, gt)) == pytest.approx(100 * 0.25 * 48**2 / 482**2, rel=1e-5)
    # a mask restricts the score to its pixels, and a batch is scored map by map
    mask = torch.zeros_like(gt)
    mask[..., 100:148, 200:248] = 1
    both = bad_pixels(torch.cat([wrong, gt]), torch.cat([gt, gt]), mask=torch.cat([mask, mask]))
    assert both.tolist() == [100.0, 0.0]
    assert float(bad_pixels(wrong[0, 0], gt[0, 0], 0.6)) == 0.0


def test_disparity_metric_errors():
    with pytest.raises(ValueError, match="differ in shape"):
        bad_pixels(torch.zeros(1, 1, 40, 40), torch.zeros(1, 1, 40, 41))
    with pytest.raises(ValueError, match="border 15 leaves nothing"):
        bad_pixels(torch.zeros(20, 20), torch.zeros(20, 20))
    with pytest.raises(ValueError, match="selects no pixel"):
        disparity_mse_x100(torch.zeros(40, 40), torch.zeros(40, 40), mask=torch.zeros(40, 40))


@pytest.mark.parametrize("convergence", [None, -6.0])
def test_photo_consistency_of_a_plane_at_a_known_disparity(convergence):
    from lftorch.augment import disparity
    from lftorch.scene import Rectangle, Scene, random_texture, render

    frame = Frame(hogels=24, directions=5, fov_deg=20, size=3.0, convergence=convergence)
    # the depth whose disparity is exactly one hogel per direction step: every warp lands on samples
    z = float(torch.linspace(-3.0, -0.5, 20001, dtype=torch.float64)[
        (disparity(frame, torch.linspace(-3.0, -0.5, 20001, dtype=torch.float64), 0) - 1).abs().argmin()])
    d = float(disparity(frame, z, 0))
    lf = render(Scene((Rectangle(z, (0.0, 0.0), (math.inf, math.inf), random_texture(2, 2.0)),)), frame)[None]
    maps = torch.full((1, 3, 24, 24), d) + torch.tensor([0.0, 0.5, -0.5]).view(1, 3, 1, 1)
    errors = photo_consistency(lf, maps, frame)[0]
    assert abs(d - 1) < 1e-3 and float(errors[0]) < 2e-3 and float(errors[0]) < 0.2 * float(errors[1:].min())
    with pytest.raises(ValueError, match="odd direction counts"):
        photo_consistency(torch.rand(1, 3, 96, 96), torch.zeros(1, 1, 24, 24), frame.replace(directions=4))

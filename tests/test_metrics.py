"""Benchmark metrics against independent constructions: per-view Y PSNR/SSIM (numpy + scipy, from integral-image
indices) and HCI's BadPix / MSE×100 on the ground-truth disparity of ../shared/data/hci/antinous."""

import math
import os
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy import ndimage

from lftorch import Frame
from lftorch.data import read_pfm
from lftorch.metrics import (bad_pixels, disparity_mse_x100, disparity_quantile_x100, evaluate_hci,
                             light_field_psnr_ssim, luma, photo_consistency)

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
    got_psnr, got_ssim = light_field_psnr_ssim(pred, target, FRAME, convention="skimage")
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
    with pytest.raises(ValueError, match="no pixel of a map is left"):
        disparity_mse_x100(torch.zeros(40, 40), torch.zeros(40, 40), mask=torch.zeros(40, 40))
    with pytest.raises(ValueError, match="no pixel of a map is left"):
        disparity_quantile_x100(torch.full((40, 40), math.nan), torch.zeros(40, 40))
    with pytest.raises(ValueError, match="precision must be one of"):
        bad_pixels(torch.zeros(40, 40), torch.zeros(40, 40), precision="half")
    with pytest.raises(ValueError, match="percentage must be in"):
        disparity_quantile_x100(torch.zeros(40, 40), torch.zeros(40, 40), 100)
    with pytest.raises(ValueError, match="convention must be one of"):
        light_field_psnr_ssim(torch.zeros(1, 72, 72), torch.zeros(1, 72, 72), FRAME, convention="matlab")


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


# --------------------------------------------------------------------------- the peers' own computations


def _basiclfsr_cal_metrics(label_sai: np.ndarray, out_sai: np.ndarray, ang: int) -> tuple[float, float]:
    """BasicLFSR's ``utils.cal_metrics`` for the SR task, step by step: (U·h, V·w) float32 Y mosaics, every view
    scored with scikit-image as it calls it (``structural_similarity(label, out, gaussian_weights=True)``, whose
    range scikit-image ≤ 0.19 inferred as 2 for floats: here given explicitly), then the mean of the positive
    scores."""
    metrics = pytest.importorskip("skimage.metrics")
    h, w = label_sai.shape[0] // ang, label_sai.shape[1] // ang
    label, out = (x.reshape(ang, h, ang, w) for x in (label_sai, out_sai))
    psnr, ssim = np.zeros((ang, ang), "float32"), np.zeros((ang, ang), "float32")
    for u in range(ang):
        for v in range(ang):
            psnr[u, v] = metrics.peak_signal_noise_ratio(label[u, :, v, :], out[u, :, v, :])
            ssim[u, v] = metrics.structural_similarity(label[u, :, v, :], out[u, :, v, :], gaussian_weights=True,
                                                       data_range=2.0)
    return psnr.sum() / np.sum(psnr > 0), ssim.sum() / np.sum(ssim > 0)


@needs_data
def test_basiclfsr_convention_is_cal_metrics_on_a_real_scene():
    from lftorch.data import read_hci
    from lftorch.frame import crop_light_field
    from lftorch.layout import to_mosaic

    # the central 5×5 views, as BasicLFSR takes them, 160×160 pixels of each
    lf, frame = crop_light_field(*read_hci(HCI), hogels=(176, 336, 176, 336), directions=(2, 7, 2, 7))
    target = luma(lf)  # the Y channel BasicLFSR's data carry
    # a stand-in reconstruction: the integral image blurred, so SSIM sits where published tables do
    pred = torch.from_numpy(ndimage.gaussian_filter(target.numpy(), (0, 1.2, 1.2))).clamp(0, 1)
    got_psnr, got_ssim = light_field_psnr_ssim(pred, target, frame)
    mosaic = [to_mosaic(x, frame, order="camera")[0].numpy().astype("float32") for x in (target, pred)]
    ref_psnr, ref_ssim = _basiclfsr_cal_metrics(mosaic[0], mosaic[1], 5)
    assert float(got_psnr) == pytest.approx(float(ref_psnr), abs=1e-4)
    assert float(got_ssim) == pytest.approx(float(ref_ssim), abs=1e-4)
    other = float(light_field_psnr_ssim(pred, target, frame, convention="skimage")[1])
    assert other < float(got_ssim) - 0.005  # the two conventions are far apart: a table says which


def _toolkit_general(algo: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """The HCI toolkit's general metrics (toolkit/metrics/general_metrics.py) on float32 maps, re-typed from
    their published definition: boundary mask of 15 pixels, BadPix over the whole mask, MSE and Q25 over finite
    pixels, Q25 the sorted error at int(n·25/100)."""
    mask = np.zeros(gt.shape, bool)
    mask[15:-15, 15:-15] = True
    with np.errstate(invalid="ignore"):
        out = {}
        valid = mask & np.isfinite(algo) & np.isfinite(gt)
        out["MSE"] = float(np.average(np.square(gt - algo)[valid]) * 100)
        for tau in (0.01, 0.03, 0.07):
            bad = np.abs(algo - gt) > tau
            out[f"BadPix({tau:.2f})"] = 100 * np.sum(bad[mask]) / float(np.sum(mask))
        diffs = np.abs(algo - gt) * 100
        sel = mask & np.isfinite(diffs) & np.isfinite(algo)
        ranked = np.sort(diffs[sel])
        out["Q25"] = float(ranked[int(np.size(ranked) * 25 / 100.0)])
    return out


@needs_data
def test_hci_general_metrics_match_the_toolkit_with_ties_and_nans(capsys):
    gt = read_pfm(HCI / "gt_disp_lowres.pfm")
    gen = torch.Generator().manual_seed(3)
    tie = (gt + 0.07).float()  # every error within a rounding of τ = 0.07: the float32 rule decides
    noisy = gt + 0.05 * torch.randn(gt.shape, generator=gen)
    noisy[torch.rand(gt.shape, generator=gen) < 0.02] = math.nan  # an estimator's holes
    noisy[100, 100] = math.inf
    for est in (tie, noisy.float()):
        want = _toolkit_general(est.numpy(), gt.numpy())
        got = evaluate_hci(est, HCI)
        for name in ("BadPix(0.01)", "BadPix(0.03)", "BadPix(0.07)"):
            assert got[name] == want[name], name  # the same count of the same pixels
        assert got["Q25"] == want["Q25"]  # the same float32 value picked
        assert got["MSE"] == pytest.approx(want["MSE"], rel=1e-5)
    assert math.isfinite(got["MSE"])  # NaN estimates are left out of MSE, not propagated
    # at the tie, float64 arithmetic decides otherwise than the toolkit's float32
    assert float(bad_pixels(tie, gt)) != _toolkit_general(tie.numpy(), gt.numpy())["BadPix(0.07)"]
    table = capsys.readouterr().out.splitlines()
    assert table[0].split() == ["scene", "MSE", "BadPix(0.01)", "BadPix(0.03)", "BadPix(0.07)", "Q25"]
    assert table[-1].split()[0] == "antinous" and table[-1].split()[-1].endswith("%")


def test_evaluate_hci_reads_a_submission_pfm_and_names_bad_inputs(tmp_path):
    from lftorch.data import write_pfm

    gt = torch.linspace(-1, 1, 64 * 48).reshape(48, 64)
    write_pfm(tmp_path / "gt_disp_lowres.pfm", gt)
    write_pfm(tmp_path / "est.pfm", gt + 0.02)
    scores = evaluate_hci(tmp_path / "est.pfm", tmp_path, show=False)
    assert scores["BadPix(0.01)"] == 100.0 and scores["BadPix(0.03)"] == 0.0
    assert scores["MSE"] == pytest.approx(100 * 0.02**2, rel=1e-4) and scores["Q25"] == pytest.approx(2.0, rel=1e-4)
    with pytest.raises(ValueError, match=r"the estimate is \(48, 63\)"):
        evaluate_hci(gt[:, :63], tmp_path)
    with pytest.raises(FileNotFoundError, match="gt_disp_lowres.pfm"):
        evaluate_hci(gt, tmp_path / "nowhere")


def _toolkit_source():
    """The source/ folder of an HCI evaluation-toolkit checkout named by $HCI_TOOLKIT."""
    folder = Path(os.environ.get("HCI_TOOLKIT", "/nonexistent")) / "source"
    return folder if (folder / "toolkit" / "metrics" / "general_metrics.py").is_file() else None


@needs_data
@pytest.mark.skipif(_toolkit_source() is None, reason="needs a checkout of lightfield-analysis/evaluation-toolkit "
                                                      "named by $HCI_TOOLKIT")
def test_hci_general_metrics_are_the_toolkits_own(monkeypatch):
    """The toolkit's own MSE / BadPix / Quantile classes on a tie-and-NaN estimate of antinous."""
    pytest.importorskip("matplotlib")
    monkeypatch.syspath_prepend(str(_toolkit_source()))
    from toolkit.metrics.general_metrics import MSE, BadPix, Quantile

    from lftorch.metrics import hci_general_metrics

    gt = read_pfm(HCI / "gt_disp_lowres.pfm").numpy()

    class Scene:  # what the metrics ask of a scene: its low-resolution boundary mask
        def get_boundary_mask(self, ignore_boundary=True):
            mask = np.zeros(gt.shape, bool)
            mask[15:-15, 15:-15] = True
            return mask

    rng = np.random.default_rng(0)
    noise = (0.05 * rng.standard_normal(gt.shape)).astype(np.float32)
    est = np.where(rng.random(gt.shape) < 0.3, gt + noise, gt + np.float32(0.07)).astype(np.float32)  # ties, noise
    est[rng.random(gt.shape) < 0.02] = np.nan  # and holes
    got = hci_general_metrics(torch.from_numpy(est), torch.from_numpy(gt))
    metrics = {"MSE": MSE(), "BadPix(0.01)": BadPix(0.01), "BadPix(0.03)": BadPix(0.03), "BadPix(0.07)": BadPix(0.07),
               "Q25": Quantile(25)}
    for name, metric in metrics.items():
        want = float(metric.get_score(est, gt, Scene()))
        assert got[name] == (pytest.approx(want, rel=1e-6) if name == "MSE" else want), name

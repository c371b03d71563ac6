"""Accuracy measures: the seed paper's (MSE, PSNR, a difference image) and the light-field benchmarks'.

- :func:`mse`, :func:`psnr`, :func:`difference_image`: whole images, optionally masked (the seed's §5).
- :func:`light_field_psnr_ssim`: light-field super-resolution's convention (BasicLFSR, DistgSSR, the NTIRE LF
  challenge): PSNR and SSIM of every view on the Y channel, averaged over the views of each scene; SSIM as BasicLFSR
  computes it or as scikit-image's Wang et al. formula (``convention=``).
- :func:`bad_pixels`, :func:`disparity_mse_x100`, :func:`disparity_quantile_x100`: the HCI 4D light-field
  benchmark's BadPix(τ), MSE×100 and Q25 of a disparity map over the map less a 15-pixel border, as its evaluation
  toolkit computes them (non-finite values, float32 ties); :func:`evaluate_hci` prints its table for a scene.
- :func:`photo_consistency`: how well a disparity map explains a light field (every view warped onto the centre
  view by it), a label check that needs no ground truth.

PSNR is kornia's (:mod:`kornia.metrics`); SSIM and the HCI scores are written out here, since the peers' own
formulas (range, variances, the toolkit's NaN and float32 rules) differ from kornia's in ways that show in a table.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import kornia.metrics
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from .frame import Frame
from .layout import to_views

__all__ = ["mse", "psnr", "psnr_of_mse", "difference_image", "luma", "light_field_psnr_ssim", "gaussian_ssim",
           "bad_pixels", "disparity_mse_x100", "disparity_quantile_x100", "hci_general_metrics", "evaluate_hci",
           "photo_consistency", "HCI_BORDER"]

HCI_BORDER = 15  # pixels the HCI benchmark leaves out on every side of a disparity map


def _check(a: Tensor, b: Tensor) -> None:
    if a.shape != b.shape:
        raise ValueError(f"images differ in shape: {tuple(a.shape)} vs {tuple(b.shape)}")


def mse(a: Tensor, b: Tensor, mask: Tensor | None = None) -> float:
    """Mean squared error over all elements, or over those where ``mask`` (broadcast to ``a``) is 1."""
    _check(a, b)
    err = (a.double() - b.double()) ** 2
    if mask is None:
        return float(err.mean())
    weight = torch.broadcast_to(mask.double(), err.shape)
    total = float(weight.sum())
    if total == 0:
        raise ValueError("mask selects no element")
    return float((err * weight).sum()) / total


def psnr(a: Tensor, b: Tensor, mask: Tensor | None = None, peak: float = 1.0) -> float:
    """Peak signal-to-noise ratio in dB, ``10·log10(peak² / MSE)`` (``inf`` for identical images)."""
    return psnr_of_mse(mse(a, b, mask), peak)


def psnr_of_mse(err: float, peak: float = 1.0) -> float:
    """``10·log10(peak² / err)`` in dB for a mean squared error ``err`` (``inf`` where it is 0)."""
    return math.inf if err == 0 else 10 * math.log10(peak**2 / err)


def difference_image(a: Tensor, b: Tensor, gain: float = 1.0) -> Tensor:
    """``|a - b| · gain`` clipped to ``[0, 1]``, for viewing (same shape as the inputs)."""
    _check(a, b)
    return ((a.float() - b.float()).abs() * gain).clamp(0, 1)


# ------------------------------------------------------------------------------------ super-resolution


def luma(image: Tensor) -> Tensor:
    """The Y channel ``(..., 1, H, W)`` of RGB ``(..., 3, H, W)`` in [0, 1], as MATLAB's ``rgb2ycbcr`` (BT.601,
    studio range: ``(16 + 65.481 R + 128.553 G + 24.966 B) / 255``), which the LF super-resolution codes score on.
    One channel is taken as Y already."""
    if image.shape[-3] == 1:
        return image
    if image.shape[-3] != 3:
        raise ValueError(f"luma: expected 1 or 3 channels (..., C, H, W), got shape {tuple(image.shape)}")
    weights = image.new_tensor([65.481, 128.553, 24.966]).reshape(3, 1, 1)
    return (16.0 + (image * weights).sum(-3, keepdim=True)) / 255.0


SSIM_CONVENTIONS = ("basiclfsr", "skimage")


def light_field_psnr_ssim(pred: Tensor, target: Tensor, frame: Frame, *, convention: str = "basiclfsr",
                          border: int = 0) -> tuple[Tensor, Tensor]:
    """PSNR (dB) and SSIM of every view on the Y channel, averaged over the views of each light field.

    The LF super-resolution protocol (BasicLFSR's ``cal_metrics``, DistgSSR, the NTIRE LF challenge): views compared
    one by one, RGB reduced to :func:`luma`, values in [0, 1], PSNR with peak 1. SSIM is Wang et al.'s (11×11
    Gaussian window, σ = 1.5, ``K1 = 0.01``, ``K2 = 0.03``, averaged over the pixels where the window fits) in one of
    two conventions, which differ in what they take for the dynamic range and the variances:

    - ``"basiclfsr"`` (default): what BasicLFSR's ``utils.cal_metrics`` computes as its repository runs it,
      ``skimage.metrics.structural_similarity(label, out, gaussian_weights=True)`` on float32 views. Given no
      ``data_range``, scikit-image up to 0.19 took the float dtype's range, −1..1, so the range is **2**; and its
      default ``use_sample_covariance=True`` scales the variances by 121/120. The tables of BasicLFSR's README and
      of the papers benchmarked with it (DistgSSR, LFT, EPIT, the NTIRE 2023 LF-SR challenge) are in this
      convention. (scikit-image ≥ 0.20 refuses that call; with it, pass ``data_range=2``.)
    - ``"skimage"``: the range the data have (1) and population variances — ``structural_similarity(...,
      gaussian_weights=True, use_sample_covariance=False, data_range=1)``, the formula of Wang et al. 2004 and of
      ``kornia.metrics.ssim``. Lower than ``"basiclfsr"`` on the same images (bicubic ×2 of HCI antinous's central
      5×5 views: 0.9851 against 0.9944; ×4: 0.9577 against 0.9823), so the two never compare.

    Args:
        pred, target: integral images of ``frame``, ``(B, C, H, W)`` or ``(C, H, W)``, C = 1 or 3.
        frame: their frame.
        convention: ``"basiclfsr"`` or ``"skimage"``, as above.
        border: pixels of each view left out on every side (some papers crop a few).

    Returns:
        ``(psnr, ssim)``, each ``(B,)`` (0-dim without a batch dimension), float64.
    """
    if convention not in SSIM_CONVENTIONS:
        raise ValueError(f"light_field_psnr_ssim: convention must be one of {SSIM_CONVENTIONS}, got {convention!r}")
    _check(pred, target)
    views = [to_views(x if x.ndim == 4 else x[None], frame).double() for x in (pred, target)]
    (ax, ay), (nx, ny) = frame.directions, frame.hogels
    if min(nx, ny) - 2 * border < _SSIM_TAPS:
        raise ValueError(f"border {border} leaves less than the {_SSIM_TAPS}×{_SSIM_TAPS} SSIM window of "
                         f"{nx}×{ny}-pixel views")
    batch = views[0].shape[0]
    # (B, C, Ay, Ax, Ny, Nx) -> one image per view (B·Ay·Ax, C, Ny, Nx), then Y
    p, t = (luma(v.permute(0, 2, 3, 1, 4, 5).reshape(batch * ay * ax, -1, ny, nx)) for v in views)
    if border:
        p, t = p[..., border:-border, border:-border], t[..., border:-border, border:-border]
    view_psnr = torch.stack([kornia.metrics.psnr(p[k], t[k], 1.0) for k in range(p.shape[0])])
    basiclfsr = convention == "basiclfsr"
    view_ssim = gaussian_ssim(p, t, data_range=2.0 if basiclfsr else 1.0, sample_covariance=basiclfsr)
    out = tuple(m.reshape(batch, ay * ax).mean(1) for m in (view_psnr, view_ssim))
    return out if pred.ndim == 4 else (out[0][0], out[1][0])


_SSIM_TAPS, _SSIM_SIGMA = 11, 1.5  # scikit-image's gaussian_weights window: 2·int(3.5σ + 0.5) + 1 taps


def gaussian_ssim(a: Tensor, b: Tensor, *, data_range: float, sample_covariance: bool) -> Tensor:
    """Mean SSIM of image pairs ``(N, 1, H, W)`` -> ``(N,)``, as scikit-image's ``structural_similarity`` with
    ``gaussian_weights=True`` (11-tap Gaussian, σ = 1.5; the mean over the pixels at least 5 from every edge, which
    no padding reaches). ``sample_covariance`` scales the variances by 121/120, as its default does."""
    radius = _SSIM_TAPS // 2
    x = torch.arange(-radius, radius + 1, dtype=torch.float64)
    g = torch.exp(-0.5 * (x / _SSIM_SIGMA) ** 2)
    g = (g / g.sum()).to(a.dtype)

    def blur(v: Tensor) -> Tensor:  # separable, valid
        return F.conv2d(F.conv2d(v, g.view(1, 1, 1, -1)), g.view(1, 1, -1, 1))

    norm = _SSIM_TAPS**2 / (_SSIM_TAPS**2 - 1) if sample_covariance else 1.0
    ma, mb = blur(a), blur(b)
    va, vb, cov = (norm * (blur(u * w) - mu * mw) for u, w, mu, mw in ((a, a, ma, ma), (b, b, mb, mb), (a, b, ma, mb)))
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    s = (2 * ma * mb + c1) * (2 * cov + c2) / ((ma**2 + mb**2 + c1) * (va + vb + c2))
    return s.mean(dim=(1, 2, 3))


# ------------------------------------------------------------------------------------ disparity (HCI)


PRECISIONS = {"float64": torch.float64, "float32": torch.float32}


def _disparity_pixels(pred: Tensor, gt: Tensor, border: int, mask: Tensor | None,
                      precision: str) -> tuple[Tensor, Tensor, Tensor]:
    """Maps ``(B, 1, H, W)`` or ``(H, W)`` as ``(B, h, w)`` in ``precision`` with the border cut, and the pixels to
    score (inside the border and, given a mask, where it is nonzero)."""
    _check(pred, gt)
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {tuple(PRECISIONS)}, got {precision!r}")
    if pred.ndim not in (2, 4) or (pred.ndim == 4 and pred.shape[1] != 1):
        raise ValueError(f"disparity maps are (B, 1, H, W) or (H, W), got shape {tuple(pred.shape)}")
    shape = pred.shape
    pred, gt = (x.reshape(-1, *shape[-2:]).to(PRECISIONS[precision]) for x in (pred, gt))
    valid = torch.ones_like(pred, dtype=torch.bool) if mask is None else torch.broadcast_to(
        mask.reshape(-1, *mask.shape[-2:]) > 0, pred.shape)
    if 2 * border >= min(shape[-2:]):
        raise ValueError(f"border {border} leaves nothing of a {shape[-1]}×{shape[-2]} map")
    cut = (slice(None), slice(border, shape[-2] - border), slice(border, shape[-1] - border))
    return pred[cut], gt[cut], valid[cut]


def _per_map(values: Tensor, like: Tensor) -> Tensor:
    return values if like.ndim == 4 else values[0]


def _scored(valid: Tensor, what: str) -> Tensor:
    """The pixel count of each map ``(B,)``; an error naming ``what`` where a map has none."""
    count = valid.flatten(1).sum(1)
    if not bool((count > 0).all()):
        raise ValueError(f"{what}: no pixel of a map is left to score (mask, border, non-finite values)")
    return count


def bad_pixels(pred: Tensor, gt: Tensor, threshold: float = 0.07, *, border: int = HCI_BORDER,
               mask: Tensor | None = None, precision: str = "float64") -> Tensor:
    """BadPix(τ) of the HCI benchmark: the percentage of pixels whose disparity error exceeds ``threshold``.

    As the HCI 4D evaluation toolkit (``toolkit.metrics.BadPix``): a pixel is bad where ``|pred - gt| > τ``; a
    non-finite error (NaN in either map) is *not* bad but still counted, so a NaN estimate scores as a good one
    (pass ``mask=pred.isfinite()`` to leave such pixels out instead, which the toolkit does not do).

    Args:
        pred, gt: disparity maps ``(B, 1, H, W)`` or ``(H, W)``.
        threshold: τ, in disparity units (0.07 for BadPix(0.07); also reported: 0.03, 0.01).
        border: pixels left out on every side (the benchmark's 15).
        mask: optional ``(B, 1, H, W)``/``(H, W)``, nonzero where to score (e.g. the valid mask of a label).
        precision: ``"float64"`` (default: the error of the maps as given) or ``"float32"``: the toolkit's
            arithmetic on its float32 PFM maps — the difference rounded to float32 and compared with τ rounded to
            float32 — which decides errors at a tie with τ exactly as it does (an estimate 0.07 off everywhere scores
            differently in the two).

    Returns:
        percentages ``(B,)`` (0-dim for an ``(H, W)`` map), float64.

    Example:
        >>> gt = torch.zeros(1, 1, 40, 40)
        >>> float(bad_pixels(gt + 0.1, gt)), float(bad_pixels(gt + 0.05, gt))
        (100.0, 0.0)
    """
    p, g, valid = _disparity_pixels(pred, gt, border, mask, precision)
    bad = (p - g).abs() > torch.tensor(threshold, dtype=p.dtype)
    count = _scored(valid, "bad_pixels")
    return _per_map(100 * (bad & valid).flatten(1).sum(1).double() / count, pred)


def disparity_mse_x100(pred: Tensor, gt: Tensor, *, border: int = HCI_BORDER, mask: Tensor | None = None,
                       precision: str = "float64") -> Tensor:
    """MSE×100 of the HCI benchmark: 100 × the mean squared disparity error, over the map less ``border``.

    As the toolkit (``toolkit.metrics.MSE``), pixels where either map is not finite are left out. Arguments and
    result as :func:`bad_pixels` (``"float32"``: the squared errors in float32, summed in float64).
    """
    p, g, valid = _disparity_pixels(pred, gt, border, mask, precision)
    valid = valid & p.isfinite() & g.isfinite()
    count = _scored(valid, "disparity_mse_x100")
    err = torch.where(valid, (p - g) ** 2, 0.0).double()
    return _per_map(100 * err.flatten(1).sum(1) / count, pred)


def disparity_quantile_x100(pred: Tensor, gt: Tensor, percentage: float = 25.0, *, border: int = HCI_BORDER,
                            mask: Tensor | None = None, precision: str = "float64") -> Tensor:
    """Q25 (``Q<percentage>``) of the HCI benchmark: 100 × the absolute disparity error below which ``percentage``
    % of the pixels lie, the toolkit's ``toolkit.metrics.Quantile``: the scored errors sorted, the one at index
    ``int(n · percentage / 100)``; non-finite errors left out. Arguments and result as :func:`bad_pixels`."""
    if not 0 <= percentage < 100:
        raise ValueError(f"disparity_quantile_x100: percentage must be in [0, 100), got {percentage}")
    p, g, valid = _disparity_pixels(pred, gt, border, mask, precision)
    diffs = (p - g).abs() * 100
    valid = valid & diffs.isfinite()
    _scored(valid, "disparity_quantile_x100")
    scores = [diffs[b][valid[b]].sort().values[int(int(valid[b].sum()) * percentage / 100.0)]
              for b in range(p.shape[0])]
    return _per_map(torch.stack(scores).double(), pred)


def hci_general_metrics(pred: Tensor, gt: Tensor, *, precision: str = "float32") -> dict[str, float]:
    """The HCI toolkit's general metrics of one ``(H, W)`` map, in its order and names: MSE, BadPix(0.01),
    BadPix(0.03), BadPix(0.07), Q25 (``toolkit.utils.misc.get_general_metrics``), on the low-resolution scale
    (15-pixel border); float32 arithmetic as the toolkit's by default."""
    if pred.ndim != 2:
        raise ValueError(f"hci_general_metrics: one (H, W) map, got shape {tuple(pred.shape)}")
    scores = {"MSE": disparity_mse_x100(pred, gt, precision=precision)}
    for tau in (0.01, 0.03, 0.07):
        scores[f"BadPix({tau:.2f})"] = bad_pixels(pred, gt, tau, precision=precision)
    scores["Q25"] = disparity_quantile_x100(pred, gt, 25, precision=precision)
    return {name: float(value) for name, value in scores.items()}


def evaluate_hci(estimate: Tensor | np.ndarray | str | os.PathLike, scene_folder: str | os.PathLike, *,
                 precision: str = "float32", show: bool = True) -> dict[str, float]:
    """Score a disparity estimate of an HCI scene against its ``gt_disp_lowres.pfm`` as the evaluation toolkit's
    general metrics (:func:`hci_general_metrics`), and print them as one row of its table.

    Args:
        estimate: the centre view's disparity ``(H, W)`` (a tensor or array), or the path of a PFM file holding it
            (the toolkit's submission format, ``disp_maps/<scene>.pfm``).
        scene_folder: the scene's folder of the benchmark (with ``gt_disp_lowres.pfm``).
        precision: as :func:`bad_pixels`; ``"float32"``, the toolkit's.
        show: print the table (header and the scene's row).

    Returns:
        ``{"MSE": …, "BadPix(0.01)": …, "BadPix(0.03)": …, "BadPix(0.07)": …, "Q25": …}``.
    """
    from .data import read_pfm

    folder = Path(scene_folder)
    truth = folder / "gt_disp_lowres.pfm"
    if not truth.is_file():
        raise FileNotFoundError(f"{truth}: no ground truth (is {folder} an HCI scene with public disparity?)")
    gt = read_pfm(truth)
    estimate = read_pfm(estimate) if isinstance(estimate, (str, os.PathLike)) else torch.as_tensor(estimate)
    if tuple(estimate.shape) != tuple(gt.shape):
        raise ValueError(f"evaluate_hci: the estimate is {tuple(estimate.shape)}, {truth} is {tuple(gt.shape)}")
    scores = hci_general_metrics(estimate, gt, precision=precision)
    if show:
        print(f"{'scene':<14}" + "".join(f"{name:>14}" for name in scores))
        print(f"{folder.name:<14}" + "".join(f"{_format(name, v):>14}" for name, v in scores.items()))
    return scores


def _format(name: str, score: float) -> str:
    """The toolkit's ``format_score``: two decimals, a percent sign after BadPix and Q25."""
    return f"{score:.2f}" + ("" if name == "MSE" else "%")


# ------------------------------------------------------------------------------------ photo-consistency


def photo_consistency(lf: Tensor, disparity: Tensor, frame: Frame, *, mask: Tensor | None = None,
                      valid: Tensor | None = None) -> Tensor:
    """Mean absolute difference between the centre view and every other view warped onto it by a disparity map.

    A centre-view hogel ``h`` with disparity ``D`` (hogels per +1 direction index along x, lftorch's and HCI's
    convention) sees a point that direction ``j`` images at ``h + D·(j - j_c)``; each view is read there
    (bilinear) and compared with the centre view. Along y the point's disparity follows from its depth (equal
    to ``D`` on frames that are the same along both axes). Right labels give the floor set by noise, occlusions
    and interpolation; wrong ones misalign every textured pixel. Several maps per sample (``K``, e.g. the labels
    and the labels off by 0.5) are scored on the same hogels: those where every map's warped samples lie inside
    their views and have data, so that the errors compare.

    Args:
        lf: integral images ``(B, C, Ny·Ay, Nx·Ax)`` of ``frame``; ``Ax`` and ``Ay`` odd (a centre view).
        disparity: ``K`` centre-view maps per sample, ``(B, K, Ny, Nx)``.
        frame: the frame of ``lf``.
        mask: ``(B, 1, Ny, Nx)``, nonzero where the maps are valid.
        valid: ``(B, 1, Ny·Ay, Nx·Ax)``, nonzero where a ray of ``lf`` has data (``LightFieldAugmentation``'s
            ``valid``).

    Returns:
        ``(B, K)`` float64: the mean over channels, the views other than the centre and the scored hogels.
    """
    (ax, ay), (nx, ny) = frame.directions, frame.hogels
    if ax % 2 == 0 or ay % 2 == 0:
        raise ValueError(f"photo_consistency needs a centre view: odd direction counts, got {ax}×{ay}")
    batch = lf.shape[0]
    if disparity.ndim != 4 or disparity.shape[0] != batch or tuple(disparity.shape[2:]) != (ny, nx):
        raise ValueError(f"photo_consistency: disparity must be (B, K, Ny, Nx) = ({batch}, K, {ny}, {nx}), "
                         f"got shape {tuple(disparity.shape)}")
    views = to_views(lf, frame).double()  # (B, C, Ay, Ax, Ny, Nx)
    has_data = to_views(torch.ones_like(lf[:, :1]) if valid is None else valid, frame).double()
    centre = views[:, :, ay // 2, ax // 2]  # (B, C, Ny, Nx)
    weight = (has_data[:, 0, ay // 2, ax // 2] > 0)[:, None, None]  # (B, 1, 1, Ny, Nx), narrowed below
    if mask is not None:
        weight = weight & (mask[:, 0] > 0)[:, None, None]
    errors = []
    for k in range(disparity.shape[1]):
        err, inside = _warped_error(views, has_data, centre, disparity[:, k].double(), frame)
        errors.append(err)
        weight = weight & inside
    weight = weight.clone()
    weight[:, ay // 2, ax // 2] = False
    total = weight.flatten(1).sum(1)
    if not bool((total > 0).all()):
        raise ValueError("photo_consistency: no hogel of a sample has valid warped samples for every map")
    return torch.stack([(err * weight).flatten(1).sum(1) / total for err in errors], dim=1)


def _warped_error(views: Tensor, has_data: Tensor, centre: Tensor, dx: Tensor, frame: Frame) -> tuple[Tensor, Tensor]:
    """|view warped by the x-disparity ``dx (B, Ny, Nx)`` - centre view|, mean over channels, and where the
    warped sample is inside its view with data: both ``(B, Ay, Ax, Ny, Nx)``."""
    batch, channels, ay, ax, ny, nx = views.shape
    (a, b, c, d), (a_y, b_y, c_y, d_y) = (frame.affine(axis)[:2, :2].reshape(4).tolist() for axis in (0, 1))
    s = -(b + dx * a) / (dx * c + d)  # each point's distance from the frame
    dy = -(b_y + d_y * s) / (a_y + c_y * s)
    jy = torch.arange(ay, dtype=torch.float64).view(ay, 1, 1, 1) - (ay - 1) / 2
    jx = torch.arange(ax, dtype=torch.float64).view(1, ax, 1, 1) - (ax - 1) / 2
    hx = torch.arange(nx, dtype=torch.float64) + dx[:, None, None] * jx  # (B, 1, Ax, Ny, Nx)
    hy = torch.arange(ny, dtype=torch.float64).view(ny, 1) + dy[:, None, None] * jy  # (B, Ay, 1, Ny, Nx)
    hx, hy = torch.broadcast_tensors(hx, hy)
    inside = (hx >= -0.5) & (hx <= nx - 0.5) & (hy >= -0.5) & (hy <= ny - 0.5)
    grid = torch.stack([(hx + 0.5) * (2.0 / nx) - 1, (hy + 0.5) * (2.0 / ny) - 1], dim=-1).reshape(-1, ny, nx, 2)

    def warp(v: Tensor, mode: str) -> Tensor:  # (B, C', Ay, Ax, Ny, Nx) read at (hx, hy), view by view
        flat = v.permute(0, 2, 3, 1, 4, 5).reshape(-1, v.shape[1], ny, nx)
        out = F.grid_sample(flat, grid, mode=mode, padding_mode="border", align_corners=False)
        return out.reshape(batch, ay, ax, v.shape[1], ny, nx)

    err = (warp(views, "bilinear") - centre[:, None, None]).abs().mean(3)
    return err, inside & (warp(has_data, "nearest")[:, :, :, 0] > 0)

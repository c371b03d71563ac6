"""Accuracy measures: the seed paper's (MSE, PSNR, a difference image) and the light-field benchmarks'.

- :func:`mse`, :func:`psnr`, :func:`difference_image`: whole images, optionally masked (the seed's §5).
- :func:`light_field_psnr_ssim`: light-field super-resolution's convention (BasicLFSR, DistgSSR, the NTIRE LF
  challenge): PSNR and SSIM of every view on the Y channel, averaged over the views of each scene.
- :func:`bad_pixels`, :func:`disparity_mse_x100`: the HCI 4D light-field benchmark's BadPix(τ) and MSE×100 of a
  disparity map, both over the map less a 15-pixel border.
- :func:`photo_consistency`: how well a disparity map explains a light field (every view warped onto the centre
  view by it), a label check that needs no ground truth.

PSNR, SSIM and the bad-pixel count are kornia's (:mod:`kornia.metrics`).
"""

from __future__ import annotations

import math

import kornia.metrics
import torch
import torch.nn.functional as F
from torch import Tensor

from .frame import Frame
from .layout import to_views

__all__ = ["mse", "psnr", "psnr_of_mse", "difference_image", "luma", "light_field_psnr_ssim", "bad_pixels", "disparity_mse_x100",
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


def light_field_psnr_ssim(pred: Tensor, target: Tensor, frame: Frame, *, border: int = 0) -> tuple[Tensor, Tensor]:
    """PSNR (dB) and SSIM of every view on the Y channel, averaged over the views of each light field.

    The LF super-resolution convention (BasicLFSR's ``cal_metrics``): views compared one by one, RGB reduced to
    :func:`luma`, values in [0, 1] (peak 1); SSIM as Wang et al. (11×11 Gaussian window, σ = 1.5, averaged
    where the window fits: kornia's ``padding="valid"``; scikit-image matches it with ``gaussian_weights=True,
    use_sample_covariance=False``). Report a dataset as the mean of its scenes.

    Args:
        pred, target: integral images of ``frame``, ``(B, C, H, W)`` or ``(C, H, W)``, C = 1 or 3.
        frame: their frame.
        border: pixels of each view left out on every side (some papers crop a few).

    Returns:
        ``(psnr, ssim)``, each ``(B,)`` (0-dim without a batch dimension), float64.
    """
    _check(pred, target)
    views = [to_views(x if x.ndim == 4 else x[None], frame).double() for x in (pred, target)]
    (ax, ay), (nx, ny) = frame.directions, frame.hogels
    if 2 * border >= min(nx, ny):
        raise ValueError(f"border {border} leaves nothing of {nx}×{ny}-pixel views")
    batch = views[0].shape[0]
    # (B, C, Ay, Ax, Ny, Nx) -> one image per view (B·Ay·Ax, C, Ny, Nx), then Y
    p, t = (luma(v.permute(0, 2, 3, 1, 4, 5).reshape(batch * ay * ax, -1, ny, nx)) for v in views)
    if border:
        p, t = p[..., border:-border, border:-border], t[..., border:-border, border:-border]
    view_psnr = torch.stack([kornia.metrics.psnr(p[k], t[k], 1.0) for k in range(p.shape[0])])
    view_ssim = kornia.metrics.ssim(p, t, 11, max_val=1.0, padding="valid").mean(dim=(1, 2, 3))
    out = tuple(m.reshape(batch, ay * ax).mean(1) for m in (view_psnr, view_ssim))
    return out if pred.ndim == 4 else (out[0][0], out[1][0])


# ------------------------------------------------------------------------------------ disparity (HCI)


def _disparity_pixels(pred: Tensor, gt: Tensor, border: int, mask: Tensor | None) -> tuple[Tensor, Tensor, Tensor]:
    """Maps ``(B, 1, H, W)`` or ``(H, W)`` as ``(B, h, w)`` float64 with the border cut, and the mask to score."""
    _check(pred, gt)
    if pred.ndim not in (2, 4) or (pred.ndim == 4 and pred.shape[1] != 1):
        raise ValueError(f"disparity maps are (B, 1, H, W) or (H, W), got shape {tuple(pred.shape)}")
    shape = pred.shape
    pred, gt = (x.reshape(-1, *shape[-2:]).double() for x in (pred, gt))
    valid = torch.ones_like(pred, dtype=torch.bool) if mask is None else torch.broadcast_to(
        mask.reshape(-1, *mask.shape[-2:]) > 0, pred.shape)
    if 2 * border >= min(shape[-2:]):
        raise ValueError(f"border {border} leaves nothing of a {shape[-1]}×{shape[-2]} map")
    cut = (slice(None), slice(border, shape[-2] - border), slice(border, shape[-1] - border))
    return pred[cut], gt[cut], valid[cut]


def _per_map(values: Tensor, like: Tensor) -> Tensor:
    return values if like.ndim == 4 else values[0]


def bad_pixels(pred: Tensor, gt: Tensor, threshold: float = 0.07, *, border: int = HCI_BORDER,
               mask: Tensor | None = None) -> Tensor:
    """BadPix(τ) of the HCI benchmark: the percentage of pixels whose disparity error exceeds ``threshold``.

    Args:
        pred, gt: disparity maps ``(B, 1, H, W)`` or ``(H, W)``.
        threshold: τ, in disparity units (0.07 for BadPix(0.07); also reported: 0.03, 0.01).
        border: pixels left out on every side (the benchmark's 15).
        mask: optional ``(B, 1, H, W)``/``(H, W)``, nonzero where to score (e.g. the valid mask of a label).

    Returns:
        percentages ``(B,)`` (0-dim for an ``(H, W)`` map), float64.

    Example:
        >>> gt = torch.zeros(1, 1, 40, 40)
        >>> float(bad_pixels(gt + 0.1, gt)), float(bad_pixels(gt + 0.05, gt))
        (100.0, 0.0)
    """
    p, g, valid = _disparity_pixels(pred, gt, border, mask)
    scores = [100 * kornia.metrics.mean_bad_pixel_error(p[b], g[b], threshold, valid_mask=valid[b])
              for b in range(p.shape[0])]
    return _per_map(torch.stack(scores), pred)


def disparity_mse_x100(pred: Tensor, gt: Tensor, *, border: int = HCI_BORDER, mask: Tensor | None = None) -> Tensor:
    """MSE×100 of the HCI benchmark: 100 × the mean squared disparity error, over the map less ``border``.

    Arguments and result as :func:`bad_pixels`.
    """
    p, g, valid = _disparity_pixels(pred, gt, border, mask)
    if not bool(valid.flatten(1).any(1).all()):
        raise ValueError("disparity_mse_x100: the mask selects no pixel of a map")
    err = torch.where(valid, (p - g) ** 2, 0.0)
    return _per_map(100 * err.flatten(1).sum(1) / valid.flatten(1).sum(1), pred)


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

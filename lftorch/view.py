"""The display simulator (the seed paper's §2.4): perspective views rendered from a light field.

A pinhole at ``eye = (x, y, z)`` looks along +z. Pixel ``(r, c)`` of a ``W×H`` view has slopes::

    sx = ((c + 0.5) / W · 2 − 1) · tan(h / 2)
    sy = ((r + 0.5) / H · 2 − 1) · tan(h / 2) · H / W

or, with a ``look_at`` point, those slopes plus the one from the eye to that point (a shifted sensor, as the
cameras of an array have: the point stays at the view's centre wherever the eye is). Its ray is looked up in
the light field where it crosses the frame's plane: position ``eye + s·(z_f − z_e)``,
slope ``s``, mapped to hogel and direction indices by the frame's inverse affine map and interpolated
4D-multilinearly (0 outside the light field). Like translation, the lookup is separable: columns depend only
on the x-axis of the frame and rows only on the y-axis, so it runs on the same kernel
(:func:`lftorch.translation.sample_rays`).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from .frame import Frame
from .translation import MODES, check_light_field, ray_mask, sample_rays

__all__ = ["render", "pinhole_slopes", "viewing_zone", "sweep"]


def pinhole_slopes(fov_deg: float, size: tuple[int, int], device=None) -> tuple[Tensor, Tensor]:
    """Slopes ``(sx (W,), sy (H,))`` of a ``size = (W, H)`` pinhole view with horizontal field of view ``fov_deg``."""
    if not 0 < fov_deg < 180:
        raise ValueError(f"fov_deg must lie in (0, 180), got {fov_deg}")
    width, height = size
    if width < 1 or height < 1:
        raise ValueError(f"size must be (W, H) with W, H >= 1, got {size}")
    half = math.tan(math.radians(fov_deg) / 2)
    kw = dict(dtype=torch.float64, device=device)
    sx = ((torch.arange(width, **kw) + 0.5) / width * 2 - 1) * half
    sy = ((torch.arange(height, **kw) + 0.5) / height * 2 - 1) * half * height / width
    return sx, sy


def render(lf: Tensor, frame: Frame, eye, fov_deg: float, size: tuple[int, int], *, mode: str = "bilinear",
           return_mask: bool = False, look_at=None) -> Tensor | tuple[Tensor, Tensor]:
    """Render the view a pinhole at ``eye`` sees of a light field.

    Args:
        lf: integral image of ``frame``, ``(B, C, Ny·Ay, Nx·Ax)`` or ``(C, Ny·Ay, Nx·Ax)``.
        frame: its frame.
        eye: ``(x, y, z)`` — floats, a tensor ``(3,)`` or one per sample ``(B, 3)``; differentiable.
        fov_deg: horizontal field of view of the view.
        size: ``(W, H)`` of the view in pixels.
        mode: interpolation, ``"bilinear"`` (4D multilinear) by default.
        return_mask: also return where the view's rays met the light field.
        look_at: ``(x, y, z)`` that the view's centre sees (its sensor shifted, its axis still along +z); by
            default the view looks straight ahead.

    Returns:
        ``(B, C, H, W)`` (``(C, H, W)`` for an unbatched input), and the mask ``(B, 1, H, W)`` if asked.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    check_light_field(lf, frame)
    unbatched = lf.ndim == 3
    x = lf.unsqueeze(0) if unbatched else lf
    batch = x.shape[0]
    eye = torch.as_tensor(eye, device=x.device)
    if eye.shape not in ((3,), (batch, 3)):
        raise ValueError(f"eye must be (x, y, z) or a tensor ({batch}, 3), got shape {tuple(eye.shape)}")
    eye = eye.to(torch.float64).expand(batch, 3)
    sx, sy = pinhole_slopes(fov_deg, size, device=x.device)
    depth = frame.z - eye[:, 2:3]  # (B, 1): from the eye to the frame's plane
    if look_at is not None:
        target = torch.as_tensor(look_at, dtype=torch.float64, device=x.device)
        if target.shape != (3,):
            raise ValueError(f"look_at must be (x, y, z), got {look_at!r}")
        shift = (target[:2] - eye[:, :2]) / (target[2] - eye[:, 2:3])  # (B, 2): the slope to the point
        sx, sy = sx + shift[:, :1], sy + shift[:, 1:]
    coords = []
    for axis, slopes in ((0, sx), (1, sy)):
        position = eye[:, axis:axis + 1] + slopes * depth  # (B, K)
        inverse = frame.inverse_affine(axis).to(x.device)
        i = inverse[0, 0] * position + inverse[0, 1] * slopes + inverse[0, 2]
        j = inverse[1, 0] * position + inverse[1, 1] * slopes + inverse[1, 2]
        coords.append((i, j))
    (ix, jx), (iy, jy) = coords
    # columns: one ray per column (M = 1, K = W); rows: one per row (M = H, K = 1)
    out, valid_x, valid_y = sample_rays(x, frame, (ix[:, None, :], jx[:, None, :]),
                                        (iy[:, :, None], jy[:, :, None]), mode)
    out = out[0] if unbatched else out
    if not return_mask:
        return out
    mask = ray_mask(valid_x, valid_y).to(lf.dtype)
    return out, (mask[0] if unbatched else mask)


def viewing_zone(frame: Frame) -> tuple[float, float]:
    """``(z_eye, reach)``: where eyes look at ``frame`` from, and how far from its centre (along x) they may go.

    For a frame converging on ``z_c`` (a camera array) the eyes are on that plane, at most where its outermost
    directions point: ``reach = (A−1)/A · tan(fov/2) · (z − z_c)`` — the cameras, each of which sees the whole
    frame. A parallel frame (a display) is viewed from ``V = W/tan(fov/2)`` in front, and an eye sees all of it
    within ``reach = (A−1)/A · tan(fov/2) · V − W/2`` of its centre.
    """
    zc = frame.convergence_z[0]
    distance = frame.size[0] / frame.slope_range[0] if zc is None else frame.z - zc
    reach = (frame.directions[0] - 1) / frame.directions[0] * frame.slope_range[0] * abs(distance)
    return frame.z - distance, reach if zc is not None else max(0.0, reach - frame.size[0] / 2)


def sweep(lfs: list[tuple[Tensor, Frame]], count: int = 9, *, size: tuple[int, int] | None = None,
          mode: str = "bilinear", progress: bool = False) -> Tensor:
    """Views of several light fields from the same eyes, swept along x across the first one's viewing zone.

    Args:
        lfs: ``(lf (C, H, W), frame)`` pairs; the first one's frame sets the eyes (:func:`viewing_zone`), the
            view (its frame filling it: the view looks at the frame's centre) and the view's size.
        count: eyes, evenly spaced over ``[−reach, reach]`` (one eye looks from the centre).
        size: ``(W, H)`` of each view; default the first frame's hogels.
        mode: interpolation.
        progress: a progress bar over the eyes (tqdm, on stderr).

    Returns:
        ``(count, len(lfs), C, H, W)``: view ``[k, n]`` is light field ``n`` seen from eye ``k``.
    """
    if not lfs:
        raise ValueError("sweep needs at least one light field")
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    if len({lf.shape[0] for lf, _ in lfs}) != 1:
        raise ValueError(f"the light fields differ in channels: {[lf.shape[0] for lf, _ in lfs]}")
    first = lfs[0][1]
    z_eye, reach = viewing_zone(first)
    (cx, cy), (wx, wy) = first.center, first.size
    fov_deg = 2 * math.degrees(math.atan(wx / 2 / abs(first.z - z_eye)))
    size = size or (first.hogels[0], max(1, round(first.hogels[0] * wy / wx)))
    offsets = torch.linspace(-reach, reach, count, dtype=torch.float64) if count > 1 else torch.zeros(1)
    eyes = torch.stack([cx + offsets, torch.full_like(offsets, cy), torch.full_like(offsets, z_eye)], dim=1)
    if progress:
        from tqdm.auto import tqdm

        eyes = tqdm(eyes, desc="rendering views", unit="eye", leave=False)
    # one eye at a time: a batch of eyes would need the light field once per eye
    return torch.stack([torch.stack([render(lf, frame, eye, fov_deg, size, mode=mode, look_at=(cx, cy, first.z))
                                     for lf, frame in lfs]) for eye in eyes])

"""Accuracy measures of the seed paper's §5: MSE, PSNR and a difference image, optionally masked."""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = ["mse", "psnr", "difference_image"]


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
    err = mse(a, b, mask)
    return math.inf if err == 0 else 10 * math.log10(peak**2 / err)


def difference_image(a: Tensor, b: Tensor, gain: float = 1.0) -> Tensor:
    """``|a - b| · gain`` clipped to ``[0, 1]``, for viewing (same shape as the inputs)."""
    _check(a, b)
    return ((a.float() - b.float()).abs() * gain).clamp(0, 1)

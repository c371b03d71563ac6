"""Light-field augmentations for kornia pipelines (``kornia.augmentation.AugmentationSequential``).

- :class:`RandomFrameTranslation`: moves each sample's frame by its own random Δz — a physically exact
  augmentation that changes every disparity by the same known amount (:func:`disparity_shift`).
- :class:`RandomLightFieldHorizontalFlip`, :class:`RandomLightFieldVerticalFlip`: the mirror image of the
  scene. A mirror reverses hogel positions *and* ray slopes; in an integral image (hogel-major,
  DESIGN.md §3) that is exactly the flip of the whole image, whereas flipping each view alone would
  reverse the parallax and make the light field unphysical.
- :class:`RandomLightFieldTranspose`: swaps x and y (square, symmetric frames), the integral image's transpose.

All take integral images ``(B, C, Ny·Ay, Nx·Ax)`` of one :class:`~lftorch.Frame` and check the shape.
"""

from __future__ import annotations

from typing import Any, Dict, Optional, Tuple

import torch
from kornia.augmentation import AugmentationBase2D, GeometricAugmentationBase2D, RandomHorizontalFlip, RandomVerticalFlip
from kornia.augmentation import random_generator as rg
from torch import Tensor

from .frame import Frame
from .translation import MODES, translate

__all__ = [
    "RandomFrameTranslation",
    "RandomLightFieldHorizontalFlip",
    "RandomLightFieldVerticalFlip",
    "RandomLightFieldTranspose",
    "disparity",
    "disparity_shift",
]


def _check_shape(name: str, input: Tensor, frame: Frame) -> None:
    if tuple(input.shape[-2:]) != frame.image_shape:
        raise ValueError(f"{name}: input of shape {tuple(input.shape)} is not an integral image of the "
                         f"{frame.describe()}, which is (..., {frame.image_shape[0]}, {frame.image_shape[1]})")


class RandomFrameTranslation(AugmentationBase2D):
    r"""Translate each light field of a batch by its own random Δz, keeping its frame.

    The output is the light field the same frame would have recorded at ``frame.z + Δz`` (DESIGN.md §2): every
    disparity changes by :func:`disparity_shift` of that Δz; rays the moved frame sees but the original did not
    are 0. Masks (``data_keys=["input", "mask"]``) move with nearest sampling; an all-ones mask comes out as the
    validity mask. The sampled Δz per sample is ``aug._params["dz"]``.

    Args:
        frame: the frame of the input light fields.
        dz: range ``(lo, hi)`` of the uniform Δz; ``(v, v)`` always moves by ``v``.
        p: probability of translating each sample.
        same_on_batch: one Δz for the whole batch.
        keepdim: keep a ``(C, H, W)`` input's shape.
        mode: ``"nearest"``, ``"bilinear"`` or ``"bicubic"``.

    Shape:
        - Input: ``(C, Ny·Ay, Nx·Ax)`` or ``(B, C, Ny·Ay, Nx·Ax)``
        - Output: ``(B, C, Ny·Ay, Nx·Ax)``

    Examples:
        >>> import torch, kornia.augmentation as K
        >>> frame = Frame(hogels=16, directions=5, fov_deg=30, size=4)
        >>> aug = RandomFrameTranslation(frame, dz=(-1.0, 1.0), p=1.0)
        >>> lf = torch.rand(2, 3, 80, 80)
        >>> out = aug(lf)
        >>> out.shape, aug._params["dz"].shape
        (torch.Size([2, 3, 80, 80]), torch.Size([2]))
        >>> bool((aug(lf, params=aug._params) == out).all())
        True
        >>> seq = K.AugmentationSequential(aug, data_keys=["input", "mask"])
        >>> out, valid = seq(lf, torch.ones(2, 1, 80, 80))
    """

    def __init__(self, frame: Frame, dz: Tuple[float, float] = (-1.0, 1.0), p: float = 0.5,
                 same_on_batch: bool = False, keepdim: bool = False, mode: str = "bilinear") -> None:
        super().__init__(p=p, same_on_batch=same_on_batch, keepdim=keepdim)
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        lo, hi = dz
        if not lo <= hi:
            raise ValueError(f"dz must be a range (lo, hi) with lo <= hi, got {dz}")
        self._param_generator = rg.PlainUniformGenerator(((float(lo), float(hi)), "dz", None, None))
        self.flags = {"frame": frame, "mode": mode}

    def _translate(self, input: Tensor, params: Dict[str, Tensor], frame: Frame, mode: str) -> Tensor:
        _check_shape(type(self).__name__, input, frame)
        return translate(input, frame, frame, mode=mode, dz=params["dz"].to(input.device))

    def apply_transform(self, input: Tensor, params: Dict[str, Tensor], flags: Dict[str, Any],
                        transform: Optional[Tensor] = None) -> Tensor:
        return self._translate(input, params, flags["frame"], flags["mode"])

    def apply_non_transform_mask(self, input: Tensor, params: Dict[str, Tensor], flags: Dict[str, Any],
                                 transform: Optional[Tensor] = None) -> Tensor:
        return input

    def apply_transform_mask(self, input: Tensor, params: Dict[str, Tensor], flags: Dict[str, Any],
                             transform: Optional[Tensor] = None) -> Tensor:
        return self._translate(input, params, flags["frame"], "nearest")


class _FrameChecked:
    """Mixin: refuse inputs that are not integral images of ``self.frame``."""

    def apply_transform(self, input: Tensor, params: Dict[str, Tensor], flags: Dict[str, Any],
                        transform: Optional[Tensor] = None) -> Tensor:
        _check_shape(type(self).__name__, input, self.frame)
        return super().apply_transform(input, params, flags, transform)


class RandomLightFieldHorizontalFlip(_FrameChecked, RandomHorizontalFlip):
    r"""Mirror the scene left-right: hogels ``hx -> Nx-1-hx`` and directions ``ax -> Ax-1-ax`` together.

    Args:
        frame: the frame of the input light fields (mirrored about its centre, so it maps onto itself).
        p, same_on_batch, keepdim: as :class:`kornia.augmentation.RandomHorizontalFlip`.

    Shape:
        - Input: ``(C, Ny·Ay, Nx·Ax)`` or ``(B, C, Ny·Ay, Nx·Ax)``; Output: ``(B, C, Ny·Ay, Nx·Ax)``
    """

    def __init__(self, frame: Frame, p: float = 0.5, same_on_batch: bool = False, keepdim: bool = False) -> None:
        super().__init__(p=p, same_on_batch=same_on_batch, keepdim=keepdim)
        self.frame = frame


class RandomLightFieldVerticalFlip(_FrameChecked, RandomVerticalFlip):
    r"""Mirror the scene top-bottom: hogels ``hy -> Ny-1-hy`` and directions ``ay -> Ay-1-ay`` together.

    Args and Shape as :class:`RandomLightFieldHorizontalFlip`.
    """

    def __init__(self, frame: Frame, p: float = 0.5, same_on_batch: bool = False, keepdim: bool = False) -> None:
        super().__init__(p=p, same_on_batch=same_on_batch, keepdim=keepdim)
        self.frame = frame


class RandomLightFieldTranspose(_FrameChecked, GeometricAugmentationBase2D):
    r"""Swap x and y: hogel ``(hx, hy) -> (hy, hx)`` and direction ``(ax, ay) -> (ay, ax)``.

    Only for frames that are the same along both axes (hogels, directions, fov, size, centre), so that the
    swapped light field has the same frame; the integral image is then simply transposed.

    Args:
        frame: the frame of the input light fields.
        p, same_on_batch, keepdim: as the other kornia augmentations.
    """

    def __init__(self, frame: Frame, p: float = 0.5, same_on_batch: bool = False, keepdim: bool = False) -> None:
        super().__init__(p=p, same_on_batch=same_on_batch, keepdim=keepdim)
        swapped = {k: getattr(frame, k)[::-1] for k in ("hogels", "directions", "fov_deg", "size", "center")}
        if frame.replace(**swapped) != frame:
            raise ValueError(f"RandomLightFieldTranspose needs a frame that is the same along x and y, got "
                             f"{frame.describe()}, fov {list(frame.fov_deg)}, size {list(frame.size)}, "
                             f"center {list(frame.center)}")
        self.frame = frame

    def compute_transformation(self, input: Tensor, params: Dict[str, Tensor], flags: Dict[str, Any]) -> Tensor:
        swap = torch.tensor([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], device=input.device, dtype=input.dtype)
        return swap.expand(input.shape[0], 3, 3)

    def apply_transform(self, input: Tensor, params: Dict[str, Tensor], flags: Dict[str, Any],
                        transform: Optional[Tensor] = None) -> Tensor:
        return input.transpose(-2, -1)

    def inverse_transform(self, input: Tensor, flags: Dict[str, Any], transform: Optional[Tensor] = None,
                          size: Optional[Tuple[int, int]] = None) -> Tensor:
        return input.transpose(-2, -1)


def disparity(frame: Frame, z_point: Tensor | float, axis: int = 0, z: Tensor | float | None = None) -> Tensor:
    """Disparity of a scene point at depth ``z_point`` on ``frame``: how many hogels its image moves from one
    direction to the next (``+1`` in direction index) along ``axis``.

    Parallel frames: ``-Δt·(z_point - z)/p``; convergent ones scale that by ``(z_c - z)/(z_c - z_point)``.
    ``z`` overrides the frame's position (a tensor broadcasts against ``z_point``).
    """
    z_point = torch.as_tensor(z_point, dtype=torch.float64)
    z = torch.as_tensor(frame.z if z is None else z, dtype=torch.float64)
    d = -frame.angular_step[axis] * (z_point - z) / frame.hogel_pitch[axis]
    if frame.convergence is not None:
        d = d * (frame.convergence - z) / (frame.convergence - z_point)
    return d


def disparity_shift(frame: Frame, dz: Tensor | float, z_point: Tensor | float | None = None) -> Tensor:
    """How much translating ``frame`` by ``dz`` changes a disparity (:func:`disparity`): ``(..., 2)`` for (x, y).

    For a parallel frame it is ``dz·Δt/p`` whatever the depth: a training loop adds it to its disparity labels.
    A convergent frame's change depends on the point's depth, which must then be given as ``z_point``
    (broadcast against ``dz``).
    """
    dz = torch.as_tensor(dz, dtype=torch.float64)
    if frame.convergence is not None and z_point is None:
        raise ValueError("disparity_shift: a convergent frame's disparity change depends on depth; pass z_point")
    z_point = torch.zeros(()) if z_point is None else z_point  # any depth: a parallel frame's shift is uniform
    return torch.stack([disparity(frame, z_point, axis, frame.z + dz) - disparity(frame, z_point, axis)
                        for axis in (0, 1)], dim=-1)

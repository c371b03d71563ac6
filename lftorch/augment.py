"""Light-field augmentations whose labels follow the geometry, for training loops and kornia pipelines.

Every augmentation here is a kornia augmentation (``kornia.augmentation.AugmentationSequential`` moves images
and integral-image masks through it) and also moves a light field's *labels*: :class:`LightFieldAugmentation`
chains them over a batch of integral images with, optionally, a centre-view disparity map and its valid mask.

- :class:`RandomFrameTranslation`: moves each sample's frame by its own random Δz — the exact, continuous form
  of the refocusing augmentations; every disparity changes by the amount for its depth
  (:func:`translated_disparity`) and the map is re-sampled onto the moved hogels.
- :class:`RandomLightFieldHorizontalFlip`, :class:`RandomLightFieldVerticalFlip`: the mirror image of the
  scene. A mirror reverses hogel positions *and* ray slopes; in an integral image (hogel-major, DESIGN.md §3)
  that is exactly the flip of the whole image (flipping each view alone would reverse the parallax).
- :class:`RandomLightFieldTranspose`, :class:`RandomLightFieldRot90`: swap x and y, rotate the scene by 90°
  (frames that are the same along both axes): the transpose / rotation of the whole integral image.
- :class:`RandomLightFieldCrop`: a random window of hogels, all directions kept, with the exact frame of it.
- :class:`RandomLightFieldScale`: EPINET's scale step — a window of ``k·w × k·h`` hogels averaged down to
  ``w × h``, so disparities (hogels per direction step) divide by ``k``.

**Disparity** is lftorch's: how many hogels a point's image moves from one direction to the next (+1 in
direction index) along x, which equals the HCI benchmark's (:func:`disparity`). A disparity map is that of the
*centre view*, the direction ``(A-1)/2`` of each axis, indexed by hogel: ``(B, 1, Ny, Nx)``. Flips, transposes
and rotations move the map and keep its values (on the frames they accept, x and y disparities agree); crops cut
it; translation corrects it; scaling divides it.

Samples an augmentation skips (``p < 1``) are left as they are and their parameters say so (``dz = 0``,
``k = 0``), so ``aug._params`` can be used as it is.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Dict, List, Optional, Sequence, Tuple

import torch
import torch.nn.functional as F
from kornia.augmentation import AugmentationBase2D, GeometricAugmentationBase2D, RandomHorizontalFlip, RandomVerticalFlip
from kornia.augmentation import random_generator as rg
from torch import Tensor, nn

from .disparity import disparity, disparity_shift, translated_disparity
from .frame import Frame
from .translation import MODES, source_coordinates, translate

__all__ = [
    "LightFieldAugmentation",
    "RandomFrameTranslation",
    "RandomLightFieldHorizontalFlip",
    "RandomLightFieldVerticalFlip",
    "RandomLightFieldTranspose",
    "RandomLightFieldRot90",
    "RandomLightFieldCrop",
    "RandomLightFieldScale",
    "disparity",
    "disparity_shift",
    "translated_disparity",
]


def _check_shape(name: str, input: Tensor, frame: Frame) -> None:
    if tuple(input.shape[-2:]) != frame.image_shape:
        raise ValueError(f"{name}: input of shape {tuple(input.shape)} is not an integral image of the "
                         f"{frame.describe()}, which is (..., {frame.image_shape[0]}, {frame.image_shape[1]})")


# ------------------------------------------------------------------------------------------- the batch


@dataclass
class _Batch:
    """What :class:`LightFieldAugmentation` carries through its augmentations."""

    lf: Tensor  # (B, C, H, W)
    valid: Tensor  # (B, 1, H, W): 1 where a ray has data
    disparity: Optional[Tensor]  # (B, 1, Ny, Nx)
    mask: Tensor  # (B, 1, Ny, Nx)
    frames: List[Frame]


def _where(applied: Tensor, new: Tensor, old: Tensor) -> Tensor:
    return torch.where(applied.to(old.device).view(-1, *([1] * (old.ndim - 1))), new, old)


def _applied(params: Dict[str, Tensor]) -> Tensor:
    return torch.atleast_1d(params["batch_prob"] > 0.5)


def _transposed(frame: Frame) -> Frame:
    """The frame of the transposed integral image: every per-axis pair swapped."""
    return Frame.from_dict({k: v[::-1] if isinstance(v, list) and len(v) == 2 else v
                            for k, v in frame.to_dict().items()})


def _mirrored(frame: Frame, axis: int) -> Frame:
    """The frame of the light field mirrored along ``axis`` (hogels and directions reversed together), the scene
    mirrored about the frame's ``center``: sample ``(i, j)`` takes the mirror of ray ``(N-1-i, A-1-j)``, which keeps
    the map's linear part and position row and negates the central slope. A frame aimed along its normal maps
    onto itself; a crop of a convergent one (an oblique central ray) onto its mirror twin."""
    slope = list(frame.slope_center)
    if abs(slope[axis]) <= 1e-12 * frame.angular_step[axis]:  # aimed along the normal, up to rounding
        return frame
    slope[axis] = -slope[axis]
    return frame.replace(slope_center=tuple(slope))


def _same_rays(f: Frame, g: Frame) -> bool:
    """Whether two frames sample the same rays in the same order, up to float64 rounding."""
    if (f.hogels, f.directions, f.z) != (g.hogels, g.directions, g.z):
        return False
    for axis in (0, 1):
        m, n = f.affine(axis), g.affine(axis)
        if not torch.allclose(m, n, rtol=1e-12, atol=1e-12 * float(m.abs().max())):
            return False
    return True


class _Labelled:
    """Mixin of the augmentations :class:`LightFieldAugmentation` chains: ``self.frame`` is the frame of the
    input, ``apply_batch`` moves a :class:`_Batch` with the parameters ``forward_parameters`` drew."""

    frame: Frame

    def apply_batch(self, batch: _Batch, params: Dict[str, Tensor]) -> _Batch:
        raise NotImplementedError

    @property
    def output_frame(self) -> Frame:
        """The frame (up to its position) of what this augmentation returns: the input frame of the next one."""
        return self.frame

    def apply_non_transform_mask(self, input: Tensor, params: Dict[str, Tensor], flags: Dict[str, Any],
                                 transform: Optional[Tensor] = None) -> Tensor:
        return input  # kornia's mask path: skipped samples keep their masks


# ------------------------------------------------------------------------------------------- translation


class RandomFrameTranslation(_Labelled, AugmentationBase2D):
    r"""Translate each light field of a batch by its own random Δz.

    The output is the light field the frame moved to ``frame.z + Δz`` records (DESIGN.md §2): with ``keep="fov"``
    (the default) the moved frame is ``frame.replace(z=frame.z + Δz)``; with ``keep="convergence"`` it is
    ``frame.moved(Δz, keep="convergence")``, whose directions still end on a camera array's cameras — the
    continuous form of the refocusing augmentations (each camera's image shifted), with no interpolation between
    cameras. The two agree on parallel frames. Every disparity changes by the amount for its depth
    (:func:`translated_disparity`); rays the moved frame sees but the original did not are 0. Masks
    (``data_keys=["input", "mask"]``) move with nearest sampling; an all-ones mask comes out as the validity
    mask. The Δz per sample is ``aug._params["dz"]``, 0 for the samples ``p`` left alone.

    In :class:`LightFieldAugmentation` the disparity map is re-sampled onto the moved hogels: each centre-view
    ray of the moved frame is a centre-view ray of the original (a camera array's centre view is a pinhole camera
    that stays put; a parallel frame's looks straight ahead), so each moved hogel takes the label of the point
    the original saw along it (``label_mode``, nearest by default, so that no label mixes depths at an
    occlusion), corrected for the move; hogels whose ray leaves the original frame are masked out.

    Args:
        frame: the frame of the input light fields.
        dz: range ``(lo, hi)`` of the uniform Δz; ``(v, v)`` always moves by ``v``.
        p: probability of translating each sample.
        same_on_batch: one Δz for the whole batch.
        keepdim: keep a ``(C, H, W)`` input's shape.
        mode: ``"nearest"``, ``"bilinear"`` or ``"bicubic"`` for the light field.
        keep: ``"fov"`` or ``"convergence"``: how a convergent frame moves (:meth:`Frame.moved`).
        label_mode: ``"nearest"`` or ``"bilinear"`` for the disparity map.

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
                 same_on_batch: bool = False, keepdim: bool = False, mode: str = "bilinear", keep: str = "fov",
                 label_mode: str = "nearest") -> None:
        super().__init__(p=p, same_on_batch=same_on_batch, keepdim=keepdim)
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if keep not in ("fov", "convergence"):
            raise ValueError(f"keep must be 'fov' or 'convergence', got {keep!r}")
        if label_mode not in ("nearest", "bilinear"):
            raise ValueError(f"label_mode must be 'nearest' or 'bilinear', got {label_mode!r}")
        lo, hi = dz
        if not lo <= hi:
            raise ValueError(f"dz must be a range (lo, hi) with lo <= hi, got {dz}")
        self._param_generator = rg.PlainUniformGenerator(((float(lo), float(hi)), "dz", None, None))
        self.flags = {"frame": frame, "mode": mode, "keep": keep, "label_mode": label_mode}
        self.frame = frame

    def forward_parameters(self, batch_shape: Tuple[int, ...]) -> Dict[str, Tensor]:
        params = super().forward_parameters(batch_shape)
        params["dz"] = torch.where(_applied(params), params["dz"], torch.zeros_like(params["dz"]))
        return params

    def _moved(self, frame: Frame, dz: float) -> Frame:
        """The frame a sample of ``frame`` translated by ``dz`` lies on."""
        if dz == 0:
            return frame
        return frame.replace(z=frame.z + dz) if self.flags["keep"] == "fov" else frame.moved(dz, keep="convergence")

    def _translate(self, input: Tensor, dz: Tensor, frame: Frame, mode: str, return_mask: bool = False):
        _check_shape(type(self).__name__, input, frame)
        dz = dz.to(input.device)
        if self.flags["keep"] == "fov" or all(zc is None for zc in frame.convergence_z):  # dst = frame at z + dz
            return translate(input, frame, frame, mode=mode, dz=dz, return_mask=return_mask)
        outs = [translate(input[b:b + 1], frame, self._moved(frame, float(dz[b])), mode=mode, dz=dz[b:b + 1],
                          return_mask=return_mask) for b in range(input.shape[0])]
        return tuple(map(torch.cat, zip(*outs))) if return_mask else torch.cat(outs)

    def apply_transform(self, input: Tensor, params: Dict[str, Tensor], flags: Dict[str, Any],
                        transform: Optional[Tensor] = None) -> Tensor:
        return self._translate(input, params["dz"], flags["frame"], flags["mode"])

    def apply_transform_mask(self, input: Tensor, params: Dict[str, Tensor], flags: Dict[str, Any],
                             transform: Optional[Tensor] = None) -> Tensor:
        return self._translate(input, params["dz"], flags["frame"], "nearest")

    def apply_batch(self, batch: _Batch, params: Dict[str, Tensor]) -> _Batch:
        dz = params["dz"].to(torch.float64)
        moved = [self._moved(f, d) for f, d in zip(batch.frames, dz.tolist())]
        out = replace(batch, lf=batch.lf.clone(), valid=batch.valid.clone(), mask=batch.mask.clone(),
                      disparity=None if batch.disparity is None else batch.disparity.clone(), frames=moved)
        for frame in dict.fromkeys(batch.frames):  # samples of one frame translate together; dz = 0 stay as they are
            idx = [k for k, f in enumerate(batch.frames) if f == frame and dz[k] != 0]
            if not idx:
                continue
            out.lf[idx], has_data = self._translate(batch.lf[idx], dz[idx], frame, self.flags["mode"], True)
            valid = batch.valid[idx]
            out.valid[idx] = has_data if bool((valid == 1).all()) else self._translate(valid, dz[idx], frame, "nearest")
            disp, out.mask[idx] = _translated_maps(frame, [moved[k] for k in idx], dz[idx],
                                                   None if batch.disparity is None else batch.disparity[idx],
                                                   batch.mask[idx], self.flags["label_mode"])
            if disp is not None:
                out.disparity[idx] = disp
        return out


def _centre_view_sources(src: Frame, dst: Frame, dz: Tensor, axis: int) -> Tensor:
    """``(N,)``: the (fractional) hogel of ``src`` whose centre-view ray each centre-view hogel of ``dst``
    (``src`` moved by ``dz``) sees along. The source map is affine in the direction index, so an even count's
    centre is the mean of its two middle directions."""
    i, j = (v[0] for v in source_coordinates(src, dst, axis, dz.reshape(1)))
    a = dst.directions[axis]
    centre = (lambda v: v[:, a // 2]) if a % 2 else (lambda v: (v[:, a // 2 - 1] + v[:, a // 2]) / 2)
    if not torch.allclose(centre(j), torch.full_like(centre(j), (src.directions[axis] - 1) / 2), atol=1e-6):
        raise ValueError(f"RandomFrameTranslation: the centre view of the {dst.describe()} is not one of the "
                         f"{src.describe()} (an oblique frame moved keeping its fov): its disparity map cannot "
                         f"be re-sampled; use keep='convergence'")
    return centre(i)


def _translated_maps(src: Frame, dsts: List[Frame], dz: Tensor, disp: Optional[Tensor], mask: Tensor,
                     label_mode: str) -> Tuple[Optional[Tensor], Tensor]:
    """Disparity map and mask ``(B, 1, Ny, Nx)`` of light fields of ``src`` translated onto ``dsts`` by ``dz``."""
    (nx, ny), batch = src.hogels, dz.shape[0]
    ix, iy = (torch.stack([_centre_view_sources(src, f, d, axis) for f, d in zip(dsts, dz)]).to(mask.device)
              for axis in (0, 1))
    inside = (((iy >= -0.5) & (iy <= ny - 0.5))[:, :, None] & ((ix >= -0.5) & (ix <= nx - 0.5))[:, None, :])
    # grid_sample(align_corners=False) reads index k of n at (k + 0.5) / n * 2 - 1
    gx = ((ix + 0.5) * (2.0 / nx) - 1)[:, None, :].expand(batch, ny, nx)
    gy = ((iy + 0.5) * (2.0 / ny) - 1)[:, :, None].expand(batch, ny, nx)
    grid = torch.stack([gx, gy], dim=-1)

    def sample(m: Tensor, mode: str) -> Tensor:
        return F.grid_sample(m.double(), grid, mode=mode, padding_mode="border", align_corners=False)

    new_mask = (sample(mask, "nearest") * inside[:, None]).to(mask.dtype)
    if disp is None:
        return None, new_mask
    moved = translated_disparity(src, sample(disp, label_mode), dsts)
    return torch.where(inside[:, None], moved, 0.0).to(disp.dtype), new_mask


# ------------------------------------------------------------------------------------------- flips, transpose, rotation


class _FrameChecked:
    """Mixin of the mirrors and turns: their ``frame`` must map onto itself (``_image_frame``), since a kornia
    pipeline gets no frame back; inputs must be integral images of it. (In :class:`LightFieldAugmentation` each
    sample's own frame, a crop's for instance, is mirrored or turned with it.)"""

    def _image_frame(self, frame: Frame) -> Frame:
        raise NotImplementedError

    def _check_frame(self, frame: Frame) -> None:
        if not _same_rays(self._image_frame(frame), frame):
            raise ValueError(f"{type(self).__name__}: the image of a light field on the {frame.describe()} is not "
                             f"one of the same frame: its central ray is oblique (slope_center "
                             f"{list(frame.slope_center)}) or its axes differ in position")

    def _check_input(self, input: Tensor) -> None:
        _check_shape(type(self).__name__, input, self.frame)

    def apply_transform(self, input: Tensor, params: Dict[str, Tensor], flags: Dict[str, Any],
                        transform: Optional[Tensor] = None) -> Tensor:
        self._check_input(input)
        return super().apply_transform(input, params, flags, transform)


class _Flip(_Labelled, _FrameChecked):
    """A mirror along one image dimension (``_dim``: -1 for x, -2 for y) of the light field and its maps."""

    _dim: int

    def _image_frame(self, frame: Frame) -> Frame:
        return _mirrored(frame, 0 if self._dim == -1 else 1)

    def apply_batch(self, batch: _Batch, params: Dict[str, Tensor]) -> _Batch:
        applied = _applied(params)
        _check_shape(type(self).__name__, batch.lf, self.frame)
        flip = lambda t: None if t is None else _where(applied, t.flip(self._dim), t)  # noqa: E731
        return _Batch(flip(batch.lf), flip(batch.valid), flip(batch.disparity), flip(batch.mask),
                      [self._image_frame(f) if a else f for f, a in zip(batch.frames, applied.tolist())])


class RandomLightFieldHorizontalFlip(_Flip, RandomHorizontalFlip):
    r"""Mirror the scene left-right: hogels ``hx -> Nx-1-hx`` and directions ``ax -> Ax-1-ax`` together.

    Disparity maps mirror with it and keep their values (both indices reverse, so the image motion per direction
    step keeps its sign).

    Args:
        frame: the frame of the input light fields, mirrored about its centre onto itself (aimed along its
            normal: not an off-centre crop of a convergent frame; after a crop, the crop's ``output_frame``).
        p, same_on_batch, keepdim: as :class:`kornia.augmentation.RandomHorizontalFlip`.

    Shape:
        - Input: ``(C, Ny·Ay, Nx·Ax)`` or ``(B, C, Ny·Ay, Nx·Ax)``; Output: ``(B, C, Ny·Ay, Nx·Ax)``
    """

    _dim = -1

    def __init__(self, frame: Frame, p: float = 0.5, same_on_batch: bool = False, keepdim: bool = False) -> None:
        super().__init__(p=p, same_on_batch=same_on_batch, keepdim=keepdim)
        self._check_frame(frame)
        self.frame = frame


class RandomLightFieldVerticalFlip(_Flip, RandomVerticalFlip):
    r"""Mirror the scene top-bottom: hogels ``hy -> Ny-1-hy`` and directions ``ay -> Ay-1-ay`` together.

    Args and Shape as :class:`RandomLightFieldHorizontalFlip`.
    """

    _dim = -2

    def __init__(self, frame: Frame, p: float = 0.5, same_on_batch: bool = False, keepdim: bool = False) -> None:
        super().__init__(p=p, same_on_batch=same_on_batch, keepdim=keepdim)
        self._check_frame(frame)
        self.frame = frame


def _check_square(name: str, frame: Frame) -> None:
    """Swapping x and y needs a frame that is the same along both (counts and maps), so that it maps onto itself."""
    if not _same_rays(_transposed(frame), frame):
        raise ValueError(f"{name} needs a frame that is the same along x and y, got {frame.describe()}, "
                         f"fov {list(frame.fov_deg)}, size {list(frame.size)}, center {list(frame.center)}")


class RandomLightFieldTranspose(_Labelled, _FrameChecked, GeometricAugmentationBase2D):
    r"""Swap x and y: hogel ``(hx, hy) -> (hy, hx)`` and direction ``(ax, ay) -> (ay, ax)``.

    Only for frames that are the same along both axes (counts, pitch, fov, convergence, centre, …), so that the
    swapped light field has the same frame and disparities along x and y agree; the integral image and the maps
    are then simply transposed.

    Args:
        frame: the frame of the input light fields.
        p, same_on_batch, keepdim: as the other kornia augmentations.
    """

    def __init__(self, frame: Frame, p: float = 0.5, same_on_batch: bool = False, keepdim: bool = False) -> None:
        super().__init__(p=p, same_on_batch=same_on_batch, keepdim=keepdim)
        _check_square("RandomLightFieldTranspose", frame)
        self.frame = frame

    def compute_transformation(self, input: Tensor, params: Dict[str, Tensor], flags: Dict[str, Any]) -> Tensor:
        swap = torch.tensor([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], device=input.device, dtype=input.dtype)
        return swap.expand(input.shape[0], 3, 3)

    def _image_frame(self, frame: Frame) -> Frame:
        return _transposed(frame)

    def apply_transform(self, input: Tensor, params: Dict[str, Tensor], flags: Dict[str, Any],
                        transform: Optional[Tensor] = None) -> Tensor:
        self._check_input(input)
        return input.transpose(-2, -1)

    def inverse_transform(self, input: Tensor, flags: Dict[str, Any], transform: Optional[Tensor] = None,
                          size: Optional[Tuple[int, int]] = None) -> Tensor:
        return input.transpose(-2, -1)

    def apply_batch(self, batch: _Batch, params: Dict[str, Tensor]) -> _Batch:
        applied = _applied(params)
        _check_shape(type(self).__name__, batch.lf, self.frame)
        swap = lambda t: None if t is None else _where(applied, t.transpose(-2, -1), t)  # noqa: E731
        return _Batch(swap(batch.lf), swap(batch.valid), swap(batch.disparity), swap(batch.mask),
                      [_transposed(f) if a else f for f, a in zip(batch.frames, applied.tolist())])


def _rot90(t: Tensor, k: Tensor) -> Tensor:
    """Each sample ``t[b]`` rotated by ``k[b]`` quarter turns (``torch.rot90`` of its last two dimensions)."""
    return torch.stack([torch.rot90(t[b], int(k[b]), dims=(-2, -1)) for b in range(t.shape[0])])


def _rot90_frame(frame: Frame, k: int) -> Frame:
    """A quarter turn of the integral image is its transpose, then the vertical mirror."""
    for _ in range(k % 4):
        frame = _mirrored(_transposed(frame), 1)
    return frame


class RandomLightFieldRot90(_Labelled, _FrameChecked, AugmentationBase2D):
    r"""Rotate the scene by ``k`` quarter turns: ``torch.rot90`` of the whole integral image, which turns the hogel
    grid and every hogel's directions together (as a rotated scene would be recorded); maps turn with it.

    The view-permuting rotation of EPINET, LFattNet and DistgSSR, done on the integral image. Only for frames that
    are the same along both axes. ``k`` is drawn uniformly from ``times`` per sample; it is ``0`` for the samples
    ``p`` leaves alone. ``aug._params["k"]``.

    Args:
        frame: the frame of the input light fields.
        times: range ``(lo, hi)`` of the quarter turns (inclusive; counter-clockwise as ``torch.rot90``).
        p, same_on_batch, keepdim: as the other kornia augmentations.

    Example:
        >>> frame = Frame(hogels=6, directions=3, fov_deg=20, size=1.0)
        >>> aug = RandomLightFieldRot90(frame, p=1.0)
        >>> lf = torch.rand(4, 3, 18, 18)
        >>> out = aug(lf)
        >>> all(torch.equal(out[b], torch.rot90(lf[b], int(k), (-2, -1))) for b, k in enumerate(aug._params["k"]))
        True
    """

    def __init__(self, frame: Frame, times: Tuple[int, int] = (1, 3), p: float = 0.5, same_on_batch: bool = False,
                 keepdim: bool = False) -> None:
        super().__init__(p=p, same_on_batch=same_on_batch, keepdim=keepdim)
        _check_square("RandomLightFieldRot90", frame)
        self._check_frame(frame)
        if not 0 <= times[0] <= times[1] <= 3:
            raise ValueError(f"times must be a range (lo, hi) within 0..3, got {times}")
        self.frame, self.times = frame, (int(times[0]), int(times[1]))

    def generate_parameters(self, batch_shape: Tuple[int, ...]) -> Dict[str, Tensor]:
        count = 1 if self.same_on_batch else batch_shape[0]
        k = torch.randint(self.times[0], self.times[1] + 1, (count,))
        return {"k": k.expand(batch_shape[0])}

    def forward_parameters(self, batch_shape: Tuple[int, ...]) -> Dict[str, Tensor]:
        params = super().forward_parameters(batch_shape)
        params["k"] = torch.where(_applied(params), params["k"], torch.zeros_like(params["k"]))
        return params

    def _image_frame(self, frame: Frame) -> Frame:
        return _rot90_frame(frame, 1)

    def apply_transform(self, input: Tensor, params: Dict[str, Tensor], flags: Dict[str, Any],
                        transform: Optional[Tensor] = None) -> Tensor:
        self._check_input(input)
        return _rot90(input, params["k"])

    def apply_transform_mask(self, input: Tensor, params: Dict[str, Tensor], flags: Dict[str, Any],
                             transform: Optional[Tensor] = None) -> Tensor:
        return _rot90(input, params["k"])

    def apply_batch(self, batch: _Batch, params: Dict[str, Tensor]) -> _Batch:
        _check_shape(type(self).__name__, batch.lf, self.frame)
        k = params["k"]
        turn = lambda t: None if t is None else _rot90(t, k)  # noqa: E731
        return _Batch(turn(batch.lf), turn(batch.valid), turn(batch.disparity), turn(batch.mask),
                      [_rot90_frame(f, int(n)) for f, n in zip(batch.frames, k.tolist())])


# ------------------------------------------------------------------------------------------- crop and scale


class _Window(_Labelled, AugmentationBase2D):
    """A random window of ``factor·w × factor·h`` hogels of each sample, averaged down to ``w × h`` hogels
    (``factor`` from ``factors``), all directions kept. Always applied: a skipped sample would keep another size."""

    def __init__(self, frame: Frame, hogels: Tuple[int, int], factors: Sequence[int], same_on_batch: bool,
                 keepdim: bool) -> None:
        super().__init__(p=1.0, same_on_batch=same_on_batch, keepdim=keepdim)
        name = type(self).__name__
        w, h = (int(v) for v in hogels)
        factors = tuple(int(k) for k in factors)
        if not factors or min(factors) < 1 or w < 1 or h < 1:
            raise ValueError(f"{name}: hogels and factors must be positive, got hogels {tuple(hogels)}, "
                             f"factors {factors}")
        if max(factors) * w > frame.hogels[0] or max(factors) * h > frame.hogels[1]:
            raise ValueError(f"{name}: a window of {max(factors)}×{w}×{h} hogels does not fit the {frame.describe()}")
        self.frame, self.hogels, self.factors = frame, (w, h), factors

    @property
    def output_frame(self) -> Frame:
        """A frame of what this returns, centred where the input frame is (so that mirrors and turns accept it):
        the window's counts and pitch (of the first factor). Each sample's exact frame differs in position only and
        comes back from :class:`LightFieldAugmentation`."""
        (w, h), k, pitch = self.hogels, self.factors[0], self.frame.hogel_pitch
        return self.frame.replace(hogels=(w, h), size=(k * w * pitch[0], k * h * pitch[1]))

    def generate_parameters(self, batch_shape: Tuple[int, ...]) -> Dict[str, Tensor]:
        count = 1 if self.same_on_batch else batch_shape[0]
        factor = torch.tensor(self.factors)[torch.randint(len(self.factors), (count,))]
        (nx, ny), (w, h) = self.frame.hogels, self.hogels
        x0 = (torch.rand(count) * (nx - factor * w + 1)).long()
        y0 = (torch.rand(count) * (ny - factor * h + 1)).long()
        return {k: v.expand(batch_shape[0]) for k, v in (("factor", factor), ("x0", x0), ("y0", y0))}

    def _frame_of(self, frame: Frame, x0: int, y0: int, factor: int) -> Frame:
        w, h = self.hogels
        window = frame.crop(hogels=(x0, x0 + factor * w, y0, y0 + factor * h))  # exact, all directions kept
        return window if factor == 1 else window.replace(hogels=(w, h))  # the same field, k times coarser

    def _cut(self, t: Tensor, params: Dict[str, Tensor], per_hogel: Tuple[int, int], pool: str) -> Tensor:
        """Sample ``b`` of ``t`` (``per_hogel = (Ax, Ay)`` pixels per hogel) cut to its window and pooled."""
        (w, h), (ax, ay) = self.hogels, per_hogel
        out = []
        for b in range(t.shape[0]):
            k, x0, y0 = (int(params[key][b]) for key in ("factor", "x0", "y0"))
            window = t[b, :, y0 * ay:(y0 + k * h) * ay, x0 * ax:(x0 + k * w) * ax]
            if k > 1:  # views (C·Ay·Ax, kh, kw) -> every view pooled k×k
                views = window.reshape(-1, k * h, ay, k * w, ax).permute(0, 2, 4, 1, 3).reshape(-1, k * h, k * w)
                views = F.avg_pool2d(views, k) if pool == "mean" else -F.max_pool2d(-views, k)
                window = views.reshape(-1, ay, ax, h, w).permute(0, 3, 1, 4, 2).reshape(-1, h * ay, w * ax)
            out.append(window)
        return torch.stack(out)

    def apply_transform(self, input: Tensor, params: Dict[str, Tensor], flags: Dict[str, Any],
                        transform: Optional[Tensor] = None) -> Tensor:
        _check_shape(type(self).__name__, input, self.frame)
        return self._cut(input, params, self.frame.directions, "mean")

    def apply_transform_mask(self, input: Tensor, params: Dict[str, Tensor], flags: Dict[str, Any],
                             transform: Optional[Tensor] = None) -> Tensor:
        return self._cut(input, params, self.frame.directions, "min")

    def apply_batch(self, batch: _Batch, params: Dict[str, Tensor]) -> _Batch:
        _check_shape(type(self).__name__, batch.lf, self.frame)
        disp = None
        if batch.disparity is not None:  # hogels per direction step: k times fewer hogels, k times smaller
            factor = params["factor"].to(batch.disparity.device, batch.disparity.dtype).view(-1, 1, 1, 1)
            disp = self._cut(batch.disparity, params, (1, 1), "mean") / factor
        frames = [self._frame_of(f, int(x0), int(y0), int(k)) for f, k, x0, y0 in
                  zip(batch.frames, params["factor"].tolist(), params["x0"].tolist(), params["y0"].tolist())]
        return _Batch(self.apply_transform(batch.lf, params, self.flags),
                      self._cut(batch.valid, params, self.frame.directions, "min"), disp,
                      self._cut(batch.mask, params, (1, 1), "min"), frames)


class RandomLightFieldCrop(_Window):
    r"""Crop a random window of ``hogels = (w, h)`` hogels from each light field, keeping all directions.

    ``lf[..., y0·Ay:(y0+h)·Ay, x0·Ax:(x0+w)·Ax]`` with ``x0, y0`` uniform (``aug._params["x0"]``, ``["y0"]``);
    maps are cut to ``[y0:y0+h, x0:x0+w]`` and keep their values. In :class:`LightFieldAugmentation` each sample's
    frame becomes the exact frame of its window (:meth:`Frame.crop`), which for a convergent frame still points
    at the same cameras. Always applied.

    Args:
        frame: the frame of the input light fields.
        hogels: ``(w, h)`` of the window.
        same_on_batch: one window for the whole batch.
        keepdim: keep a ``(C, H, W)`` input's shape.

    Shape:
        - Input: ``(B, C, Ny·Ay, Nx·Ax)``; Output: ``(B, C, h·Ay, w·Ax)``
    """

    def __init__(self, frame: Frame, hogels: Tuple[int, int], same_on_batch: bool = False,
                 keepdim: bool = False) -> None:
        super().__init__(frame, hogels, (1,), same_on_batch, keepdim)


class RandomLightFieldScale(_Window):
    r"""EPINET's scale augmentation: a random window of ``k·w × k·h`` hogels averaged down to ``w × h``.

    ``k`` is drawn from ``factors`` per sample (``aug._params["factor"]``), the window's place uniformly. Each
    output hogel is the mean of ``k × k`` hogels, direction by direction (a camera's image box-filtered by ``k``),
    so a point's image moves ``k`` times fewer hogels per direction step: disparity maps are averaged the same way
    and divided by ``k``; masks keep a hogel valid only where all its ``k × k`` were. The frame becomes the
    window's with ``k`` times fewer, ``k`` times wider hogels. Always applied (``k = 1`` is a plain crop).

    Args:
        frame: the frame of the input light fields.
        hogels: ``(w, h)`` of the output.
        factors: the scale factors to draw from, EPINET's ``(1, 2, 3)`` by default.
        same_on_batch: one factor and window for the whole batch.
        keepdim: keep a ``(C, H, W)`` input's shape.

    Shape:
        - Input: ``(B, C, Ny·Ay, Nx·Ax)``; Output: ``(B, C, h·Ay, w·Ax)``
    """

    def __init__(self, frame: Frame, hogels: Tuple[int, int], factors: Sequence[int] = (1, 2, 3),
                 same_on_batch: bool = False, keepdim: bool = False) -> None:
        super().__init__(frame, hogels, factors, same_on_batch, keepdim)


# ------------------------------------------------------------------------------------------- the pipeline


class LightFieldAugmentation(nn.Module):
    r"""Chain light-field augmentations over a batch and move its labels with them.

    Args:
        *ops: the augmentations of this module, in order; the first one's ``frame`` is the frame of the input,
            and each one's ``frame`` must have the hogel and direction counts of what the previous returns
            (``op.output_frame``; a crop or scale changes them).

    Call it as ``aug(lf, disparity=None, mask=None, params=None)``:

    - ``lf``: integral images ``(B, C, Ny·Ay, Nx·Ax)`` of the first op's frame;
    - ``disparity``: the centre view's disparity ``(B, 1, Ny, Nx)`` (see the module docstring), optional;
    - ``mask``: ``(B, 1, Ny, Nx)``, 1 where the disparity is valid; all ones if not given;
    - ``params``: the list ``aug.params`` of an earlier call, to replay it exactly.

    It returns a dict: ``lf``; ``disparity`` (``None`` if none was given) and ``mask`` moved with it (``mask`` is
    also 0 where a translation left a hogel without a label); ``valid`` ``(B, 1, H, W)``, 1 where a ray of ``lf``
    has data; ``frame``, the list of each sample's :class:`~lftorch.Frame` (a crop and a translation change it).
    Labels keep the dtype they came in; ``aug.params`` holds each op's parameters (identity where skipped).

    Example:
        >>> frame = Frame(hogels=16, directions=5, fov_deg=20, size=2.0)
        >>> aug = LightFieldAugmentation(RandomLightFieldHorizontalFlip(frame), RandomLightFieldRot90(frame),
        ...                              RandomFrameTranslation(frame, dz=(-0.5, 0.5), p=1.0))
        >>> lf, disp = torch.rand(4, 3, 80, 80), torch.zeros(4, 1, 16, 16)
        >>> out = aug(lf, disparity=disp)
        >>> out["lf"].shape, out["disparity"].dtype, len(out["frame"])
        (torch.Size([4, 3, 80, 80]), torch.float32, 4)
        >>> torch.equal(aug(lf, disparity=disp, params=aug.params)["disparity"], out["disparity"])
        True
    """

    def __init__(self, *ops: _Labelled) -> None:
        super().__init__()
        if not ops:
            raise ValueError("LightFieldAugmentation needs at least one augmentation")
        for k, op in enumerate(ops):
            if not isinstance(op, _Labelled):
                raise TypeError(f"LightFieldAugmentation: op {k} ({type(op).__name__}) is not a light-field "
                                f"augmentation of lftorch.augment")
            if k:
                before, now = ops[k - 1].output_frame, op.frame
                if (before.hogels, before.directions) != (now.hogels, now.directions):
                    raise ValueError(f"LightFieldAugmentation: op {k} ({type(op).__name__}) takes the "
                                     f"{now.describe()}, but op {k - 1} returns the {before.describe()}")
        self.ops = nn.ModuleList(ops)
        self.frame = ops[0].frame
        self.params: List[Dict[str, Tensor]] = []

    def _check_map(self, name: str, value: Tensor, batch: int) -> None:
        (nx, ny) = self.frame.hogels
        if value.shape != (batch, 1, ny, nx):
            raise ValueError(f"LightFieldAugmentation: {name} must be (B, 1, Ny, Nx) = ({batch}, 1, {ny}, {nx}) "
                             f"for the {self.frame.describe()}, got shape {tuple(value.shape)}")

    def forward(self, lf: Tensor, *, disparity: Optional[Tensor] = None, mask: Optional[Tensor] = None,
                params: Optional[List[Dict[str, Tensor]]] = None) -> Dict[str, Any]:
        if lf.ndim != 4:
            raise ValueError(f"LightFieldAugmentation: lf must be (B, C, H, W), got shape {tuple(lf.shape)}")
        _check_shape("LightFieldAugmentation", lf, self.frame)
        batch_size = lf.shape[0]
        if mask is None:
            mask = lf.new_ones(1, 1, self.frame.hogels[1], self.frame.hogels[0]).expand(batch_size, -1, -1, -1)
        for name, value in (("disparity", disparity), ("mask", mask)):
            if value is not None:
                self._check_map(name, value, batch_size)
        if params is not None and len(params) != len(self.ops):
            raise ValueError(f"LightFieldAugmentation: params holds {len(params)} entries for {len(self.ops)} ops")
        valid = lf.new_ones(1, 1, *lf.shape[-2:]).expand(batch_size, -1, -1, -1)  # no memory until an op writes it
        batch = _Batch(lf, valid, disparity, mask, [self.frame] * batch_size)
        used = []
        for k, op in enumerate(self.ops):
            p = op.forward_parameters(batch.lf.shape) if params is None else params[k]
            batch = op.apply_batch(batch, p)
            used.append(p)
        self.params = used
        return {"lf": batch.lf, "disparity": batch.disparity, "mask": batch.mask, "valid": batch.valid,
                "frame": batch.frames}

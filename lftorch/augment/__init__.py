"""Light-field augmentations whose labels follow the geometry, batched for training loops, also kornia augmentations.

Thin random classes over the functional kernels of :mod:`lftorch.augment.functional` (as kornia pairs
``RandomAffine`` with ``warp_affine``): each draws per-sample parameters and calls one kernel. Each is a kornia
augmentation (``kornia.augmentation.AugmentationSequential`` moves images and integral-image masks through it),
and :class:`LightFieldAugmentation` chains them over a batch of integral images with, optionally, a centre-view
disparity map and its valid mask, composing every run of geometric ops into one index map applied once
(:mod:`lftorch.augment.maps`: no per-sample loop, no temporary the size of the source).

- :class:`RandomLightFieldHorizontalFlip`, :class:`RandomLightFieldVerticalFlip`: the mirror image of the
  scene. A mirror reverses hogel positions *and* ray slopes; in an integral image (hogel-major, DESIGN.md §3)
  that is exactly the flip of the whole image (flipping each view alone would reverse the parallax).
- :class:`RandomLightFieldTranspose`, :class:`RandomLightFieldRot90`: swap x and y, rotate the scene by 90°
  (frames that are the same along both axes): the transpose / rotation of the whole integral image.
- :class:`RandomLightFieldCrop`: a random window of hogels, all directions kept, with the exact frame of it.
- :class:`RandomLightFieldScale`: EPINET's scale step — a window of ``k·w × k·h`` hogels brought to ``w × h`` by
  taking every ``k``-th hogel (``method="subsample"``, the default) or by box-filtering (``"area"``); disparities
  divide by ``k`` and every label is one hogel's, never a mean across depths.
- :class:`RandomAngularCrop`, :class:`AngularStride`: a subset of the views (EPINET's 9×9 → 7×7, LF-SR's → 5×5),
  every ``m``-th view.
- :class:`RandomFrameTranslation`: moves each sample's frame by its own random Δz (every disparity changes by
  the amount for its depth); :class:`RandomRefocus`: the shift-sum refocus (each view shifted by
  ``s·(j - centre)`` hogels, every disparity ``+ s``), in :class:`LightFieldAugmentation` folded into the
  index map of the crop and turns (the patch refocused as it is read from the source, in the same one gather).
- any kornia intensity augmentation (``ColorJitter``, ``RandomGamma``, ``RandomGrayscale``, noise, …) inside
  :class:`LightFieldAugmentation`: the same parameters for every view of a sample, labels untouched;
  :class:`RandomGreyMix` is EPINET's random grey mix.

**Disparity** is lftorch's (:mod:`lftorch.disparity`): how many hogels a point's image moves from one direction
to the next (+1 in direction index) along x; it equals the HCI benchmark's on a frame read in direction order. A
disparity map is that of the *centre view*, the direction ``(A-1)/2`` of each axis, indexed by hogel:
``(B, 1, Ny, Nx)``.

Samples an augmentation skips (``p < 1``) are left as they are and their parameters say so (``dz = 0``,
``k = 0``, ``shift = 0``), so ``aug._params`` can be used as it is. ``p`` must lie in ``[0, 1]``; replayed
parameters must be of the batch's size.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
import torch
from kornia.augmentation import AugmentationBase2D, GeometricAugmentationBase2D, RandomHorizontalFlip, RandomVerticalFlip
from kornia.augmentation import IntensityAugmentationBase2D
from kornia.augmentation import random_generator as rg
from torch import Tensor, nn

from ..disparity import disparity, disparity_shift, translated_disparity
from ..frame import Frame
from ..layout import to_integral, to_views
from ..translation import MODES
from ..translation import translate as _translate_lf
from . import functional as FN
from .functional import Frames, _mirrored, _transposed, rot90_ops
from .maps import IndexMap, Shift, Step, gather, gather_maps, gather_valid
from .source import check_split, hogel_major

__all__ = [
    "LightFieldAugmentation",
    "RandomFrameTranslation",
    "RandomRefocus",
    "RandomLightFieldHorizontalFlip",
    "RandomLightFieldVerticalFlip",
    "RandomLightFieldTranspose",
    "RandomLightFieldRot90",
    "RandomLightFieldCrop",
    "RandomLightFieldScale",
    "RandomAngularCrop",
    "AngularStride",
    "RandomGreyMix",
    "hogel_major",
    "disparity",
    "disparity_shift",
    "translated_disparity",
]


def _check_shape(name: str, input: Tensor, frame: Frame) -> None:
    if tuple(input.shape[-2:]) != frame.image_shape:
        raise ValueError(f"{name}: input of shape {tuple(input.shape)} is not an integral image of the "
                         f"{frame.describe()}, which is (..., {frame.image_shape[0]}, {frame.image_shape[1]})")


def _check_p(name: str, p: float) -> float:
    if isinstance(p, bool) or not isinstance(p, (int, float)) or not 0.0 <= float(p) <= 1.0:
        raise ValueError(f"{name}: p must be a probability in [0, 1], got {p!r}")
    return float(p)


def _check_params(name: str, params: Dict[str, Tensor], batch: int, keys: Optional[Sequence[str]] = None) -> None:
    """Replayed parameters must be of this batch: a batch of 4's on a batch of 2 would silently mix samples.
    ``keys``: the per-sample ones (default: every tensor but kornia's ``forward_input_shape``)."""
    for key, value in params.items():
        if keys is not None and key not in keys:
            continue
        if isinstance(value, Tensor) and value.ndim >= 1 and value.shape[0] != batch and key != "forward_input_shape":
            raise ValueError(f"{name}: params[{key!r}] holds {value.shape[0]} values for a batch of {batch}; "
                             f"replay parameters on a batch of the size they were drawn for")


# ------------------------------------------------------------------------------------------- the batch


@dataclass
class _Batch:
    """What :class:`LightFieldAugmentation` carries through its augmentations: ``source`` and its maps, read
    through ``index`` (the ops composed so far, ``None``: nothing pending), the affine change of the disparities
    still to apply (times ``scale``, then plus ``offset``, per sample), and the output's frames."""

    source: Tensor  # (B, C, H, W); or (B, C, Ny, Ay, Nx, Ax), read only through a pending ``index``
    valid: Optional[Tensor]  # (B, 1, H, W): 1 where a ray has data; None: everywhere
    disparity: Optional[Tensor]  # (B, 1, Ny, Nx)
    mask: Optional[Tensor]  # (B, 1, Ny, Nx); None: all ones
    frames: Frames
    index: Optional[IndexMap] = None
    scale: Optional[Tensor] = None  # (B,) float64
    offset: Optional[Tensor] = None  # (B,) float64
    # the mirrors, transposes and turns after ``index``, composed per sample into one element of the square's
    # symmetry group (its code ``(B,)``, FN.D4_SWAP and FN.D4_REVERSE) on a batch of these counts; None: none
    turn: Optional[Tuple[Tuple[int, int], Tuple[int, int], np.ndarray]] = None

    def turned(self, start: Frame, code: np.ndarray, ops: FN.OpRecords) -> "_Batch":
        """This batch (of ``start``'s counts) mirrored, transposed or turned per sample (``code`` ``(B,)``, of
        :func:`~lftorch.augment.functional.d4_code`), composed with the pending ones as integers
        (:data:`~lftorch.augment.functional.D4_THEN`): one step for the whole run, built when the next step
        comes."""
        if self.turn is None:
            turn = (start.hogels, start.directions, code)
        else:
            hogels, directions, before = self.turn
            turn = (hogels, directions, FN.D4_THEN[before, code])
        return _Batch(self.source, self.valid, self.disparity, self.mask, self.frames.then(ops), self.index,
                      self.scale, self.offset, turn)

    def _turn_applied(self) -> "_Batch":
        """The pending turn as a step of the map."""
        if self.turn is None:
            return self
        hogels, directions, code = self.turn
        step = FN.d4_code_step(self.source.shape[0], hogels, directions, code)
        index = self.index if self.index is not None else IndexMap.identity(self.source.shape[0], hogels, directions)
        return _Batch(self.source, self.valid, self.disparity, self.mask, self.frames, index.then(step), self.scale,
                      self.offset)

    def then(self, start: Frame, step: Union[Step, Shift], ops: FN.OpRecords,
             scale: Optional[Tensor] = None, offset: Optional[Tensor] = None) -> "_Batch":
        """This batch (of ``start``'s counts) re-indexed by ``step``, its disparities then times ``scale`` and plus
        ``offset``; nothing moved yet."""
        if self.turn is not None:
            return self._turn_applied().then(start, step, ops, scale, offset)
        index = self.index if self.index is not None else IndexMap.identity(
            self.source.shape[0], start.hogels, start.directions)
        new_scale, new_offset = self.scale, self.offset
        if scale is not None:
            new_scale = scale if new_scale is None else new_scale * scale
            new_offset = None if new_offset is None else new_offset * scale
        if offset is not None:
            new_offset = offset if new_offset is None else new_offset + offset
        return _Batch(self.source, self.valid, self.disparity, self.mask, self.frames.then(ops), index.then(step),
                      new_scale, new_offset)

    def materialized(self) -> "_Batch":
        """The data with the pending map applied (one gather each), disparities changed."""
        if self.turn is not None:
            return self._turn_applied().materialized()
        if self.index is None:
            return self
        if self.valid is None:  # the map's own validity (a refocus), made with the data
            source, valid = gather_valid(self.source, self.index)
        else:  # (a map folds a refocus only where no ray lacks data so far)
            source, valid = gather(self.source, self.index), gather(self.valid, self.index)
            if self.index.weighted:  # a box-filtered ray has data where all its taps had
                valid = (valid >= 1 - 1e-6).to(self.valid.dtype)
        disp, mask = gather_maps((self.disparity, self.mask), self.index)
        if disp is not None and (self.scale is not None or self.offset is not None):
            disp = FN.float_labels(disp)  # (a new tensor, gathered or converted: changed in place)
            change = lambda t: t.to(disp.device, disp.dtype).view(-1, 1, 1, 1)  # noqa: E731
            if self.scale is not None:
                disp.mul_(change(self.scale))
            if self.offset is not None:
                disp.add_(change(self.offset))
        return _Batch(source, valid, disp, mask, self.frames)


def _applied(params: Dict[str, Tensor]) -> Tensor:
    return torch.atleast_1d(params["batch_prob"] > 0.5)


def _all_applied(op: AugmentationBase2D) -> bool:
    """Whether an augmentation's gate passes every sample whatever it draws (``p`` and ``p_batch`` 1): then no
    parameter needs zeroing for skipped samples."""
    return op.p == 1 and op.p_batch == 1


def _applied_to(params: Dict[str, Tensor], batch: int) -> np.ndarray:
    """``(batch,)`` bool: the samples an augmentation applies to (one flag for all where drawn once)."""
    on = params["batch_prob"].numpy().reshape(-1) > 0.5
    return np.broadcast_to(on, (batch,)) if on.size == 1 else on


def _gate(p: float, same_on_batch: bool, batch: int, device: torch.device, dtype: torch.dtype) -> Tensor:
    """``(batch,)``: 1 for the samples an augmentation applies to, drawn as kornia's per-sample gate is (one
    uniform per sample, or one for the batch, in the default dtype; none for ``p`` 0 or 1)."""
    if p in (0, 1):
        return (torch.ones if p == 1 else torch.zeros)(batch, device=device, dtype=dtype)
    rand_dtype = torch.get_default_dtype()
    if rand_dtype == torch.float64 and device.type == "mps":  # (as kornia: MPS has no float64)
        rand_dtype = torch.float32
    # (lt_ in place: the 1s and 0s in the uniforms' dtype, without a bool tensor between)
    drawn = torch.rand(1 if same_on_batch else batch, device=device, dtype=rand_dtype).lt_(p)
    drawn = drawn if drawn.dtype == dtype else drawn.to(dtype)
    return drawn.expand(batch).contiguous() if same_on_batch else drawn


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

    def forward_parameters(self, batch_shape: Tuple[int, ...]) -> Dict[str, Tensor]:
        """kornia's draw, the same random numbers in the same order (the gate ``batch_prob``, then
        ``generate_parameters``, then ``forward_input_shape``), without its per-call cost (a few times the rest of
        an op's planning); a batch-level gate (``p_batch < 1``) is left to kornia."""
        if self.p_batch != 1:
            return super().forward_parameters(batch_shape)
        gate = _gate(self.p, self.same_on_batch, batch_shape[0], self.device, self.dtype)
        params = self.generate_parameters(batch_shape) or {}
        params["batch_prob"] = gate
        # (kornia's torch.tensor(shape): the same int64 values, made through numpy at half the cost)
        params["forward_input_shape"] = torch.from_numpy(np.array(batch_shape, dtype=np.int64))
        return params

    @property
    def output_frame(self) -> Frame:
        """The frame (up to its position) of what this augmentation returns: the input frame of the next one."""
        return self.frame

    def apply_non_transform_mask(self, input: Tensor, params: Dict[str, Tensor], flags: Dict[str, Any],
                                 transform: Optional[Tensor] = None) -> Tensor:
        return input  # kornia's mask path: skipped samples keep their masks


def _check_pending(op: _Labelled, batch: _Batch) -> None:
    """What the ops so far return has the counts of ``op.frame`` (replayed parameters are checked by
    :meth:`LightFieldAugmentation.forward`, the only caller of ``apply_batch``)."""
    name, frame = type(op).__name__, op.frame
    if batch.index is None:
        _check_shape(name, batch.source, frame)
    elif (batch.index.hogels, batch.index.directions) != (frame.hogels, frame.directions):
        raise ValueError(f"{name}: takes the {frame.describe()}, got a batch of {batch.index.hogels} hogels × "
                         f"{batch.index.directions} directions")


class _Geometric(_Labelled):
    """A re-indexing augmentation: ``step`` gives the per-sample :class:`~lftorch.augment.maps.Step`, the frame ops
    and the disparity factor; :class:`LightFieldAugmentation` composes it into the pending map, the kornia path
    (``apply_transform``) applies it alone."""

    def step(self, params: Dict[str, Tensor], batch: int, hogels: Tuple[int, int],
             directions: Tuple[int, int]) -> Tuple[Step, List[Optional[Tuple[Any, ...]]], Optional[Tensor]]:
        raise NotImplementedError

    def apply_batch(self, batch: _Batch, params: Dict[str, Tensor]) -> _Batch:
        _check_pending(self, batch)
        frame = self.frame
        return batch.then(frame, *self.step(params, batch.source.shape[0], frame.hogels, frame.directions))

    def _reindex(self, input: Tensor, params: Dict[str, Tensor], is_mask: bool = False) -> Tensor:
        _check_shape(type(self).__name__, input, self.frame)
        _check_params(type(self).__name__, params, input.shape[0])
        step = self.step(params, input.shape[0], self.frame.hogels, self.frame.directions)[0]
        index = IndexMap.identity(input.shape[0], self.frame.hogels, self.frame.directions).then(step)
        out = gather(input, index)
        return (out >= 1 - 1e-6).to(input.dtype) if is_mask and index.weighted else out


class _Reindexed:
    """kornia's entry points (``AugmentationSequential``) of a re-indexing op: images and masks through
    ``_reindex`` (a box-filtered mask stays 1 only where its whole box was)."""

    def apply_transform(self, input: Tensor, params: Dict[str, Tensor], flags: Dict[str, Any],
                        transform: Optional[Tensor] = None) -> Tensor:
        return self._reindex(input, params)

    def apply_transform_mask(self, input: Tensor, params: Dict[str, Tensor], flags: Dict[str, Any],
                             transform: Optional[Tensor] = None) -> Tensor:
        return self._reindex(input, params, is_mask=True)


# ------------------------------------------------------------------------------------------- translation


class _Resampled:
    """kornia's entry points (``AugmentationSequential``) of an op that re-samples rays by one drawn amount per
    sample (``params[self._AMOUNT]``, 0 where ``p`` left the sample alone): images in the op's mode, masks nearest
    (a mask never blends), both through the op's ``_kornia(input, params, mode)``."""

    _AMOUNT: str

    def forward_parameters(self, batch_shape: Tuple[int, ...]) -> Dict[str, Tensor]:
        params = super().forward_parameters(batch_shape)
        if not _all_applied(self):
            amount = params[self._AMOUNT]
            params[self._AMOUNT] = torch.where(_applied(params), amount, torch.zeros_like(amount))
        return params

    def apply_transform(self, input: Tensor, params: Dict[str, Tensor], flags: Dict[str, Any],
                        transform: Optional[Tensor] = None) -> Tensor:
        return self._kornia(input, params, flags["mode"])

    def apply_transform_mask(self, input: Tensor, params: Dict[str, Tensor], flags: Dict[str, Any],
                             transform: Optional[Tensor] = None) -> Tensor:
        return self._kornia(input, params, "nearest")


class RandomFrameTranslation(_Resampled, _Labelled, AugmentationBase2D):
    r"""Translate each light field of a batch by its own random Δz (:func:`lftorch.augment.functional.translate`).

    The output is the light field the frame moved to ``frame.z + Δz`` records (DESIGN.md §2): with ``keep="fov"``
    (the default) the moved frame is ``frame.replace(z=frame.z + Δz)``; with ``keep="convergence"`` it is
    ``frame.moved(Δz, keep="convergence")``, whose directions still end on a camera array's cameras: each camera's
    image is shifted *and zoomed* by ``(z_c - z)/(z_c - z - Δz)`` (``F/(F + Δz)`` for HCI: 0.84–1.23 for ±1 px of
    disparity per view on backgammon), with no interpolation between cameras; :class:`RandomRefocus` is the pure
    shift. The two agree on parallel frames. Every disparity changes by the amount for its depth
    (:func:`~lftorch.disparity.translated_disparity`); rays the moved frame sees but the original did not are 0.
    Masks (``data_keys=["input", "mask"]``) move with nearest sampling; an all-ones mask comes out as the validity
    mask. The Δz per sample is ``aug._params["dz"]``, 0 for the samples ``p`` left alone.

    In :class:`LightFieldAugmentation` the disparity map is re-sampled onto the moved hogels (nearest by default,
    ``label_mode``, so that no label mixes depths at an occlusion); integer labels come back as float32. Samples
    of one frame are translated in one call; after a random crop each sample has its own frame (one call each):
    :class:`RandomRefocus` takes one call for any batch.

    Args:
        frame: the frame of the input light fields.
        dz: range ``(lo, hi)`` of the uniform Δz; ``(v, v)`` always moves by ``v``.
        p: probability of translating each sample, in ``[0, 1]``.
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

    _AMOUNT = "dz"

    def __init__(self, frame: Frame, dz: Tuple[float, float] = (-1.0, 1.0), p: float = 0.5,
                 same_on_batch: bool = False, keepdim: bool = False, mode: str = "bilinear", keep: str = "fov",
                 label_mode: str = "nearest") -> None:
        super().__init__(p=_check_p(type(self).__name__, p), same_on_batch=same_on_batch, keepdim=keepdim)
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

    def _kornia(self, input: Tensor, params: Dict[str, Tensor], mode: str) -> Tensor:
        _check_shape(type(self).__name__, input, self.frame)
        _check_params(type(self).__name__, params, input.shape[0])
        return FN._translate_group(input, self.frame, [FN._after(self.frame, ("moved", float(d), self.flags["keep"]))
                                                      for d in params["dz"].tolist()],
                                   params["dz"].to(torch.float64), self.flags["keep"], mode)[0]

    def apply_batch(self, batch: _Batch, params: Dict[str, Tensor]) -> _Batch:
        batch = batch.materialized()
        _check_shape(type(self).__name__, batch.source, self.frame)
        out = FN.translate(batch.source, batch.frames, batch.disparity, batch.mask, dz=params["dz"],
                           keep=self.flags["keep"], mode=self.flags["mode"], label_mode=self.flags["label_mode"],
                           valid=batch.valid)
        return _Batch(out.lf, out.valid, out.disparity, out.mask, out.frame)


class RandomRefocus(_Resampled, _Labelled, AugmentationBase2D):
    r"""Shift-sum refocus of each light field by its own random shift ``s`` (:func:`lftorch.augment.functional.refocus`).

    View ``j`` is shifted by ``s·(j - (A-1)/2)`` hogels on both axes, interpolated along hogels only (the refocus of
    LF codes that shift each view), by the rules of :func:`lftorch.translate`: a ray whose source lies outside the
    patch's band ``[-0.5, N-0.5]`` has no data (0, and ``valid`` 0), the edge half-sample repeats the edge hogel, so
    a patch is refocused from its own hogels only, never from the capture around it. Alone (kornia) it is one
    :func:`lftorch.translate` call for the batch; in :class:`LightFieldAugmentation` it is folded into the index
    map of the ops before it (:class:`lftorch.augment.maps.Shift`: two taps per axis for ``"bilinear"``) and
    costs about one more gather, with the same result. Every disparity becomes
    ``d + s`` whatever its depth; the centre view does not move, so the disparity map only changes value. Each
    sample's frame is its input frame with the views re-aimed (exact, no zoom: unlike
    :class:`RandomFrameTranslation` with ``keep="convergence"``). ``s`` is ``aug._params["shift"]``, 0 where ``p``
    left the sample alone.

    Args:
        frame: the frame of the input light fields.
        shift: range ``(lo, hi)`` of the uniform shift in hogels per direction step.
        p: probability of refocusing each sample, in ``[0, 1]``.
        same_on_batch, keepdim: as the other kornia augmentations.
        mode: the interpolation, ``"nearest"``, ``"bilinear"`` or ``"bicubic"``.

    Example:
        >>> frame = Frame(hogels=8, directions=3, fov_deg=20, size=1.0)
        >>> aug = RandomRefocus(frame, shift=(1.0, 1.0), p=1.0)
        >>> lf = torch.rand(2, 1, 24, 24)
        >>> out = aug(lf)   # view j moved by j - 1 whole hogels on each axis: view (0, 0) reads one hogel on
        >>> bool(out[0, 0, 0 * 3, 3 * 3] == lf[0, 0, 1 * 3, 4 * 3])   # hogel (3, 0) of it is the input's (4, 1)
        True
    """

    _AMOUNT = "shift"

    def __init__(self, frame: Frame, shift: Tuple[float, float] = (-1.0, 1.0), p: float = 0.5,
                 same_on_batch: bool = False, keepdim: bool = False, mode: str = "bilinear") -> None:
        super().__init__(p=_check_p(type(self).__name__, p), same_on_batch=same_on_batch, keepdim=keepdim)
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        lo, hi = shift
        if not lo <= hi:
            raise ValueError(f"shift must be a range (lo, hi) with lo <= hi, got {shift}")
        self._param_generator = rg.PlainUniformGenerator(((float(lo), float(hi)), "shift", None, None))
        self.flags = {"mode": mode}
        self.frame = frame

    def _kornia(self, input: Tensor, params: Dict[str, Tensor], mode: str) -> Tensor:
        _check_shape(type(self).__name__, input, self.frame)
        _check_params(type(self).__name__, params, input.shape[0])
        proxy = FN.proxy_frame(self.frame.hogels, self.frame.directions)
        return _translate_lf(input, proxy, proxy, mode=mode, dz=params["shift"].to(torch.float64))

    def apply_batch(self, batch: _Batch, params: Dict[str, Tensor]) -> _Batch:
        """Folded into the pending map (the refocus of the patch read straight from the source, one gather for
        the whole pipeline), unless some rays already lack data (after a translation or another refocus): then
        the straightforward :func:`lftorch.augment.functional.refocus` of the batch so far."""
        if batch.valid is None and not (batch.index is not None and batch.index.shifted):
            _check_pending(self, batch)
            shift = params["shift"].to(torch.float64).reshape(-1).expand(batch.source.shape[0])
            amount = shift.numpy().copy()
            step = Shift(self.frame.hogels, self.frame.directions, amount, self.flags["mode"])
            return batch.then(self.frame, step, lambda: [None if s == 0 else ("refocus", s) for s in amount.tolist()],
                              offset=shift)
        batch = batch.materialized()
        _check_shape(type(self).__name__, batch.source, self.frame)
        out = FN.refocus(batch.source, batch.frames, batch.disparity, batch.mask, shift=params["shift"],
                         mode=self.flags["mode"])
        valid = out.valid if batch.valid is None else out.valid * self._kornia(batch.valid, params, "nearest")
        return _Batch(out.lf, valid, out.disparity, out.mask, out.frame)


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
        _check_params(type(self).__name__, params, input.shape[0])
        return super().apply_transform(input, params, flags, transform)


class _Turning(_Geometric):
    """A mirror, transpose or quarter turn: ``turn`` gives each sample's symmetry code
    (:func:`~lftorch.augment.functional.d4_code`) and the frame ops; :class:`LightFieldAugmentation` composes a
    run of them as integers (:meth:`_Batch.turned`), the kornia path applies the step alone."""

    def turn(self, params: Dict[str, Tensor], batch: int) -> Tuple[np.ndarray, FN.OpRecords]:
        """Each sample's symmetry code ``(batch,)`` (:func:`~lftorch.augment.functional.d4_code`) and frame ops."""
        raise NotImplementedError

    def step(self, params, batch, hogels, directions):
        code, ops = self.turn(params, batch)
        return FN.d4_code_step(batch, hogels, directions, code), ops, None

    def apply_batch(self, batch: _Batch, params: Dict[str, Tensor]) -> _Batch:
        _check_pending(self, batch)
        return batch.turned(self.frame, *self.turn(params, batch.source.shape[0]))


class _Flip(_Turning, _FrameChecked):
    """A mirror along one image dimension (``_dim``: -1 for x, -2 for y) of the light field and its maps."""

    _dim: int

    def _image_frame(self, frame: Frame) -> Frame:
        return _mirrored(frame, 0 if self._dim == -1 else 1)

    def turn(self, params, batch):
        on, axis = _applied_to(params, batch), 0 if self._dim == -1 else 1
        return on * (2 if axis == 0 else 1), lambda: [("mirror", axis) if a else None for a in on.tolist()]


class RandomLightFieldHorizontalFlip(_Flip, RandomHorizontalFlip):
    r"""Mirror the scene left-right: hogels ``hx -> Nx-1-hx`` and directions ``ax -> Ax-1-ax`` together
    (:func:`lftorch.augment.functional.hflip`).

    Disparity maps mirror with it and keep their values (both indices reverse, so the image motion per direction
    step keeps its sign).

    Args:
        frame: the frame of the input light fields, mirrored about its centre onto itself (aimed along its
            normal: not an off-centre crop of a convergent frame; after a crop, the crop's ``output_frame``).
        p, same_on_batch, keepdim: as :class:`kornia.augmentation.RandomHorizontalFlip`; ``p`` in ``[0, 1]``.

    Shape:
        - Input: ``(C, Ny·Ay, Nx·Ax)`` or ``(B, C, Ny·Ay, Nx·Ax)``; Output: ``(B, C, Ny·Ay, Nx·Ax)``
    """

    _dim = -1

    def __init__(self, frame: Frame, p: float = 0.5, same_on_batch: bool = False, keepdim: bool = False) -> None:
        super().__init__(p=_check_p(type(self).__name__, p), same_on_batch=same_on_batch, keepdim=keepdim)
        self._check_frame(frame)
        self.frame = frame


class RandomLightFieldVerticalFlip(_Flip, RandomVerticalFlip):
    r"""Mirror the scene top-bottom: hogels ``hy -> Ny-1-hy`` and directions ``ay -> Ay-1-ay`` together.

    Args and Shape as :class:`RandomLightFieldHorizontalFlip`.
    """

    _dim = -2

    def __init__(self, frame: Frame, p: float = 0.5, same_on_batch: bool = False, keepdim: bool = False) -> None:
        super().__init__(p=_check_p(type(self).__name__, p), same_on_batch=same_on_batch, keepdim=keepdim)
        self._check_frame(frame)
        self.frame = frame


def _check_square(name: str, frame: Frame) -> None:
    """Swapping x and y needs a frame that is the same along both (counts and maps), so that it maps onto itself."""
    if not _same_rays(_transposed(frame), frame):
        raise ValueError(f"{name} needs a frame that is the same along x and y, got {frame.describe()}, "
                         f"fov {list(frame.fov_deg)}, size {list(frame.size)}, center {list(frame.center)}")


class RandomLightFieldTranspose(_Turning, _FrameChecked, GeometricAugmentationBase2D):
    r"""Swap x and y: hogel ``(hx, hy) -> (hy, hx)`` and direction ``(ax, ay) -> (ay, ax)``.

    Only for frames that are the same along both axes (counts, pitch, fov, convergence, centre, …), so that the
    swapped light field has the same frame and disparities along x and y agree; the integral image and the maps
    are then simply transposed.

    Args:
        frame: the frame of the input light fields.
        p, same_on_batch, keepdim: as the other kornia augmentations; ``p`` in ``[0, 1]``.
    """

    def __init__(self, frame: Frame, p: float = 0.5, same_on_batch: bool = False, keepdim: bool = False) -> None:
        super().__init__(p=_check_p(type(self).__name__, p), same_on_batch=same_on_batch, keepdim=keepdim)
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

    def turn(self, params, batch):
        on = _applied_to(params, batch)
        return on * 4, lambda: [("transpose",) if a else None for a in on.tolist()]


class RandomLightFieldRot90(_Turning, _Reindexed, _FrameChecked, AugmentationBase2D):
    r"""Rotate the scene by ``k`` quarter turns: ``torch.rot90`` of the whole integral image, which turns the hogel
    grid and every hogel's directions together (as a rotated scene would be recorded); maps turn with it.

    The view-permuting rotation of EPINET, LFattNet and DistgSSR, done on the integral image. Only for frames that
    are the same along both axes. ``k`` is drawn uniformly from ``times`` per sample; it is ``0`` for the samples
    ``p`` leaves alone. ``aug._params["k"]``.

    Args:
        frame: the frame of the input light fields.
        times: range ``(lo, hi)`` of the quarter turns (inclusive; counter-clockwise as ``torch.rot90``).
        p, same_on_batch, keepdim: as the other kornia augmentations; ``p`` in ``[0, 1]``.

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
        super().__init__(p=_check_p(type(self).__name__, p), same_on_batch=same_on_batch, keepdim=keepdim)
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
        if not _all_applied(self):
            params["k"] = torch.where(_applied(params), params["k"], torch.zeros_like(params["k"]))
        return params

    def _image_frame(self, frame: Frame) -> Frame:
        return _mirrored(_transposed(frame), 1)

    def turn(self, params, batch):
        k = FN._np(params["k"], batch, name="k")
        return FN.rot90_code(k, batch), lambda: rot90_ops(k.tolist())


# ------------------------------------------------------------------------------------------- crop and scale


class _Window(_Geometric, _Reindexed, AugmentationBase2D):
    """A random window of ``factor·w × factor·h`` hogels of each sample, brought to ``w × h`` hogels (``factor``
    from ``factors``, ``method`` of :func:`lftorch.augment.functional.scale`), all directions kept. Always applied:
    a skipped sample would keep another size."""

    def __init__(self, frame: Frame, hogels: Tuple[int, int], factors: Sequence[int], same_on_batch: bool,
                 keepdim: bool, method: str = "subsample") -> None:
        super().__init__(p=1.0, same_on_batch=same_on_batch, keepdim=keepdim)
        name = type(self).__name__
        w, h = (int(v) for v in hogels)
        factors = tuple(int(k) for k in factors)
        if method not in FN.SCALE_METHODS:
            raise ValueError(f"{name}: method must be one of {FN.SCALE_METHODS}, got {method!r}")
        if not factors or min(factors) < 1 or w < 1 or h < 1:
            raise ValueError(f"{name}: hogels and factors must be positive, got hogels {tuple(hogels)}, "
                             f"factors {factors}")
        if max(factors) * w > frame.hogels[0] or max(factors) * h > frame.hogels[1]:
            raise ValueError(f"{name}: a window of {max(factors)}×{w}×{h} hogels does not fit the {frame.describe()}")
        self.frame, self.hogels, self.factors, self.method = frame, (w, h), factors, method
        # the factors, and along x and y the number of window positions of each, N - k·w + 1: int64 (2, len(factors))
        self._factors = np.array(factors, dtype=np.int64)
        self._positions = np.array([[n - k * v + 1 for k in factors] for n, v in zip(frame.hogels, (w, h))])

    @property
    def output_frame(self) -> Frame:
        """A frame of what this returns, centred where the input frame is (so that mirrors and turns accept it):
        the window's counts and pitch (of the first factor). Each sample's exact frame differs in position only and
        comes back from :class:`LightFieldAugmentation`."""
        (w, h), k, pitch = self.hogels, self.factors[0], self.frame.hogel_pitch
        return self.frame.replace(hogels=(w, h), size=(k * w * pitch[0], k * h * pitch[1]))

    def generate_parameters(self, batch_shape: Tuple[int, ...]) -> Dict[str, Tensor]:
        """A factor per sample (``torch.randint`` over ``factors``), then ``x0``, then ``y0`` (each
        ``floor(u · (N - k·w + 1))`` of a ``torch.rand`` ``u``, in its dtype): the random numbers drawn by torch, the
        arithmetic on them in numpy (the same float operations, without a dispatch each)."""
        count = 1 if self.same_on_batch else batch_shape[0]
        pick = torch.randint(len(self.factors), (count,)).numpy()
        # x0's uniforms, then y0's, in one call (torch's CPU generator gives the same stream either way)
        u = torch.rand(2 * count).numpy().reshape(2, count)
        x0, y0 = (u * self._positions[:, pick].astype(u.dtype)).astype(np.int64)
        out = {"factor": torch.from_numpy(self._factors[pick]), "x0": torch.from_numpy(x0), "y0": torch.from_numpy(y0)}
        return out if count == batch_shape[0] else {key: v.expand(batch_shape[0]) for key, v in out.items()}

    def step(self, params, batch, hogels, directions):
        step = FN.window_step(batch, hogels, directions, self.hogels, params["x0"], params["y0"], params["factor"],
                              self.method)
        x0, y0, k = step.p0[:, 0], step.p0[:, 1], step.p1[:, 0]  # (the step's own copies of the parameters)
        (w, h), method = self.hogels, self.method

        def ops():
            return [("window", a, b, n, w, h, method) for a, b, n in zip(x0.tolist(), y0.tolist(), k.tolist())]

        return step, ops, None if bool((k == 1).all()) else torch.from_numpy(1.0 / k)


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
    r"""EPINET's scale augmentation: a random window of ``k·w × k·h`` hogels brought to ``w × h``.

    ``k`` is drawn from ``factors`` per sample (``aug._params["factor"]``), the window's place uniformly.

    - ``method="subsample"`` (the default, EPINET's ``[::k]``): every ``k``-th hogel, all directions. The frame is
      those hogels', ``k`` times coarser; each label is the sampled hogel's.
    - ``method="area"``: each output hogel is the mean of ``k × k`` hogels, direction by direction (each camera's
      image box-filtered); the frame has the blocks' centres. Each label is still one hogel's, the block's hogel
      at offset ``k // 2`` per axis (its centre for odd ``k``), so no label mixes depths across an occlusion;
      masks follow the labels, and a ray has data where all of its block's had.

    Either way a point's image moves ``k`` times fewer hogels per direction step: disparities divide by ``k``
    (integer labels become float32). Always applied (``k = 1`` is a plain crop).

    Args:
        frame: the frame of the input light fields.
        hogels: ``(w, h)`` of the output.
        factors: the scale factors to draw from, EPINET's ``(1, 2, 3)`` by default.
        same_on_batch: one factor and window for the whole batch.
        keepdim: keep a ``(C, H, W)`` input's shape.
        method: ``"subsample"`` or ``"area"``.

    Shape:
        - Input: ``(B, C, Ny·Ay, Nx·Ax)``; Output: ``(B, C, h·Ay, w·Ax)``
    """

    def __init__(self, frame: Frame, hogels: Tuple[int, int], factors: Sequence[int] = (1, 2, 3),
                 same_on_batch: bool = False, keepdim: bool = False, method: str = "subsample") -> None:
        super().__init__(frame, hogels, factors, same_on_batch, keepdim, method)


# ------------------------------------------------------------------------------------------- angular


class RandomAngularCrop(_Geometric, _Reindexed, AugmentationBase2D):
    r"""A window of ``directions = (ax, ay)`` views of each light field (:func:`lftorch.augment.functional.angular_crop`):
    EPINET's 9×9 → 7×7 or 5×5, LF-SR's 9×9 → 5×5.

    Centred by default (``centred=False``: a uniform random window per sample, ``aug._params["j0x"]``, ``["j0y"]``).
    The frame becomes the exact frame of those directions (:meth:`Frame.crop`: a camera array's subset of
    cameras). Disparities keep their values (hogels per direction step). The disparity map is the centre view's,
    so with labels the window must be centred (an off-centre window moves the centre view: an error, not a
    silently wrong map). Always applied.

    Args:
        frame: the frame of the input light fields.
        directions: ``(ax, ay)`` of the window.
        centred: a centred window (the default) or a random one per sample.
        same_on_batch, keepdim: as the other kornia augmentations.
    """

    def __init__(self, frame: Frame, directions: Tuple[int, int] = (5, 5), centred: bool = True,
                 same_on_batch: bool = False, keepdim: bool = False) -> None:
        super().__init__(p=1.0, same_on_batch=same_on_batch, keepdim=keepdim)
        size = tuple(int(v) for v in directions)
        if len(size) != 2 or min(size) < 1 or size[0] > frame.directions[0] or size[1] > frame.directions[1]:
            raise ValueError(f"RandomAngularCrop: directions {tuple(directions)} must be positive and fit the "
                             f"{frame.describe()}")
        if centred:
            FN.angular_window(frame.directions, size, (1, 1), None, None, "RandomAngularCrop")
        self.frame, self.size, self.centred = frame, size, bool(centred)

    @property
    def output_frame(self) -> Frame:
        j0x, j0y = FN.angular_window(self.frame.directions, self.size, (1, 1), None, None, "RandomAngularCrop") \
            if self.centred else (0, 0)
        return self.frame.crop(directions=(j0x, j0x + self.size[0], j0y, j0y + self.size[1]))

    def generate_parameters(self, batch_shape: Tuple[int, ...]) -> Dict[str, Tensor]:
        count = 1 if self.same_on_batch else batch_shape[0]
        out = {}
        for axis, key in ((0, "j0x"), (1, "j0y")):
            spare = self.frame.directions[axis] - self.size[axis]
            j0 = torch.full((count,), spare // 2) if self.centred else torch.randint(spare + 1, (count,))
            out[key] = j0.expand(batch_shape[0])
        return out

    def step(self, params, batch, hogels, directions):
        jx, jy = (params[key].reshape(-1).expand(batch) if params[key].numel() == 1 else params[key]
                  for key in ("j0x", "j0y"))
        step = FN.views_step(batch, hogels, directions, self.size, jx, jy)
        ops = [("views", int(a), int(b), self.size[0], self.size[1], 1, 1) for a, b in zip(jx.tolist(), jy.tolist())]
        return step, ops, None

    def apply_batch(self, batch: _Batch, params: Dict[str, Tensor]) -> _Batch:
        if batch.disparity is not None and not self.centred:
            raise ValueError("RandomAngularCrop: an off-centre window of views moves the centre view, whose disparity "
                             "map this is; use centred=True with labels")
        return super().apply_batch(batch, params)


class AngularStride(_Geometric, _Reindexed, AugmentationBase2D):
    r"""Every ``m``-th view, centred (:func:`lftorch.augment.functional.angular_stride`): 9×9 with ``stride=(2, 2)``
    → 5×5 views 0, 2, …, 8. A point's image moves ``m`` times as far per kept step, so disparities multiply by ``m``
    (strides must agree on x and y); the frame is the kept directions'. Always applied.

    Args:
        frame: the frame of the input light fields.
        stride: ``(mx, my)``; ``(A - 1)`` must be a multiple of it, so that the kept views are centred.
    """

    def __init__(self, frame: Frame, stride: Tuple[int, int] = (2, 2), keepdim: bool = False) -> None:
        super().__init__(p=1.0, same_on_batch=True, keepdim=keepdim)
        stride = tuple(int(v) for v in stride)
        if len(stride) != 2 or min(stride) < 1 or any((frame.directions[a] - 1) % stride[a] for a in (0, 1)):
            raise ValueError(f"AngularStride: stride {stride} must be positive and divide A - 1 on each axis of the "
                             f"{frame.describe()}, so that the kept views are centred")
        self.frame, self.stride = frame, stride
        self.size = tuple((frame.directions[a] - 1) // stride[a] + 1 for a in (0, 1))

    @property
    def output_frame(self) -> Frame:
        return FN._after(self.frame, ("views", 0, 0, self.size[0], self.size[1], *self.stride))

    def generate_parameters(self, batch_shape: Tuple[int, ...]) -> Dict[str, Tensor]:
        return {}

    def step(self, params, batch, hogels, directions):
        step = FN.views_step(batch, hogels, directions, self.size, 0, 0, self.stride)
        scale = None if self.stride[0] == 1 else torch.full((batch,), float(self.stride[0]), dtype=torch.float64)
        return step, [("views", 0, 0, self.size[0], self.size[1], *self.stride)] * batch, scale

    def apply_batch(self, batch: _Batch, params: Dict[str, Tensor]) -> _Batch:
        if batch.disparity is not None and self.stride[0] != self.stride[1]:
            raise ValueError(f"AngularStride: a disparity map needs the same stride on x and y, got {self.stride}")
        return super().apply_batch(batch, params)


# ------------------------------------------------------------------------------------------- photometric


class RandomGreyMix(IntensityAugmentationBase2D):
    r"""EPINET's grey conversion: each sample's channels mixed with random weights ``w_c = u_c / Σ u``, ``u_c``
    uniform in ``[lo, lo + 1)`` (EPINET: ``lo = 0.05``), into one channel. ``aug._params["weights"]`` ``(B, C)``.
    Always applied (the output has one channel).

    Example:
        >>> out = RandomGreyMix()(torch.rand(2, 3, 4, 4))
        >>> out.shape
        torch.Size([2, 1, 4, 4])
    """

    def __init__(self, lo: float = 0.05, channels: int = 3, keepdim: bool = False) -> None:
        super().__init__(p=1.0, same_on_batch=False, keepdim=keepdim)
        self.lo, self.channels = float(lo), int(channels)

    def generate_parameters(self, batch_shape: Tuple[int, ...]) -> Dict[str, Tensor]:
        u = self.lo + torch.rand(batch_shape[0], self.channels)
        return {"weights": u / u.sum(1, keepdim=True)}

    def apply_transform(self, input: Tensor, params: Dict[str, Tensor], flags: Dict[str, Any],
                        transform: Optional[Tensor] = None) -> Tensor:
        weights = params["weights"].to(input.device, input.dtype)
        if input.shape[1] != weights.shape[1]:
            raise ValueError(f"RandomGreyMix: {weights.shape[1]} weights for input of {input.shape[1]} channels")
        return torch.einsum("bchw,bc->bhw", input, weights)[:, None]


# kornia intensity augmentations that act on each pixel alone (with per-sample parameters): on an integral image
# they treat every view of a sample alike as they are; the others (blurs, equalisation, illumination fields) see
# each view as an image of its own
_POINTWISE = ("ColorJitter", "ColorJiggle", "RandomGamma", "RandomGrayscale", "RandomBrightness", "RandomContrast",
              "RandomSaturation", "RandomHue", "RandomInvert", "RandomPosterize", "RandomSolarize",
              "RandomChannelShuffle", "RandomRGBShift", "RandomGaussianNoise", "RandomPlanckianJitter",
              "RandomChannelDropout", "RandomSaltAndPepperNoise", "RandomGreyMix")


def _photometric(op: IntensityAugmentationBase2D, batch: _Batch, frame: Frame,
                 params: Optional[Dict[str, Tensor]]):
    """``(batch, params)`` after the intensity augmentation ``op`` on a batch of ``frame``'s counts, with the same
    parameters for every view of a sample; labels untouched."""
    batch = batch.materialized()
    lf, size = batch.source, batch.source.shape[0]
    _check_shape(type(op).__name__, lf, frame)
    if params is not None:
        _check_params(type(op).__name__, params, size, keys=("batch_prob",))
    if type(op).__name__ in _POINTWISE:
        params = op.forward_parameters(lf.shape) if params is None else params
        return replace(batch, source=op(lf, params=params)), params
    views = to_views(lf, frame)  # (B, C, Ay, Ax, Ny, Nx)
    (ax, ay), (nx, ny) = frame.directions, frame.hogels
    flat = views.permute(0, 2, 3, 1, 4, 5).reshape(size * ay * ax, lf.shape[1], ny, nx)
    params = op.forward_parameters(torch.Size((size, lf.shape[1], ny, nx))) if params is None else params
    per_view = {k: v.repeat_interleave(ay * ax, 0) if isinstance(v, Tensor) and v.ndim >= 1 and v.shape[0] == size
                and k not in ("order", "forward_input_shape") else v for k, v in params.items()}
    per_view["forward_input_shape"] = torch.tensor(flat.shape)
    out = op(flat, params=per_view)
    out = out.reshape(size, ay, ax, out.shape[1], ny, nx).permute(0, 3, 1, 2, 4, 5)
    return replace(batch, source=to_integral(out)), params


# ------------------------------------------------------------------------------------------- the pipeline


class LightFieldAugmentation(nn.Module):
    r"""Chain light-field augmentations over a batch and move its labels with them.

    Every run of geometric ops (flips, transposes, turns, crops, scales, angular crops and strides) is composed
    into one index map and applied once: each output sample is read once from the input, with no per-sample loop
    and no temporary the size of the input. A refocus joins the run (each patch refocused as it is read, from its
    own hogels); a frame translation works on the result of the run before it (the cropped patch, not the
    capture), and so does a refocus after one (or after another refocus).

    Args:
        *ops: the augmentations of this module, in order: those of :mod:`lftorch.augment`, and any kornia
            intensity augmentation (``ColorJitter``, ``RandomGamma``, ``RandomGrayscale``, noise, …), applied with
            the same parameters to every view of a sample, labels untouched, to what the ops before it return:
            put it after the crop or scale, or it works on (and allocates) the whole capture for every sample. The first light-field op's ``frame``
            is the frame of the input, and each one's ``frame`` must have the hogel and direction counts of what
            the previous returns (``op.output_frame``; a crop or scale changes them).

    Call it as ``aug(lf, disparity=None, mask=None, params=None)``:

    - ``lf``: integral images ``(B, C, Ny·Ay, Nx·Ax)`` of the first op's frame, or the same light fields as
      ``(B, C, Ny, Ay, Nx, Ax)`` with any strides (:mod:`lftorch.augment.source`): :func:`hogel_major`'s view of
      hogel-major memory is read fastest by the gather (a scale by stride reads only the hogels it keeps). Every
      pipeline takes it; where the first op is not one the gather applies (a translation, a kornia intensity op)
      the source is first gathered into integral images (one copy, as that op's own output would be);
    - ``disparity``: the centre view's disparity ``(B, 1, Ny, Nx)`` (see the module docstring), optional;
    - ``mask``: ``(B, 1, Ny, Nx)``, 1 where the disparity is valid; all ones if not given;
    - ``params``: the list ``aug.params`` of an earlier call on a batch of the same size, to replay it exactly.

    It returns a dict: ``lf``; ``disparity`` (``None`` if none was given) and ``mask`` moved with it (``mask`` is
    also 0 where a translation left a hogel without a label); ``valid`` ``(B, 1, H, W)``, 1 where a ray of ``lf``
    has data; ``frame``, each sample's :class:`~lftorch.Frame` (a :class:`~lftorch.augment.functional.Frames`
    sequence, computed when read). Labels keep their dtype, except that ops that change their values (scale,
    translation, refocus, stride) make integer labels float32; ``aug.params`` holds each op's parameters
    (identity where skipped).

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

    def __init__(self, *ops: nn.Module) -> None:
        super().__init__()
        if not ops:
            raise ValueError("LightFieldAugmentation needs at least one augmentation")
        before = None
        for k, op in enumerate(ops):
            if isinstance(op, IntensityAugmentationBase2D):
                continue
            if not isinstance(op, _Labelled):
                raise TypeError(f"LightFieldAugmentation: op {k} ({type(op).__name__}) is neither a light-field "
                                f"augmentation of lftorch.augment nor a kornia intensity augmentation")
            if before is not None:
                prev, now = ops[before].output_frame, op.frame
                if (prev.hogels, prev.directions) != (now.hogels, now.directions):
                    raise ValueError(f"LightFieldAugmentation: op {k} ({type(op).__name__}) takes the "
                                     f"{now.describe()}, but op {before} returns the {prev.describe()}")
            before = k
        if before is None:
            raise ValueError("LightFieldAugmentation needs at least one light-field augmentation (it gives the frame)")
        self.ops = nn.ModuleList(ops)
        self.frame = next(op.frame for op in ops if isinstance(op, _Labelled))
        # before each op and at the end, a frame with the counts of what the ops so far return
        self._counts = [self.frame]
        for op in ops:
            self._counts.append(op.output_frame if isinstance(op, _Labelled) else self._counts[-1])
        # each light-field op's input image shape (None: a photometric op)
        self._shapes = [op.frame.image_shape if isinstance(op, _Labelled) else None for op in ops]
        self.params: List[Dict[str, Tensor]] = []

    def _check_map(self, name: str, value: Tensor, batch: int) -> None:
        (nx, ny) = self.frame.hogels
        if value.shape != (batch, 1, ny, nx):
            raise ValueError(f"LightFieldAugmentation: {name} must be (B, 1, Ny, Nx) = ({batch}, 1, {ny}, {nx}) "
                             f"for the {self.frame.describe()}, got shape {tuple(value.shape)}")

    def forward(self, lf: Tensor, *, disparity: Optional[Tensor] = None, mask: Optional[Tensor] = None,
                params: Optional[List[Dict[str, Tensor]]] = None) -> Dict[str, Any]:
        if lf.ndim == 6:
            check_split("LightFieldAugmentation", lf, self.frame)
        elif lf.ndim == 4:
            _check_shape("LightFieldAugmentation", lf, self.frame)
        else:
            raise ValueError(f"LightFieldAugmentation: lf must be (B, C, H, W) or (B, C, Ny, Ay, Nx, Ax), got shape "
                             f"{tuple(lf.shape)}")
        batch_size = lf.shape[0]
        for name, value in (("disparity", disparity), ("mask", mask)):
            if value is not None:
                self._check_map(name, value, batch_size)
        if params is not None and len(params) != len(self.ops):
            raise ValueError(f"LightFieldAugmentation: params holds {len(params)} entries for {len(self.ops)} ops")
        # a 6-D source is only ever read through a map (the identity until an op re-indexes it)
        pending = IndexMap.identity(batch_size, self.frame.hogels, self.frame.directions) if lf.ndim == 6 else None
        batch = _Batch(lf, None, disparity, mask, Frames(self.frame, batch_size), pending)
        used = []
        for k, (op, shape) in enumerate(zip(self.ops, self._shapes)):
            given = None if params is None else params[k]
            if shape is None:
                batch, p = _photometric(op, batch, self._counts[k], given)
            else:
                if given is not None:
                    _check_params(f"LightFieldAugmentation op {k} ({type(op).__name__})", given, batch_size)
                p = op.forward_parameters(torch.Size((batch_size, lf.shape[1], *shape))) if given is None else given
                batch = op.apply_batch(batch, p)
            used.append(p)
        batch = batch.materialized()
        self.__dict__["params"] = used  # (a plain attribute: without nn.Module's look-ups for modules and tensors)
        mask = batch.mask if batch.mask is not None else \
            lf.new_ones(batch_size, 1, self._counts[-1].hogels[1], self._counts[-1].hogels[0])
        valid = batch.valid if batch.valid is not None else \
            batch.source.new_ones(1, 1, 1, 1).expand(batch_size, 1, *batch.source.shape[-2:])
        return {"lf": batch.source, "disparity": batch.disparity, "mask": mask, "valid": valid,
                "frame": batch.frames}

"""Functional kernels of the light-field augmentations: each takes a batch of integral images with its frame
and optional labels, and returns the new data, labels and each sample's exact frame (:class:`Augmented`).

- :func:`hflip`, :func:`vflip`, :func:`transpose`, :func:`rot90`: the image of the mirrored, swapped or turned
  scene (hogels and directions together; flipping views alone would reverse the parallax); labels move, values
  stay.
- :func:`crop`: a window of hogels, all directions; :func:`scale`: a window of ``k·w × k·h`` hogels brought to
  ``w × h`` by taking every ``k``-th hogel (``"subsample"``, EPINET's stride) or by the mean of each ``k × k``
  block (``"area"``); disparities divide by ``k``, and every label is one hogel's (the sampled one, or the block's
  hogel at offset ``k // 2``: its centre for odd ``k``), never a mean across depths.
- :func:`angular_crop`: a window of directions (views), labels unchanged; :func:`angular_stride`: every ``m``-th
  direction, disparities times ``m``.
- :func:`translate`: the frame moved by Δz (:func:`lftorch.translate`); :func:`refocus`: each view shifted by
  ``shift·(j - centre)`` hogels (the shift-sum refocus, one :func:`lftorch.translate` call for the batch).

Every re-indexing op is a :class:`~lftorch.augment.maps.Step`, and a refocus a :class:`~lftorch.augment.maps.Shift`
with :func:`refocus`'s result (the tests compare the two); the random classes of :mod:`lftorch.augment` compose a
chain of them into one :class:`~lftorch.augment.maps.IndexMap` and apply it once
(:func:`~lftorch.augment.maps.gather`); a run of mirrors, transposes and turns composes before that as one of the
square's eight symmetries per sample (an integer code, :func:`d4_code`; :data:`D4_THEN` composes two, and
:func:`d4_code_step` is the code's step). Per-sample parameters are tensors ``(B,)``; a Python number stands for
the whole batch. Frames come back as a :class:`Frames` sequence, computed when read.
"""

from __future__ import annotations

import functools
from typing import Any, Callable, Iterable, List, NamedTuple, Optional, Sequence, Tuple, Union

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from .. import translation
from ..disparity import translated_disparity
from ..frame import Frame
from .maps import IndexMap, Step, gather, gather_maps

__all__ = ["Augmented", "Frames", "hflip", "vflip", "transpose", "rot90", "crop", "scale", "angular_crop",
           "angular_stride", "translate", "refocus", "SCALE_METHODS", "proxy_frame"]

SCALE_METHODS = ("subsample", "area")
Number = Union[int, float, Tensor]
# one frame op per sample (None: left as it is; see Frames.then), or a function that returns them when asked
OpRecords = Union[Sequence[Optional[Tuple[Any, ...]]], Callable[[], Sequence[Optional[Tuple[Any, ...]]]]]


class Augmented(NamedTuple):
    """What a functional kernel returns: ``lf (B, C, H', W')``, ``frame`` (one :class:`~lftorch.Frame` per sample,
    a :class:`Frames`), ``disparity`` and ``mask`` ``(B, 1, N'y, N'x)`` (``None`` where none was given), and
    ``valid`` ``(B, 1, H', W')``: 1 where a ray of ``lf`` has data (``None``: everywhere)."""

    lf: Tensor
    frame: "Frames"
    disparity: Optional[Tensor]
    mask: Optional[Tensor]
    valid: Optional[Tensor] = None


# ------------------------------------------------------------------------------------------- frames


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


def _reindexed(frame: Frame, hogels: Tuple[int, int], directions: Tuple[int, int], start: Sequence[float],
               step: Sequence[int], direction_start: Sequence[int], direction_step: Sequence[int]) -> Frame:
    """The frame whose sample ``(i, j)`` of axis ``a`` is ``frame``'s ``(start[a] + step[a]·i, d0[a] + m[a]·j)``."""
    maps = []
    for axis in (0, 1):
        t = torch.tensor([[step[axis], 0.0, start[axis]], [0.0, direction_step[axis], direction_start[axis]],
                          [0.0, 0.0, 1.0]], dtype=torch.float64)
        maps.append(frame.affine(axis) @ t)
    return Frame.from_affine(maps[0], maps[1], hogels=hogels, directions=directions, z=frame.z, name=frame.name)


def _refocused(frame: Frame, shift: float) -> Frame:
    """The frame of ``frame``'s light field with view ``j`` shifted by ``shift·(j - centre)`` hogels on both axes:
    sample ``(i, j)`` is ``frame``'s ``(i - shift·(j - (A-1)/2), j)``."""
    maps = []
    for axis in (0, 1):
        centre = (frame.directions[axis] - 1) / 2
        t = torch.tensor([[1.0, -shift, shift * centre], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
        maps.append(frame.affine(axis) @ t)
    return Frame.from_affine(maps[0], maps[1], hogels=frame.hogels, directions=frame.directions, z=frame.z,
                             name=frame.name)


@functools.lru_cache(maxsize=4096)
def _after(frame: Frame, op: Tuple[Any, ...]) -> Frame:
    """``frame`` after one recorded op (a hashable tuple, see :meth:`Frames.then`)."""
    kind, *args = op
    if kind == "chain":  # several ops recorded as one (a quarter turn)
        for sub in args:
            frame = _after(frame, sub)
        return frame
    if kind == "mirror":
        return _mirrored(frame, args[0])
    if kind == "transpose":
        return _transposed(frame)
    if kind == "window":  # (x0, y0, k, w, h, method): exact crop; a scale is the same field k times coarser
        x0, y0, k, w, h, method = args
        if k == 1:
            return frame.crop(hogels=(x0, x0 + w, y0, y0 + h))
        if method == "area":  # hogels at the blocks' centres
            return frame.crop(hogels=(x0, x0 + k * w, y0, y0 + k * h)).replace(hogels=(w, h))
        return _reindexed(frame, (w, h), frame.directions, (x0, y0), (k, k), (0, 0), (1, 1))
    if kind == "views":  # (j0x, j0y, ax, ay, mx, my)
        j0x, j0y, ax, ay, mx, my = args
        if mx == my == 1:
            return frame.crop(directions=(j0x, j0x + ax, j0y, j0y + ay))
        return _reindexed(frame, frame.hogels, (ax, ay), (0, 0), (1, 1), (j0x, j0y), (mx, my))
    if kind == "moved":  # (dz, keep)
        dz, keep = args
        return frame.replace(z=frame.z + dz) if keep == "fov" else frame.moved(dz, keep=keep)
    if kind == "refocus":
        return _refocused(frame, args[0])
    raise ValueError(f"unknown frame op {op!r}")


class Frames(Sequence):
    """Each sample's :class:`~lftorch.Frame`, computed when read: the frame of the input and, per sample, the ops
    applied to it (building a frame costs about as much as re-indexing a sample's data, so a training loop that
    never reads them pays nothing; nor does it pay for the per-sample op records, made on the first read).
    Compares equal to a list of the same frames."""

    def __init__(self, start: Union[Frame, Sequence[Frame]], batch: Optional[int] = None,
                 ops: Optional[Sequence[Tuple[Tuple[Any, ...], ...]]] = None) -> None:
        starts = [start] * int(batch) if isinstance(start, Frame) else list(start)
        self._start = starts
        self._ops = [()] * len(starts) if ops is None else [tuple(o) for o in ops]
        self._later: Tuple[OpRecords, ...] = ()  # the ops of :meth:`then` not yet merged into ``_ops``
        self._done: dict = {}

    def then(self, ops: "OpRecords") -> "Frames":
        """These frames after one more op per sample: ``ops`` holds one record per sample (``None``: that sample is
        left as it is), or is a function of no arguments that returns them, called on the first read."""
        out = object.__new__(Frames)  # (sharing the starts and the merged ops, which are never changed in place)
        out._start, out._ops, out._later, out._done = self._start, self._ops, self._later + (ops,), {}
        return out

    def _merged(self) -> List[Tuple[Tuple[Any, ...], ...]]:
        """Each sample's ops, the pending ones of :meth:`then` merged in."""
        for records in self._later:
            records = records() if callable(records) else records
            self._ops = [o if op is None else (*o, op) for o, op in zip(self._ops, records)]
        self._later = ()
        return self._ops

    def __len__(self) -> int:
        return len(self._start)

    def __getitem__(self, index):
        if isinstance(index, slice):
            return [self[b] for b in range(*index.indices(len(self)))]
        index = range(len(self))[index]
        if index not in self._done:
            frame = self._start[index]
            for op in self._merged()[index]:
                frame = _after(frame, op)
            self._done[index] = frame
        return self._done[index]

    def __eq__(self, other: object) -> bool:
        return isinstance(other, (list, tuple, Frames)) and list(self) == list(other)

    def __repr__(self) -> str:
        return f"Frames({list(self)!r})"


# ------------------------------------------------------------------------------------------- steps


def _per_sample(value: Number, batch: int, dtype=torch.int64, name: str = "a per-sample parameter") -> Tensor:
    """``value`` as a tensor ``(batch,)``: a number for every sample, or one value per sample."""
    t = torch.as_tensor(value).to(dtype)
    if t.ndim == 0:
        return t.expand(batch).clone()
    if t.numel() != batch:
        raise ValueError(f"{name} holds {t.numel()} values ({tuple(t.shape)}) for a batch of {batch}")
    return t.reshape(-1).clone()


def _np(value: Union[Tensor, Any], batch: int, dtype=np.int64, name: str = "a per-sample parameter") -> np.ndarray:
    """A per-sample parameter (tensor, array or number) as a new numpy array ``(batch,)``: a number for every
    sample, or one value per sample."""
    if isinstance(value, Tensor):  # (a CPU tensor without grad read in place, one call instead of three)
        value = (value if value.is_cpu and not value.requires_grad else value.detach().cpu()).numpy()
    given = np.asarray(value)
    if given.size == 1:
        return np.full(batch, given.reshape(()), dtype=dtype)
    if given.size != batch:
        raise ValueError(f"{name} holds {given.size} values ({tuple(given.shape)}) for a batch of {batch}")
    return given.reshape(-1).astype(dtype)


# The square's symmetries as codes 0..7, ``swap·4 + reverse x·2 + reverse y`` (d4_step's swap and reverse of a
# sample), so that a run of them composes per sample by one look-up (D4_THEN)
D4_SWAP = np.arange(8) >= 4
D4_REVERSE = np.stack([np.arange(8) & 2, np.arange(8) & 1], 1) > 0  # (8, 2): per output axis (x, y)


def d4_code(swap, reverse) -> np.ndarray:
    """The codes of :func:`d4_step`'s ``swap`` ``(...)`` and ``reverse`` ``(..., 2)``: int64 ``(...)``."""
    swap, reverse = np.asarray(swap, dtype=bool), np.asarray(reverse, dtype=bool)
    return swap * 4 + reverse[..., 0] * 2 + reverse[..., 1] * 1


def _d4_then() -> np.ndarray:
    """``(8, 8)``: the code of symmetry ``a`` followed by ``b``. Output axis ``α`` of ``b`` reads axis ``α ^ swap_b``
    of ``a``'s output, reversed where ``reverse_b[α]``: the swaps add up, and ``b``'s reversals add to ``a``'s read
    through ``b``'s swap."""
    a, b = np.arange(8)[:, None], np.arange(8)[None, :]
    before = np.where(D4_SWAP[b][..., None], D4_REVERSE[a][..., ::-1], D4_REVERSE[a])
    return d4_code(D4_SWAP[a] ^ D4_SWAP[b], D4_REVERSE[b] ^ before)


D4_THEN = _d4_then()
D4_THEN.flags.writeable = False


def d4_step(batch: int, hogels: Tuple[int, int], directions: Tuple[int, int], swap, reverse) -> Step:
    """A mirror / transpose / quarter turn per sample: output axis ``α`` reads axis ``α ^ swap`` of the previous
    output, reversed (hogels and directions together) where ``reverse[b, α]``. Swaps need equal counts on x and y."""
    swap = np.asarray(swap, dtype=bool).reshape(batch)
    return d4_code_step(batch, hogels, directions, d4_code(swap, np.asarray(reverse, dtype=bool).reshape(batch, 2)))


def d4_code_step(batch: int, hogels: Tuple[int, int], directions: Tuple[int, int], code) -> Step:
    """:func:`d4_step` of each sample's symmetry code ``(B,)`` (:func:`d4_code`)."""
    code = np.asarray(code, dtype=np.int64).reshape(batch)
    swap = D4_SWAP[code]
    if swap.any() and (hogels[0] != hogels[1] or directions[0] != directions[1]):
        raise ValueError(f"swapping x and y needs as many hogels and directions on both, got hogels {hogels}, "
                         f"directions {directions}")
    return Step.of_terms(hogels, directions, swap, _d4_terms(tuple(hogels), tuple(directions))[code & 3])


@functools.lru_cache(maxsize=64)
def _d4_terms(hogels: Tuple[int, int], directions: Tuple[int, int]) -> np.ndarray:
    """``(4, 2, 5)``: a mirror's stacked step terms ``p0, p1, q0, q1, label`` per output axis, for each of
    ``reverse x · 2 + reverse y`` (a swap changes which axis is read, not the terms)."""
    rev = np.array([[0, 0], [0, 1], [1, 0], [1, 1]], dtype=np.int64)
    n, a = np.asarray(hogels, dtype=np.int64), np.asarray(directions, dtype=np.int64)
    terms = np.stack([rev * (n - 1), 1 - 2 * rev, rev * (a - 1), 1 - 2 * rev, 0 * rev], -1)
    terms.flags.writeable = False
    return terms


# quarter turns of torch.rot90 (counter-clockwise, dims (-2, -1)): out[r, q] = in[q, W-1-r] for k = 1: no swap, then
# a swap with y reversed, both reversed, a swap with x reversed
_ROT_CODE = d4_code([False, True, False, True], [[False, False], [False, True], [True, True], [True, False]])


def rot90_code(k, batch: int) -> np.ndarray:
    """The symmetry codes (``D4_SWAP``, ``D4_REVERSE``) ``(B,)`` of ``k[b]`` quarter turns of sample ``b``."""
    return _ROT_CODE[_np(k, batch, name="k") % 4]


def rot90_step(batch: int, hogels: Tuple[int, int], directions: Tuple[int, int], k) -> Step:
    """``k[b]`` quarter turns of sample ``b`` (``torch.rot90`` of the integral image)."""
    return d4_code_step(batch, hogels, directions, rot90_code(k, batch))


def window_step(batch: int, hogels: Tuple[int, int], directions: Tuple[int, int], size: Tuple[int, int],
                x0, y0, k=1, method: str = "subsample") -> Step:
    """Hogels ``x0 + k·i``, ``y0 + k·i`` (``"subsample"``) or the mean of hogels ``x0 + k·i … x0 + k·i + k - 1``
    (``"area"``, per axis), ``size = (w, h)`` of them; labels from hogel ``x0 + k·i (+ k // 2 for "area")``."""
    if method not in SCALE_METHODS:
        raise ValueError(f"method must be one of {SCALE_METHODS}, got {method!r}")
    x0, y0, k = _np(x0, batch, name="x0"), _np(y0, batch, name="y0"), _np(k, batch, name="k")
    w, h = size
    if (k < 1).any() or w < 1 or h < 1:
        raise ValueError(f"window: size {size} and factors {k.tolist()} must be positive")
    terms = np.zeros((batch, 2, 5), dtype=np.int64)  # p0, p1, q0, q1, label per axis (Step.of_terms)
    terms[:, 0, 0], terms[:, 1, 0], terms[..., 1], terms[..., 3] = x0, y0, k[:, None], 1
    start, kk = terms[..., 0], terms[..., 1]
    outside = (start < 0) | (start + kk * np.asarray([w, h]) > np.asarray(hogels))  # (B, 2)
    if outside.any():
        bad = int(np.flatnonzero(outside.any(1))[0])
        raise ValueError(f"window: sample {bad}'s window of {int(k[bad])}×{w}×{h} hogels at ({int(x0[bad])}, "
                         f"{int(y0[bad])}) does not fit the {hogels[0]}×{hogels[1]} hogels")
    swap = np.zeros(batch, dtype=bool)
    if method == "subsample" or int(k.max(initial=1)) == 1:  # one tap of weight 1 at 0, labels from it
        return Step.of_terms((w, h), directions, swap, terms)
    # k taps per axis of weight 1/k, padded to the batch's largest k with weight 0
    t = np.arange(int(k.max()), dtype=np.int64)
    used = t[None, None, :] < kk[..., None]
    terms[..., 4] = kk // 2
    return Step.of_terms((w, h), directions, swap, terms, np.where(used, t, 0), np.where(used, 1.0 / kk[..., None], 0.0))


def views_step(batch: int, hogels: Tuple[int, int], directions: Tuple[int, int], size: Tuple[int, int],
               j0x, j0y, stride: Tuple[int, int] = (1, 1)) -> Step:
    """Directions ``j0 + m·j`` per axis, ``size = (ax, ay)`` of them (``m`` = ``stride``)."""
    j0 = np.stack([_np(j0x, batch, name="j0x"), _np(j0y, batch, name="j0y")], 1)
    m = np.repeat(np.asarray(stride, dtype=np.int64)[None], batch, 0)
    if min(size) < 1 or min(stride) < 1:
        raise ValueError(f"angular window: size {size} and stride {stride} must be positive")
    last = j0 + m * (np.asarray(size) - 1)
    if (j0 < 0).any() or (last >= np.asarray(directions)).any():
        raise ValueError(f"angular window: {size[0]}×{size[1]} directions from {j0[0].tolist()} in steps of "
                         f"{tuple(stride)} do not fit the {directions[0]}×{directions[1]} directions")
    zeros, ones = np.zeros((batch, 2), dtype=np.int64), np.ones((batch, 2), dtype=np.int64)
    return Step(tuple(hogels), tuple(size), np.zeros(batch, dtype=bool), zeros, ones, j0, m, zeros[..., None],
                np.ones((batch, 2, 1)), zeros)


# ------------------------------------------------------------------------------------------- applying steps


def _check_batch_inputs(name: str, lf: Tensor, frame: Frame, disparity: Optional[Tensor],
                        mask: Optional[Tensor]) -> None:
    if lf.ndim != 4 or tuple(lf.shape[-2:]) != frame.image_shape:
        raise ValueError(f"{name}: lf of shape {tuple(lf.shape)} is not a batch (B, C, H, W) of integral images of "
                         f"the {frame.describe()}, which are (B, C, {frame.image_shape[0]}, {frame.image_shape[1]})")
    (nx, ny) = frame.hogels
    for key, value in (("disparity", disparity), ("mask", mask)):
        if value is not None and tuple(value.shape) != (lf.shape[0], 1, ny, nx):
            raise ValueError(f"{name}: {key} must be (B, 1, Ny, Nx) = ({lf.shape[0]}, 1, {ny}, {nx}) for the "
                             f"{frame.describe()}, got shape {tuple(value.shape)}")


def float_labels(disparity: Optional[Tensor]) -> Optional[Tensor]:
    """Labels an op changes in value are floating point: an integer map becomes float32, never truncated back."""
    if disparity is None or disparity.is_floating_point():
        return disparity
    return disparity.to(torch.get_default_dtype())


def _apply(name: str, lf: Tensor, frame: Frame, disparity: Optional[Tensor], mask: Optional[Tensor], step: Step,
           ops: List[Optional[Tuple[Any, ...]]], label_scale: Optional[Tensor] = None) -> Augmented:
    _check_batch_inputs(name, lf, frame, disparity, mask)
    index = IndexMap.identity(lf.shape[0], frame.hogels, frame.directions).then(step)
    disp, new_mask = gather_maps((disparity, mask), index)
    if disp is not None and label_scale is not None:
        disp = float_labels(disp) * label_scale.to(disp.device, float_labels(disp).dtype).view(-1, 1, 1, 1)
    return Augmented(gather(lf, index), Frames(frame, lf.shape[0]).then(ops), disp, new_mask)


def _flags(value: Union[bool, Tensor], batch: int) -> Tensor:
    return _per_sample(value, batch, torch.bool, "applied")


def hflip(lf: Tensor, frame: Frame, disparity: Optional[Tensor] = None, mask: Optional[Tensor] = None,
          applied: Union[bool, Tensor] = True) -> Augmented:
    """Mirror the scene left-right: hogels ``hx -> Nx-1-hx`` and directions ``ax -> Ax-1-ax`` together, for the
    samples where ``applied`` (``(B,)`` or one bool). Labels mirror and keep their values.

    Shape: ``lf (B, C, Ny·Ay, Nx·Ax)``, ``disparity``, ``mask`` ``(B, 1, Ny, Nx)``; the same out.

    Example:
        >>> f = Frame(hogels=4, directions=3, fov_deg=20, size=1.0)
        >>> lf = torch.rand(2, 1, 12, 12)
        >>> torch.equal(hflip(lf, f).lf, lf.flip(-1))
        True
    """
    on = _flags(applied, lf.shape[0])
    step = d4_step(lf.shape[0], frame.hogels, frame.directions, torch.zeros_like(on),
                   torch.stack([on, torch.zeros_like(on)], 1))
    return _apply("hflip", lf, frame, disparity, mask, step, [("mirror", 0) if a else None for a in on.tolist()])


def vflip(lf: Tensor, frame: Frame, disparity: Optional[Tensor] = None, mask: Optional[Tensor] = None,
          applied: Union[bool, Tensor] = True) -> Augmented:
    """Mirror the scene top-bottom (hogels ``hy`` and directions ``ay`` reversed together); see :func:`hflip`."""
    on = _flags(applied, lf.shape[0])
    step = d4_step(lf.shape[0], frame.hogels, frame.directions, torch.zeros_like(on),
                   torch.stack([torch.zeros_like(on), on], 1))
    return _apply("vflip", lf, frame, disparity, mask, step, [("mirror", 1) if a else None for a in on.tolist()])


def transpose(lf: Tensor, frame: Frame, disparity: Optional[Tensor] = None, mask: Optional[Tensor] = None,
              applied: Union[bool, Tensor] = True) -> Augmented:
    """Swap x and y (hogels and directions), for frames with as many hogels and directions on both axes."""
    on = _flags(applied, lf.shape[0])
    step = d4_step(lf.shape[0], frame.hogels, frame.directions, on, torch.zeros(lf.shape[0], 2, dtype=torch.bool))
    return _apply("transpose", lf, frame, disparity, mask, step, [("transpose",) if a else None for a in on.tolist()])


def rot90_ops(k: Iterable[int]) -> List[Optional[Tuple[Any, ...]]]:
    """The frame ops of ``k`` quarter turns per sample: a turn is the transpose, then the vertical mirror."""
    turn = (("transpose",), ("mirror", 1))
    return [None if n % 4 == 0 else ("chain", *(turn * (n % 4))) for n in k]


def rot90(lf: Tensor, frame: Frame, disparity: Optional[Tensor] = None, mask: Optional[Tensor] = None,
          k: Number = 1) -> Augmented:
    """Turn each sample by ``k[b]`` quarter turns (``torch.rot90`` of the integral image, counter-clockwise),
    hogels and directions together; labels turn with it. Frames with the same counts on both axes."""
    ks = _per_sample(k, lf.shape[0], name="k")
    step = rot90_step(lf.shape[0], frame.hogels, frame.directions, ks)
    return _apply("rot90", lf, frame, disparity, mask, step, rot90_ops(ks.tolist()))


def crop(lf: Tensor, frame: Frame, disparity: Optional[Tensor] = None, mask: Optional[Tensor] = None, *,
         x0: Number, y0: Number, size: Tuple[int, int]) -> Augmented:
    """Hogels ``[x0, x0 + w) × [y0, y0 + h)`` of each sample (``size = (w, h)``), all directions: the exact frame
    of that window (:meth:`Frame.crop`; a crop of a camera array still points at the cameras); labels cut."""
    return scale(lf, frame, disparity, mask, x0=x0, y0=y0, size=size, k=1)


def scale(lf: Tensor, frame: Frame, disparity: Optional[Tensor] = None, mask: Optional[Tensor] = None, *,
          x0: Number, y0: Number, size: Tuple[int, int], k: Number, method: str = "subsample") -> Augmented:
    """A window of ``k·w × k·h`` hogels from ``(x0, y0)`` brought to ``size = (w, h)`` hogels, ``k`` per sample.

    ``"subsample"`` (EPINET's stride) keeps hogels ``x0 + k·i``: the frame is those hogels', ``k`` times coarser;
    ``"area"`` averages each ``k × k`` block, direction by direction (each camera's image box-filtered): its frame
    has the blocks' centres. Disparity (hogels per direction step) divides by ``k``; each label is one hogel's
    (the sampled one; for ``"area"`` the block's hogel at offset ``k // 2``), so none mixes depths. Masks follow
    the labels.
    """
    batch = lf.shape[0]
    ks = _per_sample(k, batch, name="k")
    x0s, y0s = _per_sample(x0, batch, name="x0"), _per_sample(y0, batch, name="y0")
    step = window_step(batch, frame.hogels, frame.directions, size, x0s, y0s, ks, method)
    ops = [("window", int(a), int(b), int(n), size[0], size[1], method) for a, b, n in
           zip(x0s.tolist(), y0s.tolist(), ks.tolist())]
    return _apply("scale", lf, frame, disparity, mask, step, ops, None if bool((ks == 1).all()) else 1.0 / ks.double())


def angular_crop(lf: Tensor, frame: Frame, disparity: Optional[Tensor] = None, mask: Optional[Tensor] = None, *,
                 directions: Tuple[int, int], j0x: Optional[Number] = None, j0y: Optional[Number] = None) -> Augmented:
    """Directions ``[j0, j0 + a)`` per axis (``directions = (ax, ay)``; centred by default): a subset of the views,
    EPINET's 9×9 → 7×7, LF-SR's 9×9 → 5×5, with its exact frame (:meth:`Frame.crop`). Disparities keep their values
    (hogels per direction step); the disparity map is the centre view's, so a window must keep the centre view:
    centred (``j0 = (A - a) / 2``), else an error."""
    return _views("angular_crop", lf, frame, disparity, mask, directions, (1, 1), j0x, j0y)


def angular_stride(lf: Tensor, frame: Frame, disparity: Optional[Tensor] = None, mask: Optional[Tensor] = None, *,
                   stride: Tuple[int, int]) -> Augmented:
    """Every ``m``-th direction per axis (``stride = (mx, my)``), centred: ``(A - 1) // m + 1`` directions kept
    symmetrically about the centre view. A point's image moves ``m`` times as far per kept step, so disparities
    multiply by ``m`` (the x stride; strides must agree where disparities are given)."""
    counts = tuple((frame.directions[a] - 1) // stride[a] + 1 for a in (0, 1))
    if disparity is not None and stride[0] != stride[1]:
        raise ValueError(f"angular_stride: a disparity map needs the same stride on x and y, got {tuple(stride)}")
    return _views("angular_stride", lf, frame, disparity, mask, counts, tuple(stride), None, None)


def angular_window(frame_directions: Tuple[int, int], size: Tuple[int, int], stride: Tuple[int, int],
                   j0x: Optional[Number], j0y: Optional[Number], name: str) -> Tuple[Number, Number]:
    """The start of a window of ``size`` directions in steps of ``stride``; centred where not given, and checked to
    keep the centre view (the labels' view) in its centre."""
    starts = []
    for axis, j0 in ((0, j0x), (1, j0y)):
        span = stride[axis] * (size[axis] - 1)
        centred = (frame_directions[axis] - 1 - span) / 2
        if j0 is None:
            if centred != int(centred):
                raise ValueError(f"{name}: {size[axis]} directions in steps of {stride[axis]} cannot be centred in "
                                 f"{frame_directions[axis]} (axis {'xy'[axis]})")
            j0 = int(centred)
        starts.append(j0)
    return starts[0], starts[1]


def _views(name: str, lf: Tensor, frame: Frame, disparity: Optional[Tensor], mask: Optional[Tensor],
           size: Tuple[int, int], stride: Tuple[int, int], j0x, j0y) -> Augmented:
    batch = lf.shape[0]
    j0x, j0y = angular_window(frame.directions, size, stride, j0x, j0y, name)
    jx, jy = _per_sample(j0x, batch, name="j0x"), _per_sample(j0y, batch, name="j0y")
    if disparity is not None:
        for axis, j0 in ((0, jx), (1, jy)):
            centre = (frame.directions[axis] - 1 - stride[axis] * (size[axis] - 1)) / 2
            if bool((j0.double() != centre).any()):
                raise ValueError(f"{name}: an off-centre window of views moves the centre view, whose disparity map "
                                 f"this is; centre it (j0 = {centre:g} on axis {'xy'[axis]}) or drop the labels")
    step = views_step(batch, frame.hogels, frame.directions, size, jx, jy, stride)
    ops = [("views", int(a), int(b), size[0], size[1], stride[0], stride[1]) for a, b in zip(jx.tolist(), jy.tolist())]
    scale_by = None if stride[0] == 1 else torch.full((batch,), float(stride[0]), dtype=torch.float64)
    return _apply(name, lf, frame, disparity, mask, step, ops, scale_by)


# ------------------------------------------------------------------------------------------- refocusing


def proxy_frame(hogels: Tuple[int, int], directions: Tuple[int, int]) -> Frame:
    """A parallel frame with these counts, hogel pitch 1 and angular step 1: translating it by ``dz`` shifts
    view ``j`` by ``dz·(j - centre)`` hogels, whatever frame the data were recorded on."""
    fov = tuple(2 * float(torch.atan(torch.tensor(a / 2.0, dtype=torch.float64))) * 180 / torch.pi for a in directions)
    return Frame(hogels=hogels, directions=directions, fov_deg=fov, size=tuple(float(n) for n in hogels),
                 name="refocus")


def refocus(lf: Tensor, frame: Union[Frame, Sequence[Frame]], disparity: Optional[Tensor] = None,
            mask: Optional[Tensor] = None, *, shift: Number, mode: str = "bilinear") -> Augmented:
    """Shift-sum refocus: view ``j`` of each sample shifted by ``shift[b]·(j - (A-1)/2)`` hogels on both axes
    (interpolated along hogels only, never between views), in one :func:`lftorch.translate` call for the batch.

    Every disparity grows by exactly ``shift`` whatever its depth, the centre view stays where it is, so the
    disparity map only changes value; rays shifted in from outside have no data (``valid`` 0). The frame of the
    result is ``frame`` re-indexed (its views re-aimed, no zoom), exact for any frame; unlike :func:`translate`
    with ``keep="convergence"``, which also zooms each view by ``(z_c - z)/(z_c - z - Δz)``.

    Args:
        lf: ``(B, C, Ny·Ay, Nx·Ax)``; ``frame``: its frame, or one per sample (all with the same counts).
        shift: ``(B,)`` or a number: hogels per direction step added to every disparity.
    """
    frames = Frames(frame, lf.shape[0]) if isinstance(frame, Frame) else frame
    first = frames[0] if isinstance(frames, Frames) else frame
    _check_batch_inputs("refocus", lf, first, disparity, mask)
    shifts = _per_sample(shift, lf.shape[0], torch.float64, "shift")
    proxy = proxy_frame(first.hogels, first.directions)
    out, valid = translation.translate(lf, proxy, proxy, mode=mode, dz=shifts.to(lf.device), return_mask=True)
    disp = None if disparity is None else float_labels(disparity) + shifts.to(
        disparity.device, float_labels(disparity).dtype).view(-1, 1, 1, 1)
    ops = [None if s == 0 else ("refocus", s) for s in shifts.tolist()]
    frames = frames.then(ops) if isinstance(frames, Frames) else Frames(frames).then(ops)
    return Augmented(out, frames, disp, mask, valid)


def translate(lf: Tensor, frame: Union[Frame, Sequence[Frame]], disparity: Optional[Tensor] = None,
              mask: Optional[Tensor] = None, *, dz: Number, keep: str = "fov", mode: str = "bilinear",
              label_mode: str = "nearest", valid: Optional[Tensor] = None) -> Augmented:
    """Move each sample's frame by ``dz[b]``: :func:`lftorch.translate` onto the frame at ``z + dz``
    (``keep="fov"``) or onto ``frame.moved(dz, keep="convergence")``, whose directions still end on a camera array's
    cameras (each camera's image shifted *and* zoomed by ``(z_c - z)/(z_c - z - dz)``; :func:`refocus` only
    shifts). Samples with ``dz = 0`` are left bit for bit.

    Every disparity changes by the amount for its depth (:func:`~lftorch.disparity.translated_disparity`) and the
    map is re-sampled onto the moved hogels: each centre-view ray of the moved frame is a centre-view ray of the
    original, so each moved hogel takes the label of the point the original saw along it (``label_mode``,
    nearest by default: no label mixes depths), corrected for the move; hogels whose ray leaves the original frame
    are masked out. Integer labels come back as float32.

    Args:
        lf: ``(B, C, Ny·Ay, Nx·Ax)``; ``frame``: its frame, or one per sample (samples of one frame are translated
            in one call).
        dz: ``(B,)`` or a number; ``keep``: ``"fov"`` or ``"convergence"``; ``mode``: the light field's
            interpolation; ``valid``: ``(B, 1, H, W)`` rays with data so far (``None``: all).
    """
    batch = lf.shape[0]
    frames = Frames(frame, batch) if isinstance(frame, Frame) else frame
    dz = _per_sample(dz, batch, torch.float64, "dz")
    if isinstance(frame, Frame):
        _check_batch_inputs("translate", lf, frame, disparity, mask)
    moved = [f if d == 0 else _after(f, ("moved", d, keep)) for f, d in zip(frames, dz.tolist())]
    disparity = float_labels(disparity)
    if mask is None and disparity is not None:
        mask = lf.new_ones(batch, 1, frames[0].hogels[1], frames[0].hogels[0])
    out = lf.clone()
    new_valid = None if valid is None else valid.clone()
    new_disp = None if disparity is None else disparity.clone()
    new_mask = None if mask is None else mask.clone()
    for src in dict.fromkeys(frames):  # samples of one frame translate together; dz = 0 stay as they are
        idx = [k for k, f in enumerate(frames) if f == src and dz[k] != 0]
        if not idx:
            continue
        moved_lf, has_data = _translate_group(lf[idx], src, [moved[k] for k in idx], dz[idx], keep, mode)
        out[idx] = moved_lf
        if valid is None:
            if new_valid is None:
                new_valid = lf.new_ones(batch, 1, *lf.shape[-2:])
            new_valid[idx] = has_data
        else:
            new_valid[idx] = has_data * _translate_group(valid[idx], src, [moved[k] for k in idx], dz[idx], keep,
                                                         "nearest")[0]
        if mask is not None:
            disp, new_mask[idx] = _translated_maps(src, [moved[k] for k in idx], dz[idx],
                                                   None if disparity is None else disparity[idx], mask[idx],
                                                   label_mode)
            if disp is not None:
                new_disp[idx] = disp
    ops = [None if d == 0 else ("moved", d, keep) for d in dz.tolist()]
    return Augmented(out, frames.then(ops), new_disp, new_mask, new_valid)


def _translate_group(lf: Tensor, src: Frame, dsts: List[Frame], dz: Tensor, keep: str, mode: str):
    """``(out, has_data)`` of samples of ``src`` translated onto ``dsts`` by ``dz``: one call where the moved frames
    differ only in position (``keep="fov"`` or a parallel frame), else one per sample."""
    if keep == "fov" or all(zc is None for zc in src.convergence_z):  # dst = src at z + dz
        return translation.translate(lf, src, src, mode=mode, dz=dz.to(lf.device), return_mask=True)
    outs = [translation.translate(lf[b:b + 1], src, dsts[b], mode=mode, dz=dz[b:b + 1].to(lf.device),
                                  return_mask=True) for b in range(lf.shape[0])]
    return tuple(map(torch.cat, zip(*outs)))


def _centre_view_sources(src: Frame, dst: Frame, dz: Tensor, axis: int) -> Tensor:
    """``(N,)``: the (fractional) hogel of ``src`` whose centre-view ray each centre-view hogel of ``dst``
    (``src`` moved by ``dz``) sees along. The source map is affine in the direction index, so an even count's
    centre is the mean of its two middle directions."""
    i, j = (v[0] for v in translation.source_coordinates(src, dst, axis, dz.reshape(1)))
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

"""One index map per batch: every geometric augmentation, and a refocus, composed, then applied once (:func:`gather`).

A crop, a stride, a box scale, a mirror, a transpose, a quarter turn, an angular crop or stride each re-index the
samples of an integral image separably (a :class:`Step`): output axis ``α`` (0: x, the columns; 1: y, the rows)
of sample ``b`` reads input axis ``α ^ swap[b]`` at

    hogel     = p0[b, α] + p1[b, α]·i + taps[b, α, t]     (weight weights[b, α, t]; one tap unless box-filtered)
    direction = q0[b, α] + q1[b, α]·j

for output hogel ``i`` and direction ``j``; its labels (hogel-indexed maps) read hogel ``p0 + p1·i + label[b, α]``,
one sample of one depth. A shift-sum refocus (a :class:`Shift`) reads, along each axis, direction ``j`` at the
position ``i - s[b]·(j - (A-1)/2)``, interpolated along hogels by the rules of the fused kernel
(:func:`lftorch.kernels.taps.line_taps`, :func:`~lftorch.kernels.taps.axis_taps` along hogels: no data outside
the band ``[-0.5, N-0.5]``, the edge half-sample clamped), so its taps depend on the direction and, at the
border, on the hogel.

:class:`IndexMap` is a chain of them on a source. Where each output column (and row) of the chain comes from is
found by walking the chain backwards from the output (:meth:`IndexMap.tables`): per sample and axis, every output
line ``i·A + j`` as a few source lines with weights, a table of the output's size, never the source's. Where the C++
kernel is built, the same tables (:class:`Offsets`, in elements of the source) come from its table builder instead,
computed from each step's affine terms and the refocus's shifts (:func:`built_offsets`, bit for bit the walk's, see
the tests; a chain of more than one refocus is walked), on a source of any strides: a hogel stride and a direction
stride per axis (an integral image's, or any ``(B, C, Ny, Ay, Nx, Ax)`` view's: :mod:`lftorch.augment.source`,
whose hogel-major layout a scale by stride reads fastest). :func:`gather` applies them to a batch in one pass: the C++
kernel ``lftorch/kernels/gather.cpp`` where it is built, else ``torch.take`` over the same offsets (the
straightforward path; the two agree, see the tests). Memory: the output and per-sample tables ``(B, H, T)`` and
``(B, W, T)``; nothing the size of the source.
"""

from __future__ import annotations

import ctypes
import functools
import math
from dataclasses import dataclass
from typing import NamedTuple, Optional, Tuple, Union

import numpy as np
import torch
from torch import Tensor

from ..kernels.entry import invoke, library, takes
from ..kernels.fused import _MODES  # (the kernels' mode codes)
from ..kernels.output import new_output
from ..kernels.taps import BAND_SLACK, CUBIC_A, TAPS_PER_AXIS, line_taps

__all__ = ["IndexMap", "Step", "Shift", "Lines", "Offsets", "table_offsets", "built_offsets", "gather", "gather_valid",
           "gather_maps", "KernelLimits", "kernel_limits"]

Pair = Tuple[int, int]
# a source's element strides per axis (x, then y): (between hogels, between directions)
Strides = Tuple[Pair, Pair]


class Lines(NamedTuple):
    """Where output lines come from at some point of a chain, per row ``r`` of the walk (an output axis of sample
    ``r % B``; the rows of both axes are walked together where they have the same counts): axis ``axis[r]`` of
    that point's image, output line ``i·A + j`` from its hogels ``hogel[r, i, j, t]`` (weights ``weight[r, i, j,
    t]``; the ``j`` axis is 1 long until a refocus makes them depend on the direction) at direction
    ``direction[r, j]``, output label ``i`` from hogel ``label[r, i]``; ``valid[r, i, j]``: whether the line has
    data (``None``: all do)."""

    axis: np.ndarray  # (R,) int64
    hogel: np.ndarray  # (R, N, 1 or A, T) int64
    weight: np.ndarray  # (R, N, 1 or A, T) float64
    direction: np.ndarray  # (R, A) int64
    label: np.ndarray  # (R, N) int64
    valid: Optional[np.ndarray] = None  # (R, N, A) bool

    @staticmethod
    def output(batch: int, axes: Tuple[int, ...], hogels: int, directions: int) -> "Lines":
        """The output's own lines along ``axes`` (rows ``k·B + b``: axis ``axes[k]`` of sample ``b``): line
        ``i·A + j`` is hogel ``i``, direction ``j``."""
        i, j = np.arange(hogels, dtype=np.int64), np.arange(directions, dtype=np.int64)
        rows = batch * len(axes)
        return Lines(np.repeat(np.asarray(axes, dtype=np.int64), batch),
                     np.broadcast_to(i[None, :, None, None], (rows, hogels, 1, 1)), np.ones((rows, hogels, 1, 1)),
                     np.broadcast_to(j[None], (rows, directions)), np.broadcast_to(i[None], (rows, hogels)))

    def part(self, k: int, batch: int) -> "Lines":
        """Rows ``k·B … (k+1)·B - 1``: one axis of every sample."""
        return Lines(*(None if v is None else v[k * batch:(k + 1) * batch] for v in self))

    def pruned(self) -> "Lines":
        """Without the taps that weigh 0 for every line of every sample (a padded box, a shift by whole hogels)."""
        if self.weight.shape[-1] == 1:
            return self
        keep = (self.weight.reshape(-1, self.weight.shape[-1]) != 0).any(axis=0)
        if keep.all() or not keep.any():
            return self
        return self._replace(hogel=self.hogel[..., keep], weight=self.weight[..., keep])


@functools.lru_cache(maxsize=64)
def _plain_taps(batch: int) -> Tuple[np.ndarray, np.ndarray]:
    """A pure re-indexing's taps and weights ``(batch, 2, 1)``: one tap at 0 of weight 1 (read-only, shared)."""
    taps, weights = np.zeros((batch, 2, 1), dtype=np.int64), np.ones((batch, 2, 1))
    taps.flags.writeable = weights.flags.writeable = False
    return taps, weights


def _pairs(a: np.ndarray) -> np.ndarray:
    """``a`` with its last two axes (old tap, new tap) as one, the new tap fastest."""
    return a.reshape(a.shape[:-2] + (a.shape[-2] * a.shape[-1],))


# Step.then's composition of the stacked terms (p0, p1, q0, q1, label): each composed term is a term of the first
# step (_FACTOR picks p1 or q1) times the second's, plus the first's own offset where _ADDED is 1
_FACTOR = np.array([1, 1, 3, 3, 1])
_ADDED = np.array([1, 0, 1, 0, 1])


@dataclass(frozen=True)
class Step:
    """One re-indexing of the previous output, per sample: output axis ``α`` reads previous axis ``α ^ swap`` at
    hogel ``p0 + p1·i + taps`` and direction ``q0 + q1·j``; labels at hogel ``p0 + p1·i + label``.

    ``hogels``, ``directions``: the counts it outputs, ``(x, y)``. numpy arrays (a map is a few hundred integers,
    which numpy handles faster than torch dispatches): ``(B,)`` bool (``swap``), ``(B, 2)`` int64, or
    ``(B, 2, T)`` (``taps``: offsets in previous hogels, int64, and their float64 ``weights``; ``T = 1`` for pure
    re-indexing)."""

    hogels: Pair
    directions: Pair
    swap: np.ndarray
    p0: np.ndarray
    p1: np.ndarray
    q0: np.ndarray
    q1: np.ndarray
    taps: np.ndarray
    weights: np.ndarray
    label: np.ndarray

    @staticmethod
    def of_terms(hogels: Pair, directions: Pair, swap: np.ndarray, terms: np.ndarray, taps: Optional[np.ndarray] = None,
                 weights: Optional[np.ndarray] = None) -> "Step":
        """The step of ``terms`` ``(B, 2, 5)`` (``p0, p1, q0, q1, label`` stacked, as :attr:`_terms` holds them) and
        ``taps``, ``weights`` (``None``: one tap of weight 1 at 0), its stacked terms kept as they are."""
        plain = taps is None
        if plain:
            taps, weights = _plain_taps(terms.shape[0])
        p0, p1, q0, q1, label = terms.transpose(2, 0, 1)
        step = Step(tuple(hogels), tuple(directions), swap, p0, p1, q0, q1, taps, weights, label)
        if plain:
            step.__dict__["_terms"] = (terms, True)  # (a cached_property: known already)
        return step

    @property
    def batch(self) -> int:
        return self.swap.shape[0]

    @functools.cached_property
    def _terms(self) -> Tuple[np.ndarray, bool]:
        """``p0, p1, q0, q1, label`` stacked ``(B, 2, 5)``, and whether the taps are one of weight 1 at 0."""
        plain = self.taps.shape[-1] == 1 and not self.taps.any() and bool((self.weights == 1).all())
        return np.stack([self.p0, self.p1, self.q0, self.q1, self.label], -1), plain

    def then(self, after: "Step") -> "Step":
        """This step followed by ``after`` (which re-indexes this step's output), as one step: per sample, output
        axis ``α`` of ``after`` reads this step's axis ``α ^ after.swap``, so the affine terms compose
        (``p0 + p1·(p0' + p1'·i + t') + t``) and the taps are every ``(after's tap, this tap)`` pair, in the order
        the chain's walk (:meth:`pull` of each) gives them."""
        swap = after.swap[:, None, None]
        (mine, plain), (theirs, plain_after) = self._terms, after._terms
        mine = np.where(swap, mine[:, ::-1], mine)  # this step's terms of the axis each output axis reads
        # p0 + p1·p0', p1·p1', q0 + q1·q0', q1·q1', p1·label' + label
        terms = mine[..., _FACTOR] * theirs + mine * _ADDED
        if plain and plain_after:
            return Step.of_terms(after.hogels, after.directions, self.swap ^ after.swap, terms)
        own_taps, own_weights = (np.where(swap, v[:, ::-1], v) for v in (self.taps, self.weights))
        taps = _pairs(mine[..., 1, None, None] * after.taps[..., :, None] + own_taps[..., None, :])
        weights = _pairs(after.weights[..., :, None] * own_weights[..., None, :])
        return Step.of_terms(after.hogels, after.directions, self.swap ^ after.swap, terms, taps, weights)

    def pull(self, lines: Lines) -> Lines:
        """``lines`` (positions in this step's output) as positions in its input."""
        rows, s = np.arange(len(lines.axis)) % self.batch, lines.axis
        terms, plain = self._terms
        p0, p1, q0, q1, label = terms[rows, s][:, :, None].transpose(1, 0, 2)  # each (R, 1)
        hogel, weight = p0[..., None, None] + p1[..., None, None] * lines.hogel, lines.weight
        if not plain:  # every (old tap, new tap) pair is a tap
            taps, weights = self.taps[rows, s][:, None, None, None], self.weights[rows, s][:, None, None, None]
            hogel, weight = _pairs(hogel[..., None] + taps), _pairs(weight[..., None] * weights)
        return Lines(s ^ self.swap[rows], hogel, weight, q0 + q1 * lines.direction, p0 + p1 * lines.label + label,
                     lines.valid)


@dataclass(frozen=True)
class Shift:
    """The shift-sum refocus of each sample: along each axis, output ``(i, j)`` reads direction ``j`` at hogel
    position ``i - shift[b]·(j - (A-1)/2)``, interpolated along hogels (``mode``) by the fused kernel's rules
    (:func:`lftorch.kernels.taps.line_taps`): a position outside ``[-0.5, N-0.5]`` has no data (weight 0, the line
    not valid), the edge half-sample repeats the edge hogel. Labels stay (the centre view does not move).
    ``shift``: ``(B,)`` float64; ``hogels``, ``directions``: its (unchanged) counts."""

    hogels: Pair
    directions: Pair
    shift: np.ndarray
    mode: str

    def __post_init__(self):
        if self.mode not in TAPS_PER_AXIS:
            raise ValueError(f"a refocus's mode must be one of {tuple(TAPS_PER_AXIS)}, got {self.mode!r}")

    @property
    def batch(self) -> int:
        return self.shift.shape[0]

    def _taps(self, n: int, a: int) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(hogel taps (T, B·n·a) int64, weights (T, B·n·a) float64, inside (B·n·a,) bool)`` of every output
        line ``(b, i, j)`` of an axis of ``n`` hogels and ``a`` directions, flattened (tap-major: each tap is then
        one ``np.take``): computed once, for both axes where they agree."""
        cache = self.__dict__.setdefault("_cache", {})  # (a frozen dataclass: its fields stay as they are)
        if (n, a) not in cache:
            cache[n, a] = self._taps_of(n, a)
        return cache[n, a]

    def _taps_of(self, n: int, a: int) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        i, j = np.arange(n, dtype=np.float64)[:, None], np.arange(a, dtype=np.float64)[None, :]
        hogel, weight, inside = line_taps(i - self.shift[:, None, None] * (j - (a - 1) / 2), n, self.mode)
        flat = lambda t: np.ascontiguousarray(np.moveaxis(t, -1, 0)).reshape(t.shape[-1], inside.size)  # noqa: E731
        return flat(hogel), flat(weight), inside.reshape(-1)

    def output(self, axes: Tuple[int, ...]) -> Lines:
        """:meth:`pull` of the refocused image's own lines along ``axes`` (:meth:`Lines.output`), read straight
        from the tap tables: what a chain that ends in this refocus starts its walk from."""
        n, a = self.hogels[axes[0]], self.directions[axes[0]]
        taps, weights, inside = self._taps(n, a)
        rows = self.batch * len(axes)

        def per_line(t: np.ndarray) -> np.ndarray:  # (T, B·n·a) -> (R, n, a, T)
            return np.tile(np.moveaxis(t.reshape(len(t), self.batch, n, a), 0, -1), (len(axes), 1, 1, 1))

        i, j = np.arange(n, dtype=np.int64), np.arange(a, dtype=np.int64)
        return Lines(np.repeat(np.asarray(axes, dtype=np.int64), self.batch), per_line(taps), per_line(weights),
                     np.broadcast_to(j[None], (rows, a)), np.broadcast_to(i[None], (rows, n)),
                     np.tile(inside.reshape(self.batch, n, a), (len(axes), 1, 1)))

    def pull(self, lines: Lines) -> Lines:
        """``lines`` (positions in the refocused image) as taps of the image before it, with their validity."""
        batch = len(lines.axis)
        hogel = weight = inside = None
        for s in (0, 1):
            pick = lines.axis == s
            if not pick.any() and (s == 1 or len(pick)):  # (an empty batch takes axis 0's empty tables)
                continue
            n, a = self.hogels[s], self.directions[s]
            taps, weights, ins = self._taps(n, a)
            # each line's entry of the tables, as one index into them flattened
            sample = np.arange(batch)[:, None, None, None] % self.batch
            at = (sample * n + lines.hogel) * a + lines.direction[:, None, :, None]  # (R, N, A, T)
            new = (np.moveaxis(taps.take(at, axis=1), 0, -1), np.moveaxis(weights.take(at, axis=1), 0, -1),
                   ins.take(at))  # (R, N, A, T, T') twice, (R, N, A, T)
            if hogel is None:
                hogel, weight, inside = new
            else:  # the axes' counts differ and samples read both: each sample its own axis's
                p = pick[:, None, None, None]
                hogel, weight, inside = (np.where(p[..., None], new[0], hogel),
                                         np.where(p[..., None], new[1], weight), np.where(p, new[2], inside))
        weight = _pairs(lines.weight[..., None] * weight)
        # a line has data where every tap it reads with a weight does
        valid = np.where(lines.weight != 0, inside, True).all(-1)
        valid = valid if lines.valid is None else valid & lines.valid
        return lines._replace(hogel=_pairs(hogel), weight=weight, valid=valid)


@dataclass(frozen=True)
class IndexMap:
    """A chain of :class:`Step` and :class:`Shift` on a source of ``source_hogels``, ``source_directions``
    (``(x, y)``), for a batch of ``batch``; :attr:`tables`: where each output line comes from."""

    source_hogels: Pair
    source_directions: Pair
    batch: int
    steps: Tuple[Union[Step, Shift], ...] = ()

    @staticmethod
    def identity(batch: int, hogels: Pair, directions: Pair) -> "IndexMap":
        return IndexMap(tuple(hogels), tuple(directions), int(batch))

    @property
    def hogels(self) -> Pair:
        return self.steps[-1].hogels if self.steps else self.source_hogels

    @property
    def directions(self) -> Pair:
        return self.steps[-1].directions if self.steps else self.source_directions

    @property
    def shifted(self) -> bool:
        """Whether a refocus is in the chain."""
        return any(isinstance(step, Shift) for step in self.steps)

    def then(self, step: Union[Step, Shift]) -> "IndexMap":
        """This map followed by ``step`` (which re-indexes this map's output), as one map: two steps in a row
        compose into one (:meth:`Step.then`), so the walk back from the output meets each run of them once."""
        if step.batch != self.batch:
            raise ValueError(f"a step for a batch of {step.batch} cannot follow a map of {self.batch}")
        if self.steps and isinstance(step, Step) and isinstance(self.steps[-1], Step):
            return IndexMap(self.source_hogels, self.source_directions, self.batch,
                            self.steps[:-1] + (self.steps[-1].then(step),))
        return IndexMap(self.source_hogels, self.source_directions, self.batch, self.steps + (step,))

    @functools.cached_property
    def tables(self) -> Tuple[Lines, Lines]:
        """The source lines of the output's columns (x) and rows (y): the chain walked back from the output, checked
        to lie inside the source, as :class:`Lines` flattened over the output lines: ``hogel (B, N·A, T)`` holds
        each output line's source lines ``hogel·A + direction``, ``weight`` the same shape, ``valid (B, N·A)``."""
        square = self.hogels[0] == self.hogels[1] and self.directions[0] == self.directions[1]
        walked = []
        for axes in ((0, 1),) if square else ((0,), (1,)):
            steps = list(self.steps)
            if steps and isinstance(steps[-1], Shift):  # its tables are the output's lines already
                lines = steps.pop().output(axes)
            else:
                lines = Lines.output(self.batch, axes, self.hogels[axes[0]], self.directions[axes[0]])
            for step in reversed(steps):
                lines = step.pull(lines)
            lines = lines.pruned()
            walked += [lines.part(k, self.batch) for k in range(len(axes))]
        out = []
        for axis, lines in enumerate(walked):
            hogels, directions = (np.asarray(c, dtype=np.int64)[lines.axis] for c in (self.source_hogels,
                                                                                       self.source_directions))
            for v, n in ((lines.hogel, hogels), (lines.direction, directions), (lines.label, hogels)):
                if (v < 0).any() or (v >= n.reshape((-1,) + (1,) * (v.ndim - 1))).any():
                    raise self._outside(axis)
            # every output line i·A + j as source lines hogel·A + direction
            line = lines.hogel * directions[:, None, None, None] + lines.direction[:, None, :, None]  # (B, N, A, T)
            flat = (len(line), line.shape[1] * line.shape[2], line.shape[-1])
            out.append(lines._replace(hogel=line.reshape(flat), weight=np.broadcast_to(lines.weight, line.shape)
                                      .copy().reshape(flat), valid=None if lines.valid is None else
                                      lines.valid.reshape(flat[:2])))
        return tuple(out)

    def _outside(self, axis: int) -> ValueError:
        return ValueError(f"index map reads outside the source ({self.source_hogels} hogels, "
                          f"{self.source_directions} directions) along output axis {axis}")

    def offsets(self, strides: Strides) -> "Offsets":
        """The gather's tables on a source whose hogels and directions lie ``strides = ((hogel, direction) along
        x, (hogel, direction) along y)`` elements apart (an integral image's ``((Ax·s, s), (Ay·r, r))`` for
        columns ``s`` and rows ``r`` apart; a hogel-major source's, :func:`lftorch.augment.hogel_major`, any
        other): built in C++ from the steps' affine terms (:func:`built_offsets`) where the kernel is built and
        takes the chain, else from :attr:`tables` (:func:`table_offsets`, the straightforward path; the two agree
        bit for bit, see the tests). Kept per ``strides``."""
        kept = self.__dict__.setdefault("_offsets", {})  # (a frozen dataclass: its fields stay as they are)
        strides = _checked_strides(strides)
        if strides not in kept:
            built = built_offsets(self, strides)
            kept[strides] = built if built is not None else table_offsets(self, strides)
        return kept[strides]

    def _any_offsets(self) -> "Offsets":
        """Offsets of some strides (weights, validity and labels are those of any): of a contiguous source, where
        none are kept yet."""
        kept = self.__dict__.get("_offsets")
        (nx, _), (ax, ay) = self.source_hogels, self.source_directions
        return next(iter(kept.values())) if kept else self.offsets(((ax, 1), (ay * nx * ax, nx * ax)))

    @property
    def weighted(self) -> bool:
        """Whether any output sample is a weighted sum of source samples (a box scale, a refocus)."""
        return self._any_offsets().weighted

    def valid(self, dtype: torch.dtype = torch.float32) -> Optional[Tensor]:
        """``(B, 1, H, W)``: 1 where an output ray has data, 0 where a refocus shifted it in from outside; ``None``
        where the chain has no refocus."""
        valid = self._any_offsets().valid
        if valid is None:
            return None
        vx, vy = (torch.from_numpy(v).to(dtype) for v in valid)
        return torch.mul(vy[:, None, :, None], vx[:, None, None, :])


def _checked_strides(strides: Strides) -> Strides:
    """``strides`` as ints, ``((hogel, direction) of x, (hogel, direction) of y)``, or a ValueError naming them."""
    try:
        (hx, dx), (hy, dy) = strides
        return (int(hx), int(dx)), (int(hy), int(dy))
    except (TypeError, ValueError):
        raise ValueError(f"a source's strides must be ((hogel, direction) along x, (hogel, direction) along y), "
                         f"got {strides!r}") from None


class Offsets(NamedTuple):
    """A map's gather tables on a source of ``strides`` (:meth:`IndexMap.offsets`), per output
    axis (0: the columns, 1: the rows; ``N`` hogels and ``A`` directions on it): output line ``l = i·A + j`` of
    sample ``b`` is the sum over ``t`` of ``weight[b, l, t]`` times the source ``offset[b, l, t]`` elements from
    the sample's first; ``valid[b, l]``: whether it has data (``None``: no refocus, all do); output label ``i``
    reads source hogel ``label[b, i]`` along source axis ``axis[b]``."""

    offset: Tuple[np.ndarray, np.ndarray]  # (B, N·A, T) int64
    weight: Tuple[np.ndarray, np.ndarray]  # (B, N·A, T) float64
    valid: Optional[Tuple[np.ndarray, np.ndarray]]  # (B, N·A) bool or uint8
    label: Tuple[np.ndarray, np.ndarray]  # (B, N) int64
    axis: Tuple[np.ndarray, np.ndarray]  # (B,) int64
    weighted: bool  # whether any line has more than one tap or a weight other than 1

    def labels(self, strides: Pair) -> Tuple[np.ndarray, np.ndarray]:
        """``(B, N, 1)`` per output axis: each label's offset in a hogel-indexed map of ``strides = (x, y)``."""
        stride = np.asarray(strides, dtype=np.int64)
        return tuple((label * stride[axis][:, None])[..., None] for label, axis in zip(self.label, self.axis))


def table_offsets(index: IndexMap, strides: Strides) -> Offsets:
    """:class:`Offsets` from the walked :attr:`IndexMap.tables` (numpy): each source line ``hogel·A + direction``
    at ``hogel·(hogel stride) + direction·(direction stride)`` of its axis's ``strides``."""
    stride = np.asarray(_checked_strides(strides), dtype=np.int64)  # (axis, hogel or direction)
    directions = np.asarray(index.source_directions, dtype=np.int64)
    tables = index.tables
    valid = None if any(t.valid is None for t in tables) else tuple(t.valid for t in tables)
    weighted = any(t.weight.shape[-1] > 1 or bool((t.weight != 1).any()) for t in tables)
    offsets = []
    for t in tables:
        hogel, direction = np.divmod(t.hogel, directions[t.axis][:, None, None])
        offsets.append(hogel * stride[t.axis, 0][:, None, None] + direction * stride[t.axis, 1][:, None, None])
    return Offsets(tuple(offsets), tuple(t.weight for t in tables), valid, tuple(t.label for t in tables),
                   tuple(t.axis for t in tables), weighted)


def built_offsets(index: IndexMap, strides: Strides) -> Optional[Offsets]:
    """:class:`Offsets` built by the C++ kernel (gather.cpp's ``lftorch_gather_tables``) from the affine terms of
    a chain of at most a step, a refocus and a step (as :meth:`IndexMap.then` composes them); ``None`` where the
    kernel is not built or the chain is another (more than one refocus, steps left uncomposed)."""
    steps = index.steps
    shifts = [k for k, step in enumerate(steps) if isinstance(step, Shift)]
    cut = shifts[0] if shifts else len(steps)
    lib = _library()
    if lib is None or len(shifts) > 1 or cut > 1 or len(steps) - cut > 2:
        return None
    batch = index.batch
    before = steps[0] if cut == 1 else None
    shift = steps[cut] if shifts else None
    after = steps[cut + 1] if len(steps) - cut == 2 else None
    keep = []  # every array the call reads or writes, alive until it returns
    terms = [_step_terms(step, batch, keep) for step in (before, after)]
    call = _TablesCall(0, batch, *terms)
    if shift is not None:
        amount = np.ascontiguousarray(shift.shift, dtype=np.float64)
        if amount.shape != (batch,) or not np.isfinite(amount).all():
            raise ValueError(f"a refocus of a batch of {batch} needs {batch} finite shifts, got {shift.shift!r}")
        keep.append(amount)
        call.shift, call.mode = amount.ctypes.data, _MODES[shift.mode]
        call.shift_hogels[:], call.shift_directions[:] = shift.hogels, shift.directions
    call.band_slack, call.cubic_a = BAND_SLACK, CUBIC_A
    call.taps_per_axis[:] = [TAPS_PER_AXIS[m] for m in _MODES]  # (in the codes' order, as fused.py's rules)
    call.source_hogels[:], call.source_directions[:] = index.source_hogels, index.source_directions
    (hx, dx), (hy, dy) = _checked_strides(strides)
    call.hogels[:], call.directions[:] = index.hogels, index.directions
    call.hogel_stride[:], call.direction_stride[:] = (hx, hy), (dx, dy)
    call.taps = terms[0].taps * terms[1].taps * (TAPS_PER_AXIS[shift.mode] if shift is not None else 1)
    lines = [n * a for n, a in zip(index.hogels, index.directions)]  # per sample and output axis
    (*offset, label_x, label_y, axis_x, axis_y), ints = _carved(
        np.int64, [batch * n * call.taps for n in lines] + [batch * n for n in index.hogels] + [batch] * 2)
    label, axis = [v.reshape(batch, n) for v, n in zip((label_x, label_y), index.hogels)], [axis_x, axis_y]
    weight, floats = _carved(np.float64, [batch * n * call.taps for n in lines])
    call.offset[:], call.label[:], call.axis[:], call.weight[:] = ints[:2], ints[2:4], ints[4:], floats
    valid = None
    if shift is not None:
        valid, call.valid[:] = _carved(np.uint8, [batch * n for n in lines])
        valid = [v.reshape(batch, n) for v, n in zip(valid, lines)]
    invoke(lib.lftorch_gather_tables, call, "lftorch's gather tables")
    if call.outside:
        raise index._outside(call.outside - 1)
    shape = [(batch, n, t) for n, t in zip(lines, call.kept)]  # (the kept taps fill each array's start)
    return Offsets(tuple(o[:math.prod(s)].reshape(s) for o, s in zip(offset, shape)),
                   tuple(w[:math.prod(s)].reshape(s) for w, s in zip(weight, shape)),
                   None if valid is None else tuple(valid), tuple(label), tuple(axis), bool(call.weighted))


def _carved(dtype, sizes: list) -> Tuple[list, list]:
    """Arrays of ``sizes`` elements of ``dtype`` carved from one new allocation, and their addresses (one lookup of
    the block's, ~1.5 µs each saved)."""
    block = np.empty(sum(sizes), dtype=dtype)
    at, start, arrays, addresses = block.ctypes.data, 0, [], []
    for n in sizes:
        arrays.append(block[start:start + n])
        addresses.append(at + start * block.itemsize)
        start += n
    return arrays, addresses


def _step_terms(step: Optional[Step], batch: int, keep: list) -> "_StepTerms":
    """gather.cpp's StepTerms of ``step`` (``None``: no step), its arrays checked and appended to ``keep``."""
    if step is None:
        return _StepTerms(None, None, None, None, 1, 1)
    terms, plain = step._terms
    arrays = (np.ascontiguousarray(step.swap, dtype=bool).view(np.uint8), np.ascontiguousarray(terms, dtype=np.int64),
              np.ascontiguousarray(step.taps, dtype=np.int64), np.ascontiguousarray(step.weights, dtype=np.float64))
    taps = arrays[2].shape[-1] if arrays[2].ndim == 3 else 0
    shapes = ((batch,), (batch, 2, 5), (batch, 2, taps), (batch, 2, taps))
    if taps < 1 or any(a.shape != want for a, want in zip(arrays, shapes)):
        raise ValueError(f"a step of a batch of {batch} needs swap {shapes[0]}, terms {shapes[1]} and taps and "
                         f"weights (B, 2, T) alike, got {[a.shape for a in arrays]}")
    keep.extend(arrays)
    return _StepTerms(*(a.ctypes.data for a in arrays), taps, int(plain))


def _offsets(t: Tensor, index: IndexMap, per_direction: bool = True):
    """``(base (B,), row offsets (B, R, Tr), row weights, column offsets (B, Q, Tc), column weights, valid)`` of
    ``index`` on ``t`` (a source :func:`gather` takes), in elements of ``t``'s storage from its first element
    (numpy, int64 and float64; label tables have one tap and no weights: ``None``); ``valid``:
    :attr:`Offsets.valid` (``None`` for labels)."""
    base = np.arange(index.batch, dtype=np.int64) * t.stride(0)
    if not per_direction:
        col, row = index._any_offsets().labels((t.stride(3), t.stride(2)))
        return base, row, None, col, None, None
    if t.ndim == 6:  # (B, C, Ny, Ay, Nx, Ax)
        strides = ((t.stride(4), t.stride(5)), (t.stride(2), t.stride(3)))
    else:  # (B, C, Ny·Ay, Nx·Ax): a hogel is Ax columns, Ay rows
        (ax, ay) = index.source_directions
        strides = ((ax * t.stride(3), t.stride(3)), (ay * t.stride(2), t.stride(2)))
    tables = index.offsets(strides)
    return base, tables.offset[1], tables.weight[1], tables.offset[0], tables.weight[0], tables.valid


def gather(t: Tensor, index: IndexMap, per_direction: bool = True) -> Tensor:
    """Apply ``index`` to ``t``: the source light fields (``per_direction``), as integral images ``(B, C, Ny·Ay,
    Nx·Ax)`` or ``(B, C, Ny, Ay, Nx, Ax)`` (hogel y, direction y, hogel x, direction x: the integral image is its
    ``view``; a hogel-major source, :func:`lftorch.augment.hogel_major`, a permuted one), or hogel-indexed maps
    ``(B, C, Ny, Nx)`` (labels: their one tap, no weights). Returns a new contiguous tensor ``(B, C, h·ay, w·ax)``
    (or ``(B, C, h, w)``) of ``t``'s dtype, the same whatever the source's layout. ``t`` may be any strided view
    (an expanded batch of one scene costs nothing)."""
    return _gather(t, index, per_direction, False)[0]


def gather_valid(t: Tensor, index: IndexMap) -> Tuple[Tensor, Optional[Tensor]]:
    """:func:`gather` of the integral images ``t`` and, with it, ``index.valid(t.dtype)`` (``(B, 1, h·ay, w·ax)``,
    a new contiguous tensor, or ``None`` where the map has no refocus): on the C++ kernel both are written in one
    pass, their fresh pages mapped together by its threads."""
    return _gather(t, index, True, True)


def _gather(t: Tensor, index: IndexMap, per_direction: bool, with_valid: bool) -> Tuple[Tensor, Optional[Tensor]]:
    """:func:`gather`, and the map's validity image where ``with_valid`` (else ``None``)."""
    (nx, ny), (ax, ay) = index.source_hogels, index.source_directions
    shapes = [(ny * ay, nx * ax), (ny, ay, nx, ax)] if per_direction else [(ny, nx)]
    if t.ndim < 2 or t.shape[0] != index.batch or tuple(t.shape[2:]) not in shapes:
        wanted = " or ".join(f"({index.batch}, C, {', '.join(map(str, s))})" for s in shapes)
        raise ValueError(f"gather: expected {wanted}, got {tuple(t.shape)}")
    base, row, row_w, col, col_w, valid = _offsets(t, index, per_direction)
    valid = valid if with_valid else None
    weighted = per_direction and index.weighted
    lib = _library()
    # (a batch of labels, a few thousand elements, is taken faster by _gather_torch's numpy indexing than the
    # kernel's call costs: ~80 against ~140 µs for 16 × 32 × 32 under load)
    if lib is not None and per_direction and t.device.type == "cpu" and \
            not (t.requires_grad and torch.is_grad_enabled()):
        kind = (1 if t.dtype == torch.float32 else 2 if t.dtype == torch.float64 else -1) if weighted else 0
        if kind >= 0 and not t.dtype.is_complex:
            out, fresh = _output((t.shape[0], t.shape[1], row.shape[1], col.shape[1]), t.dtype)
            # the kernel writes the validity image in float32 or float64 (a weighted map's); a copy's (a refocus
            # that leaves every ray its data, by no shift) is made here
            image, image_fresh = (None, False) if valid is None or kind == 0 else \
                _output((t.shape[0], 1, *out.shape[2:]), t.dtype)
            # (kept alive until the call returns; a copy's weights are not read: ~1.5 µs an address)
            needed = (base, row, col, row_w, col_w) if weighted else (base, row, col)
            arrays = [np.ascontiguousarray(a) for a in needed]
            base_at, row_at, col_at, *weights_at = (a.ctypes.data for a in arrays)
            row_w_at, col_w_at = weights_at or (None, None)
            col_axis = np.ascontiguousarray(index._any_offsets().axis[0], dtype=np.int64)
            valid_rows, valid_cols = (None, None) if image is None else \
                (np.ascontiguousarray(v, dtype=np.uint8) for v in (valid[1], valid[0]))
            call = _GatherCall(0, kind, t.element_size(), torch.get_num_threads(), int(fresh or image_fresh),
                               t.data_ptr(), out.data_ptr(), *out.shape, base_at, t.stride(1), row_at, row_w_at,
                               row.shape[2], col_at, col_w_at, col.shape[2], col_axis.ctypes.data,
                               *((None, None, None) if image is None else
                                 (image.data_ptr(), valid_rows.ctypes.data, valid_cols.ctypes.data)))
            if invoke(lib.lftorch_gather, call, "lftorch's gather kernel") == 0:
                return out, image if image is not None or valid is None else index.valid(t.dtype)
    return (_gather_torch(t, base, t.stride(1), row, row_w, col, col_w, weighted),
            None if valid is None else index.valid(t.dtype))


class KernelLimits(NamedTuple):
    """gather.cpp's size thresholds, in bytes of output: a fresh output is mapped up front from ``populate_bytes``
    on; transposed samples' tiles are streamed past the caches (AVX2, 4-byte elements) from ``stream_bytes`` on."""

    populate_bytes: int
    stream_bytes: int


def kernel_limits() -> Optional[KernelLimits]:
    """The built kernel's :class:`KernelLimits` (``None`` where it is not built)."""
    lib = _library()
    if lib is None:
        return None
    limits = getattr(lib, "_lftorch_limits", None)  # (asked once per loaded library: every output asks)
    if limits is None:
        out = (ctypes.c_int64 * 2)()
        lib.lftorch_gather_limits(out)
        limits = lib._lftorch_limits = KernelLimits(*out)
    return limits


def _output(shape: Tuple[int, ...], dtype: torch.dtype) -> Tuple[Tensor, bool]:
    """An output for the kernel and whether it is fresh: :func:`~lftorch.kernels.output.new_output` from the
    kernel's ``populate_bytes`` on, a plain ``torch.empty`` (not fresh) below, where asking which of its pages are
    mapped costs more than mapping them as they are written (a batch of labels)."""
    if math.prod(shape) * dtype.itemsize < kernel_limits().populate_bytes:
        return torch.empty(shape, dtype=dtype), False
    return new_output(shape, dtype)


def _gather_torch(t: Tensor, base: np.ndarray, stride_c: int, row: np.ndarray, row_w: np.ndarray, col: np.ndarray,
                  col_w: np.ndarray, weighted: bool) -> Tensor:
    """The straightforward path: every tap pair's elements taken from the storage ``t`` spans, summed with their
    weights (differentiable; integer data summed in float64 and rounded back). The indices and weights of each pair
    are formed in numpy (int64 and float64, as the tables are); the elements are taken by numpy's indexing where
    ``t`` is a CPU tensor of a numpy type that needs no gradient (the cheaper for a batch of labels: ~45 against
    ~60 µs for 16 × 32 × 32), else by ``torch.take``."""
    compute = t.dtype if t.is_floating_point() or not weighted else torch.float64
    span = 1 + sum((n - 1) * s for n, s in zip(t.shape, t.stride()))
    flat = t.as_strided((span,), (1,))
    if t.device.type == "cpu" and t.dtype in _NUMPY_TYPES and not (t.requires_grad and torch.is_grad_enabled()):
        array = flat.numpy()
        take = lambda index: torch.from_numpy(array[index])  # noqa: E731
    else:
        take = lambda index: flat.take(torch.from_numpy(index).to(t.device))  # noqa: E731
    lead = (base[:, None] + np.arange(t.shape[1], dtype=np.int64)[None, :] * stride_c)[:, :, None, None]  # (B, C, 1, 1)
    out = None
    for u in range(row.shape[2]):
        for v in range(col.shape[2]):
            part = take(lead + row[:, None, :, u, None] + col[:, None, None, :, v]).to(compute)
            if weighted:
                weight = row_w[:, None, :, u, None] * col_w[:, None, None, :, v]
                part = part * torch.from_numpy(weight).to(t.device, compute)
            out = part if out is None else out + part
    return (out if compute == t.dtype else out.round().to(t.dtype)).contiguous()


# the dtypes whose storage numpy can view (Tensor.numpy)
_NUMPY_TYPES = frozenset({torch.bool, torch.uint8, torch.int8, torch.int16, torch.int32, torch.int64, torch.float16,
                          torch.float32, torch.float64, torch.complex64, torch.complex128})


def gather_maps(maps: Tuple[Optional[Tensor], ...], index: IndexMap) -> Tuple[Optional[Tensor], ...]:
    """:func:`gather` of each hogel-indexed map (``None`` stays ``None``)."""
    return tuple(None if m is None else gather(m, index, per_direction=False) for m in maps)


class _GatherCall(ctypes.Structure):
    """gather.cpp's GatherCall, field for field."""

    _fields_ = [("size", ctypes.c_int64), ("kind", ctypes.c_int32), ("element_size", ctypes.c_int32),
                ("threads", ctypes.c_int32), ("fresh", ctypes.c_int32), ("src", ctypes.c_void_p),
                ("out", ctypes.c_void_p),
                *((n, ctypes.c_int64) for n in ("batch", "channels", "rows", "cols")), ("base", ctypes.c_void_p),
                ("channel_stride", ctypes.c_int64), ("row_offset", ctypes.c_void_p), ("row_weight", ctypes.c_void_p),
                ("row_taps", ctypes.c_int64), ("col_offset", ctypes.c_void_p), ("col_weight", ctypes.c_void_p),
                ("col_taps", ctypes.c_int64), ("col_axis", ctypes.c_void_p), ("valid", ctypes.c_void_p),
                ("valid_rows", ctypes.c_void_p),
                ("valid_cols", ctypes.c_void_p)]


class _StepTerms(ctypes.Structure):
    """gather.cpp's StepTerms, field for field."""

    _fields_ = [*((n, ctypes.c_void_p) for n in ("swap", "terms", "offsets", "weights")), ("taps", ctypes.c_int64),
                ("plain", ctypes.c_int32)]


class _TablesCall(ctypes.Structure):
    """gather.cpp's TablesCall, field for field."""

    _fields_ = [("size", ctypes.c_int64), ("batch", ctypes.c_int64), ("before", _StepTerms), ("after", _StepTerms),
                ("shift", ctypes.c_void_p), ("mode", ctypes.c_int32), ("band_slack", ctypes.c_double),
                ("cubic_a", ctypes.c_double), ("taps_per_axis", ctypes.c_int64 * 3),
                *((n, ctypes.c_int64 * 2) for n in ("shift_hogels", "shift_directions", "source_hogels",
                                                   "source_directions", "hogels", "directions", "hogel_stride",
                                                   "direction_stride")),
                ("taps", ctypes.c_int64),
                *((n, ctypes.c_void_p * 2) for n in ("offset", "weight", "valid", "label", "axis")),
                ("kept", ctypes.c_int64 * 2), ("weighted", ctypes.c_int32), ("outside", ctypes.c_int32)]


# The gather kernel for the vector path in use, built at first use (``lftorch.kernels.build``); ``None`` where it
# cannot be.
_library = library("gather", {"lftorch_gather": takes(_GatherCall), "lftorch_gather_tables": takes(_TablesCall),
                              "lftorch_gather_limits": ([ctypes.POINTER(ctypes.c_int64)], None)})

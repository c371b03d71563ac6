"""One index map per batch: every geometric augmentation composed, then applied once (:func:`gather`).

A crop, a stride, a box scale, a mirror, a transpose, a quarter turn, an angular crop or stride each re-index the
samples of an integral image separably: output axis ``α`` (0: x, the columns; 1: y, the rows) of sample ``b``
reads source axis ``α ^ swap[b]`` at

    hogel     = h0[b, α] + h1[b, α]·i + taps[b, α, t]     (weight weights[b, α, t]; one tap unless box-filtered)
    direction = d0[b, α] + d1[b, α]·j

for output hogel ``i`` and direction ``j``; its labels (hogel-indexed maps) read hogel ``h0 + h1·i +
label[b, α]``, one sample of one depth. :class:`IndexMap` holds those per-sample integers, :meth:`IndexMap.then`
composes a further re-indexing (:class:`Step`) into it without touching the data, and :func:`gather` applies the
map to a batch in one pass: the C++ kernel ``lftorch/kernels/gather.cpp`` where it is built, else ``torch.take``
over the same offsets (the straightforward path; the two agree exactly, see the tests). Memory: the output and
per-sample offset vectors ``(B, H)`` and ``(B, W)``; nothing the size of the source.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from typing import Optional, Tuple

import torch
from torch import Tensor

__all__ = ["IndexMap", "Step", "gather", "gather_maps"]

Pair = Tuple[int, int]


@dataclass(frozen=True)
class Step:
    """One re-indexing of the previous output, per sample: output axis ``α`` reads previous axis ``α ^ swap`` at
    hogel ``p0 + p1·i + taps`` and direction ``q0 + q1·j``; labels at hogel ``p0 + p1·i + label``.

    ``hogels``, ``directions``: the counts it outputs, ``(x, y)``. Tensors ``(B,)`` (``swap``), ``(B, 2)`` or
    ``(B, 2, T)`` (``taps``, ``weights``: offsets in previous hogels and their weights; ``T = 1`` for pure
    re-indexing)."""

    hogels: Pair
    directions: Pair
    swap: Tensor
    p0: Tensor
    p1: Tensor
    q0: Tensor
    q1: Tensor
    taps: Tensor
    weights: Tensor
    label: Tensor

    @staticmethod
    def identity(batch: int, hogels: Pair, directions: Pair) -> "Step":
        zeros = torch.zeros(batch, 2, dtype=torch.int64)
        return Step(tuple(hogels), tuple(directions), torch.zeros(batch, dtype=torch.bool), zeros, zeros + 1,
                    zeros, zeros + 1, zeros[..., None], torch.ones(batch, 2, 1, dtype=torch.float64), zeros)


@dataclass(frozen=True)
class IndexMap:
    """Where each output sample of a batch comes from in the source (the module docstring's form).

    ``source_hogels``, ``source_directions``: the source's counts ``(x, y)``; the other fields as :class:`Step`'s,
    relative to the source."""

    source_hogels: Pair
    source_directions: Pair
    step: Step

    @staticmethod
    def identity(batch: int, hogels: Pair, directions: Pair) -> "IndexMap":
        return IndexMap(tuple(hogels), tuple(directions), Step.identity(batch, hogels, directions))

    @property
    def batch(self) -> int:
        return self.step.swap.shape[0]

    @property
    def hogels(self) -> Pair:
        return self.step.hogels

    @property
    def directions(self) -> Pair:
        return self.step.directions

    @property
    def boxed(self) -> bool:
        """Whether any sample averages several source hogels (a box scale)."""
        return self.step.taps.shape[-1] > 1

    def then(self, step: Step) -> "IndexMap":
        """This map followed by ``step`` (which re-indexes this map's output), as one map."""
        m = self.step
        if step.swap.shape[0] != self.batch:
            raise ValueError(f"a step for a batch of {step.swap.shape[0]} cannot follow a map of {self.batch}")
        # step's output axis α reads this map's output axis α ^ swap: pick this map's terms of that axis
        axis = torch.stack([step.swap.long(), 1 - step.swap.long()], dim=1)  # (B, 2)
        pick = lambda t: t.gather(1, axis if t.ndim == 2 else axis[..., None].expand(-1, -1, t.shape[-1]))  # noqa
        h0, h1, d0, d1, label = (pick(t) for t in (m.p0, m.p1, m.q0, m.q1, m.label))
        taps, weights = pick(m.taps), pick(m.weights)
        # every (old tap, new tap) pair is a tap of the composition: offsets add, weights multiply
        new_taps = (taps[..., :, None] + h1[..., None, None] * step.taps[..., None, :]).flatten(-2)
        new_weights = (weights[..., :, None] * step.weights[..., None, :]).flatten(-2)
        composed = Step(step.hogels, step.directions, m.swap ^ step.swap, h0 + h1 * step.p0, h1 * step.p1,
                        d0 + d1 * step.q0, d1 * step.q1, new_taps, new_weights, label + h1 * step.label)
        return IndexMap(self.source_hogels, self.source_directions, composed)

    def _axis(self, axis: int, per_direction: bool) -> Tuple[Tensor, Tensor, Tensor]:
        """``(source axis (B,), source pixel index (B, n, T), weight (B, n, T))`` of output axis ``axis``: pixels
        ``i·A + j`` of the integral image (``per_direction``), or hogels ``i`` of a label map (its one tap)."""
        m = self.step
        source = (m.swap.long() ^ axis)  # (B,)
        i = torch.arange(m.hogels[axis], dtype=torch.int64)
        if not per_direction:
            return source, (m.p0[:, axis, None] + m.p1[:, axis, None] * i)[..., None] + m.label[:, axis, None, None], \
                torch.ones(1, 1, 1, dtype=torch.float64).expand(self.batch, m.hogels[axis], 1)
        j = torch.arange(m.directions[axis], dtype=torch.int64)
        hogel = (m.p0[:, axis, None, None] + m.p1[:, axis, None, None] * i[:, None])[..., None] \
            + m.taps[:, axis, None, None, :]  # (B, N, 1, T)
        direction = (m.q0[:, axis, None] + m.q1[:, axis, None] * j)[:, None, :, None]  # (B, 1, A, 1)
        count = torch.tensor(self.source_directions, dtype=torch.int64)[source][:, None, None, None]
        pixel = (hogel * count + direction).flatten(1, 2)  # (B, N·A, T)
        weight = m.weights[:, axis, None, :].expand(-1, pixel.shape[1], -1)
        self._check_range(axis, source, hogel, direction)
        return source, pixel, weight

    def _check_range(self, axis: int, source: Tensor, hogel: Tensor, direction: Tensor) -> None:
        """Every index inside the source: a map built from checked steps always is; this guards the kernel."""
        hogels = torch.tensor(self.source_hogels)[source]
        directions = torch.tensor(self.source_directions)[source]
        used = self.step.weights[:, axis] != 0
        h = torch.where(used[:, None, None, :], hogel, 0)
        if bool((h < 0).any() | (h >= hogels[:, None, None, None]).any() | (direction < 0).any()
                | (direction >= directions[:, None, None, None]).any()):
            raise ValueError(f"index map reads outside the source ({self.source_hogels} hogels, "
                             f"{self.source_directions} directions) along output axis {axis}")


def gather(t: Tensor, index: IndexMap, per_direction: bool = True) -> Tensor:
    """Apply ``index`` to ``t``: integral images ``(B, C, Ny·Ay, Nx·Ax)`` of the source (``per_direction``) or
    hogel-indexed maps ``(B, C, Ny, Nx)`` (labels: their one tap, no weights). Returns a new contiguous tensor
    ``(B, C, h·ay, w·ax)`` (or ``(B, C, h, w)``) of ``t``'s dtype. ``t`` may be any strided view (an expanded
    batch of one scene costs nothing)."""
    (nx, ny), (ax, ay) = index.source_hogels, index.source_directions
    shape = (ny * ay, nx * ax) if per_direction else (ny, nx)
    if t.ndim != 4 or t.shape[0] != index.batch or tuple(t.shape[-2:]) != shape:
        raise ValueError(f"gather: expected ({index.batch}, C, {shape[0]}, {shape[1]}), got {tuple(t.shape)}")
    stride_b, stride_c, stride_y, stride_x = t.stride()
    axis_stride = torch.tensor([stride_x, stride_y], dtype=torch.int64)
    (src_c, col, col_w), (src_r, row, row_w) = (index._axis(a, per_direction) for a in (0, 1))
    col = col * axis_stride[src_c][:, None, None]
    row = row * axis_stride[src_r][:, None, None]
    base = torch.arange(index.batch, dtype=torch.int64) * stride_b
    weighted = per_direction and index.boxed
    lib = _library()
    if lib is not None and t.device.type == "cpu" and not (t.requires_grad and torch.is_grad_enabled()):
        kind = (1 if t.dtype == torch.float32 else 2 if t.dtype == torch.float64 else -1) if weighted else 0
        if kind >= 0 and not t.dtype.is_complex:
            out = torch.empty(t.shape[0], t.shape[1], row.shape[1], col.shape[1], dtype=t.dtype)
            arrays = [a.contiguous() for a in (base, row, row_w, col, col_w)]
            ptr = lambda a: ctypes.c_void_p(a.data_ptr())  # noqa: E731
            status = lib.lftorch_gather(kind, t.element_size(), ptr(t), ptr(out), out.shape[0], out.shape[1],
                                        out.shape[2], out.shape[3], ptr(arrays[0]), stride_c,
                                        ptr(arrays[1]), ptr(arrays[2]) if weighted else None, row.shape[2],
                                        ptr(arrays[3]), ptr(arrays[4]) if weighted else None, col.shape[2],
                                        torch.get_num_threads())
            if status == 0:
                return out
    return _gather_torch(t, base, stride_c, row, row_w, col, col_w, weighted)


def _gather_torch(t: Tensor, base: Tensor, stride_c: int, row: Tensor, row_w: Tensor, col: Tensor, col_w: Tensor,
                  weighted: bool) -> Tensor:
    """The straightforward path: every tap pair's elements by ``torch.take`` over the storage ``t`` spans, summed
    with their weights (differentiable)."""
    device = t.device
    span = 1 + sum((n - 1) * s for n, s in zip(t.shape, t.stride()))
    flat = t.as_strided((span,), (1,))
    channel = torch.arange(t.shape[1], dtype=torch.int64) * stride_c
    lead = (base[:, None] + channel[None, :])[:, :, None, None]  # (B, C, 1, 1)
    out = None
    for u in range(row.shape[2]):
        for v in range(col.shape[2]):
            index = lead + row[:, None, :, u, None] + col[:, None, None, :, v]
            part = flat.take(index.to(device))
            if weighted:
                weight = (row_w[:, None, :, u, None] * col_w[:, None, None, :, v]).to(device, t.dtype)
                part = part * weight
            out = part if out is None else out + part
    return out.contiguous()


def gather_maps(maps: Tuple[Optional[Tensor], ...], index: IndexMap) -> Tuple[Optional[Tensor], ...]:
    """:func:`gather` of each hogel-indexed map (``None`` stays ``None``)."""
    return tuple(None if m is None else gather(m, index, per_direction=False) for m in maps)


_LIBRARY: list = []


def _library() -> Optional[ctypes.CDLL]:
    """The gather kernel, built at first use (``lftorch.kernels.build``); ``None`` where it cannot be."""
    if not _LIBRARY:
        from ..kernels.build import load

        lib = load("gather")
        if lib is not None:
            i64, ptr = ctypes.c_int64, ctypes.c_void_p
            lib.lftorch_gather.argtypes = [ctypes.c_int, ctypes.c_int, ptr, ptr, i64, i64, i64, i64, ptr, i64,
                                           ptr, ptr, i64, ptr, ptr, i64, ctypes.c_int]
            lib.lftorch_gather.restype = ctypes.c_int
        _LIBRARY.append(lib)
    return _LIBRARY[0]

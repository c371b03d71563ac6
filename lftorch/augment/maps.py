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

import numpy as np
import torch
from torch import Tensor

__all__ = ["IndexMap", "Step", "gather", "gather_maps"]

Pair = Tuple[int, int]


@dataclass(frozen=True)
class Step:
    """One re-indexing of the previous output, per sample: output axis ``α`` reads previous axis ``α ^ swap`` at
    hogel ``p0 + p1·i + taps`` and direction ``q0 + q1·j``; labels at hogel ``p0 + p1·i + label``.

    ``hogels``, ``directions``: the counts it outputs, ``(x, y)``. numpy arrays (a map is a few hundred integers,
    which numpy composes faster than torch dispatches): ``(B,)`` bool (``swap``), ``(B, 2)`` int64, or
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
    def identity(batch: int, hogels: Pair, directions: Pair) -> "Step":
        zeros = np.zeros((batch, 2), dtype=np.int64)
        return Step(tuple(hogels), tuple(directions), np.zeros(batch, dtype=bool), zeros, zeros + 1, zeros,
                    zeros + 1, zeros[..., None], np.ones((batch, 2, 1)), zeros)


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
        axis = np.stack([step.swap, ~step.swap], axis=1).astype(np.int64)  # (B, 2)
        h0, h1, d0, d1, label = (np.take_along_axis(t, axis, 1) for t in (m.p0, m.p1, m.q0, m.q1, m.label))
        taps, weights = (np.take_along_axis(t, axis[..., None], 1) for t in (m.taps, m.weights))
        # every (old tap, new tap) pair is a tap of the composition: offsets add, weights multiply
        batch = self.batch
        new_taps = (taps[..., :, None] + h1[..., None, None] * step.taps[..., None, :]).reshape(batch, 2, -1)
        new_weights = (weights[..., :, None] * step.weights[..., None, :]).reshape(batch, 2, -1)
        composed = Step(step.hogels, step.directions, m.swap ^ step.swap, h0 + h1 * step.p0, h1 * step.p1,
                        d0 + d1 * step.q0, d1 * step.q1, new_taps, new_weights, label + h1 * step.label)
        return IndexMap(self.source_hogels, self.source_directions, composed)

    def _axis(self, axis: int, per_direction: bool) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(source axis (B,), source pixel index (B, n, T), weight (B, n, T))`` of output axis ``axis``: pixels
        ``i·A + j`` of the integral image (``per_direction``), or hogels ``i`` of a label map (its one tap)."""
        m = self.step
        source = m.swap.astype(np.int64) ^ axis  # (B,)
        i = np.arange(m.hogels[axis], dtype=np.int64)
        hogel = (m.p0[:, axis, None] + m.p1[:, axis, None] * i)[:, :, None]  # (B, N, 1)
        if not per_direction:
            pixel = hogel + m.label[:, axis, None, None]
            self._check_range(axis, source, pixel[..., None], np.zeros((1, 1, 1, 1), dtype=np.int64), False)
            return source, pixel, np.ones(pixel.shape)
        j = np.arange(m.directions[axis], dtype=np.int64)
        hogel = hogel[:, :, :, None] + m.taps[:, axis, None, None, :]  # (B, N, 1, T)
        direction = (m.q0[:, axis, None] + m.q1[:, axis, None] * j)[:, None, :, None]  # (B, 1, A, 1)
        self._check_range(axis, source, hogel, direction, True)
        count = np.asarray(self.source_directions, dtype=np.int64)[source][:, None, None, None]
        pixel = (hogel * count + direction).reshape(self.batch, -1, hogel.shape[-1])  # (B, N·A, T)
        weight = np.broadcast_to(m.weights[:, axis, None, :], pixel.shape)
        return source, pixel, weight

    def _check_range(self, axis: int, source: np.ndarray, hogel: np.ndarray, direction: np.ndarray,
                     tapped: bool) -> None:
        """Every index inside the source: a map built from checked steps always is; this guards the kernel."""
        hogels = np.asarray(self.source_hogels)[source][:, None, None, None]
        directions = np.asarray(self.source_directions)[source][:, None, None, None]
        if tapped:
            hogel = np.where(self.step.weights[:, axis, None, None, :] != 0, hogel, 0)
        if (hogel < 0).any() or (hogel >= hogels).any() or (direction < 0).any() or (direction >= directions).any():
            raise ValueError(f"index map reads outside the source ({self.source_hogels} hogels, "
                             f"{self.source_directions} directions) along output axis {axis}")


def _offsets(t: Tensor, index: IndexMap, per_direction: bool = True):
    """``(base (B,), row offsets (B, R, Tr), row weights, column offsets (B, Q, Tc), column weights)`` of ``index``
    on ``t``, in elements of ``t``'s storage from its first element (numpy, int64 and float64)."""
    stride_b, stride_c, stride_y, stride_x = t.stride()
    axis_stride = np.asarray([stride_x, stride_y], dtype=np.int64)
    (src_c, col, col_w), (src_r, row, row_w) = (index._axis(a, per_direction) for a in (0, 1))
    return (np.arange(index.batch, dtype=np.int64) * stride_b, row * axis_stride[src_r][:, None, None], row_w,
            col * axis_stride[src_c][:, None, None], col_w)


def gather(t: Tensor, index: IndexMap, per_direction: bool = True) -> Tensor:
    """Apply ``index`` to ``t``: integral images ``(B, C, Ny·Ay, Nx·Ax)`` of the source (``per_direction``) or
    hogel-indexed maps ``(B, C, Ny, Nx)`` (labels: their one tap, no weights). Returns a new contiguous tensor
    ``(B, C, h·ay, w·ax)`` (or ``(B, C, h, w)``) of ``t``'s dtype. ``t`` may be any strided view (an expanded
    batch of one scene costs nothing)."""
    (nx, ny), (ax, ay) = index.source_hogels, index.source_directions
    shape = (ny * ay, nx * ax) if per_direction else (ny, nx)
    if t.ndim != 4 or t.shape[0] != index.batch or tuple(t.shape[-2:]) != shape:
        raise ValueError(f"gather: expected ({index.batch}, C, {shape[0]}, {shape[1]}), got {tuple(t.shape)}")
    base, row, row_w, col, col_w = _offsets(t, index, per_direction)
    weighted = per_direction and index.boxed
    lib = _library()
    if lib is not None and t.device.type == "cpu" and not (t.requires_grad and torch.is_grad_enabled()):
        kind = (1 if t.dtype == torch.float32 else 2 if t.dtype == torch.float64 else -1) if weighted else 0
        if kind >= 0 and not t.dtype.is_complex:
            out = torch.empty(t.shape[0], t.shape[1], row.shape[1], col.shape[1], dtype=t.dtype)
            arrays = [np.ascontiguousarray(a) for a in (base, row, row_w, col, col_w)]
            ptr = lambda a: ctypes.c_void_p(a.ctypes.data)  # noqa: E731
            status = lib.lftorch_gather(kind, t.element_size(), ctypes.c_void_p(t.data_ptr()),
                                        ctypes.c_void_p(out.data_ptr()), out.shape[0], out.shape[1], out.shape[2],
                                        out.shape[3], ptr(arrays[0]), t.stride(1), ptr(arrays[1]),
                                        ptr(arrays[2]) if weighted else None, row.shape[2], ptr(arrays[3]),
                                        ptr(arrays[4]) if weighted else None, col.shape[2], torch.get_num_threads())
            if status == 0:
                return out
    return _gather_torch(t, base, t.stride(1), row, row_w, col, col_w, weighted)


def _gather_torch(t: Tensor, base: np.ndarray, stride_c: int, row: np.ndarray, row_w: np.ndarray, col: np.ndarray,
                  col_w: np.ndarray, weighted: bool) -> Tensor:
    """The straightforward path: every tap pair's elements by ``torch.take`` over the storage ``t`` spans, summed
    with their weights (differentiable)."""
    device = t.device
    span = 1 + sum((n - 1) * s for n, s in zip(t.shape, t.stride()))
    flat = t.as_strided((span,), (1,))
    base, row, row_w, col, col_w = (torch.from_numpy(np.ascontiguousarray(a)) for a in (base, row, row_w, col, col_w))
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

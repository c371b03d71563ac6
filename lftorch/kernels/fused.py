"""The fused kernel (``fused.cpp``): both separable passes in one sweep over the output rows, without gradients.

Per output row it sums the few source rows with a non-zero weight over the source columns the sample needs
into a buffer that stays in cache, then writes the row from that buffer with a small per-column table of
indices and weights. So it reads each needed source line about once, writes the output once and allocates
nothing larger than a row. :func:`build_tables` turns the sampling positions of both axes into those tables
(``tables.cpp``: float64 positions, zero weights dropped); :func:`run` calls the kernel. The ``grid_sample`` path
(:mod:`lftorch.kernels.grid`) gives the same results to float32 rounding and is the differentiable one.
"""

from __future__ import annotations

import ctypes
import struct
from dataclasses import dataclass, field, fields

import numpy as np
import torch
from torch import Tensor

from ..checks import has_internal_overlap
from .entry import invoke, library, takes
from .output import new_output
from .taps import BAND_SLACK, CUBIC_A, TAPS_PER_AXIS

__all__ = ["FusedTables", "build_tables", "run", "available", "fused_sample", "DTYPES", "vector_path"]

# Element types the kernel reads and writes, by the code fused.cpp knows them by. float16/bfloat16 are
# accumulated in float32, as on the grid_sample path.
DTYPES = {torch.float32: 0, torch.float64: 1, torch.float16: 2, torch.bfloat16: 3}

# Needed source columns closer than this are read as one run: a few unused columns (up to two cache lines of
# float32) cost less than starting another run, and the longer runs stream for the prefetchers. Table 5.1 half
# (runs of ~8 needed columns ~22 apart), thread CPU time per call on 1 thread, AVX2 EPYC, side by side: 16 ->
# 32 took nearest from 2.97 to 2.42 ms and bilinear from 5.45 to 4.97 ms (bicubic, training batch: the same).
_GAP = 32

# Outputs at least this large are written with non-temporal stores: far larger than the caches, they would
# only evict the source rows still to be read, and streaming saves reading each line before writing it.
_STREAM_BYTES = 64 * 2**20


@dataclass(frozen=True)
class FusedTables:
    """What the fused kernel needs for one call, built by :func:`build_tables`: numpy arrays (int32 indices, weights
    in the accumulation dtype) handed to the kernel as they are, and the validity of each axis as tensors.

    ``batch`` is the input's batch size, or 1 where every sample shares one Δz (and so one set of tables).
    """

    batch: int
    source_shape: tuple[int, int]  # (H, W) of the light field the tables read
    out_shape: tuple[int, int]  # (R, K) of the output they write
    row_ptr: np.ndarray  # (batch, R+1): row taps of output row r are row_index/row_weight[row_ptr[r]:row_ptr[r+1]]
    row_index: np.ndarray  # source row of each row tap
    row_weight: np.ndarray
    seg_ptr: np.ndarray  # (batch+1,): the column runs of sample b are seg_*[seg_ptr[b]:seg_ptr[b+1]]
    seg_start: np.ndarray  # first source column of a run; a sample's runs lie one after another in the buffer
    seg_length: np.ndarray
    buffer_length: int  # the longest sample's runs: the buffer each thread keeps (plus a zero slot)
    col_index: np.ndarray  # (batch, T, K): buffer position of each column tap (the zero slot where unused)
    col_weight: np.ndarray  # (batch, T, K)
    valid_x: Tensor  # (batch, Mx, Kx) bool: which output columns have data
    valid_y: Tensor  # (batch, My, Ky)
    # the arrays' addresses in the kernel's order (row_ptr, row_index, row_weight, seg_ptr, seg_start, seg_length,
    # col_index, col_weight), taken once: numpy's .ctypes costs ~4 µs an array, at every call of a kept module
    addresses: tuple[int, ...] = field(init=False, repr=False, compare=False)

    @property
    def taps(self) -> int:
        return self.col_index.shape[1]

    def __reduce__(self):
        """Pickles and copies go through ``__init__``: their ``addresses`` are their own arrays'."""
        return type(self), tuple(getattr(self, f.name) for f in fields(self) if f.init)

    def __post_init__(self):
        """Every index the kernel will follow is checked once, here: tables made or changed by hand cannot make it
        read or write out of bounds."""
        (height, width), (rows, cols), b = self.source_shape, self.out_shape, self.batch
        ints = (self.row_ptr, self.row_index, self.seg_ptr, self.seg_start, self.seg_length, self.col_index)
        if any(not isinstance(a, np.ndarray) or a.dtype != np.int32 or not a.flags.c_contiguous for a in ints) or any(
                not isinstance(a, np.ndarray) or a.dtype not in (np.float32, np.float64) or not a.flags.c_contiguous
                or a.dtype != self.row_weight.dtype for a in (self.row_weight, self.col_weight)):
            raise ValueError("the tables' indices must be contiguous int32 arrays and their weights contiguous float32 "
                             "or float64 arrays of one dtype")
        taps = self.row_index.size
        if (self.row_ptr.shape != (b, rows + 1) or self.row_weight.shape != (taps,)
                or (self.row_ptr.size and (self.row_ptr.min() < 0 or self.row_ptr.max() > taps
                                          or (np.diff(self.row_ptr, axis=1) < 0).any()))):
            raise ValueError(f"the tables' row pointers must be ({b}, {rows + 1}), ascending within [0, {taps}]")
        if taps and (self.row_index.min() < 0 or self.row_index.max() >= height):
            raise ValueError(f"the tables' row taps read source rows {self.row_index.min()}..{self.row_index.max()}, "
                             f"outside the source's {height}")
        segments = self.seg_start.size
        if (self.seg_ptr.shape != (b + 1,) or self.seg_length.shape != (segments,) or self.seg_ptr[0] != 0
                or self.seg_ptr[-1] != segments or (np.diff(self.seg_ptr) < 0).any()):
            raise ValueError(f"the tables' column runs must be indexed by ({b + 1},) ascending pointers")
        ends = self.seg_start.astype(np.int64) + self.seg_length
        total = np.concatenate(([0], np.cumsum(self.seg_length, dtype=np.int64)))
        lengths = total[self.seg_ptr[1:]] - total[self.seg_ptr[:-1]]  # each sample's runs, one after another
        if segments and (self.seg_start.min() < 0 or self.seg_length.min() < 0 or ends.max() > width
                         or lengths.max() > self.buffer_length):
            raise ValueError(f"the tables' column runs must lie in the source's {width} columns and fit the buffer "
                             f"of {self.buffer_length}")
        if (self.col_index.ndim != 3 or self.col_index.shape[::2] != (b, cols)
                or self.col_weight.shape != self.col_index.shape):
            raise ValueError(f"the tables' column taps must be ({b}, T, {cols}), indices and weights alike")
        if self.col_index.size and (self.col_index.min() < 0 or self.col_index.max() > self.buffer_length):
            raise ValueError(f"the tables' column taps read buffer positions up to {self.col_index.max()}, past the "
                             f"buffer of {self.buffer_length} (and its zero slot)")
        object.__setattr__(self, "addresses", tuple(a.ctypes.data for a in (
            self.row_ptr, self.row_index, self.row_weight, self.seg_ptr, self.seg_start, self.seg_length,
            self.col_index, self.col_weight)))


def available() -> bool:
    """Whether the C++ kernel and its table builder are built (or can be); warns once where they cannot."""
    return _library() is not None and _tables_library() is not None


# torch.compile takes available()'s result as a constant (no graph break in choose_kernel). This is what
# torch.compiler.assume_constant_result does, set here without importing torch._dynamo at import time (1.2 s of
# CPU); tests/test_kernels.py checks that the decorator still sets exactly this.
available._dynamo_marked_constant = True


def vector_path() -> str | None:
    """The vector path of the fused kernel that runs here (``"avx512"``, ``"avx2"``, ``"scalar"``), or ``None``."""
    lib = _library()
    return None if lib is None else lib.lftorch_vector_path().decode()


class _FusedCall(ctypes.Structure):
    """fused.cpp's FusedCall, field for field."""

    _fields_ = [("size", ctypes.c_int64), ("dtype", ctypes.c_int32), ("stream", ctypes.c_int32),
                ("fresh", ctypes.c_int32), ("threads", ctypes.c_int32), ("src", ctypes.c_void_p),
                ("src_shape", ctypes.c_int64 * 4), ("src_strides", ctypes.c_int64 * 4), ("out", ctypes.c_void_p),
                ("out_shape", ctypes.c_int64 * 4), ("out_strides", ctypes.c_int64 * 4),
                ("buffer_length", ctypes.c_int64), ("row_ptr", ctypes.c_void_p), ("row_index", ctypes.c_void_p),
                ("row_weight", ctypes.c_void_p), ("seg_ptr", ctypes.c_void_p), ("seg_start", ctypes.c_void_p),
                ("seg_length", ctypes.c_void_p), ("taps", ctypes.c_int64), ("col_index", ctypes.c_void_p),
                ("col_weight", ctypes.c_void_p), ("table_batch", ctypes.c_int64)]


class _Rules(ctypes.Structure):
    """tables.cpp's Rules: taps.py's constants, the one definition of them."""

    _fields_ = [("band_slack", ctypes.c_double), ("cubic_a", ctypes.c_double),
                ("taps_per_axis", ctypes.c_int64 * 3)]


class _TablesCall(ctypes.Structure):
    """tables.cpp's TablesCall, field for field."""

    _fields_ = [("size", ctypes.c_int64), *((n, ctypes.c_void_p) for n in ("ix", "jx", "iy", "jy")),
                *((n, ctypes.c_int64) for n in ("batch", "mx", "kx", "my", "ky", "k", "nx", "ax", "ny", "ay")),
                ("mode", ctypes.c_int32), ("double_weights", ctypes.c_int32), ("gap", ctypes.c_int64),
                ("rules", _Rules),
                *((n, ctypes.c_void_p) for n in ("row_ptr", "row_index", "row_weight", "seg_ptr", "seg_start",
                                                 "seg_length", "col_index", "col_weight", "valid_x", "valid_y",
                                                 "counts"))]


_library = library("fused", {"lftorch_fused_translate": takes(_FusedCall),
                             "lftorch_vector_path": ([], ctypes.c_char_p)})
_tables_library = library("tables", {"lftorch_build_tables": takes(_TablesCall)})


_MODES = {"nearest": 0, "bilinear": 1, "bicubic": 2}


def build_tables(coords_x: tuple[Tensor, Tensor], coords_y: tuple[Tensor, Tensor], hogels: tuple[int, int],
                 directions: tuple[int, int], mode: str, dtype: torch.dtype, antialias: int = 1) -> FusedTables:
    """The fused kernel's tables for sampling a source of ``hogels``/``directions`` at the given positions, built
    by ``tables.cpp`` with the rules of :func:`~lftorch.kernels.taps.axis_taps` (the tests compare the two).

    Args:
        coords_x, coords_y: source ``(i, j)`` indices of each axis, float64 ``(B, M·k, K·k)`` for an output of
            ``M`` hogels × ``K`` directions (:func:`source_coordinates` on the frame with ``k`` times the hogels and
            directions).
        hogels, directions: the source frame's ``(x, y)`` counts.
        mode: ``"nearest"``, ``"bilinear"`` or ``"bicubic"``.
        dtype: the light field's dtype (weights are float64 for float64, float32 otherwise).
        antialias: ``k``: each output sample is the mean of its ``k×k`` sub-rays per axis that have data (as
            :func:`~lftorch.translate`'s ``antialias``), folded into the taps.
    """
    lib = _tables_library()
    if lib is None:
        raise RuntimeError("lftorch's table builder is unavailable; use the grid_sample path")
    if mode not in _MODES:
        raise ValueError(f"mode must be one of {list(_MODES)}, got {mode!r}")
    if isinstance(antialias, bool) or not isinstance(antialias, int) or antialias < 1:
        raise ValueError(f"antialias must be an integer >= 1, got {antialias!r}")
    counts = [*hogels, *directions]
    if len(counts) != 4 or any(isinstance(c, bool) or not isinstance(c, int) or c < 1 for c in counts):
        raise ValueError(f"hogels and directions must be (x, y) pairs of positive integers, got {hogels}, {directions}")
    shapes = [tuple(t.shape) for t in (*coords_x, *coords_y)]
    if (any(len(s) != 3 for s in shapes) or shapes[0] != shapes[1] or shapes[2] != shapes[3]
            or shapes[0][0] != shapes[2][0] or any(d % antialias for s in shapes for d in s[1:])):
        raise ValueError(f"the positions must be (i, j) pairs of one shape per axis, (B, M·k, K·k) with the same B on "
                         f"both axes and k = antialias = {antialias}; got shapes {shapes}")
    acc = np.float64 if dtype == torch.float64 else np.float32
    ix, jx, iy, jy = (np.ascontiguousarray(t.detach().cpu().numpy(), dtype=np.float64) for t in (*coords_x, *coords_y))
    k = antialias
    batch, (mx, kx), (my, ky) = ix.shape[0], (s // k for s in ix.shape[1:]), (s // k for s in iy.shape[1:])
    cols, rows = mx * kx, my * ky
    taps, width = k * k * TAPS_PER_AXIS[mode] ** 2, hogels[0] * directions[0]
    if batch * taps * max(rows, cols) >= 2**31:  # the tables' offsets are int32
        raise ValueError(f"the fused kernel's tables would hold {batch * taps * max(rows, cols)} taps per axis "
                         f"({batch} samples × {max(rows, cols)} lines × {taps} taps), more than its int32 offsets "
                         f"reach; use kernel='grid_sample', a smaller batch or a smaller antialias")
    # sized for the worst case; the counts say how much was written
    row_ptr, row_index, row_weight = (np.empty((batch, rows + 1), np.int32), np.empty(batch * rows * taps, np.int32),
                                      np.empty(batch * rows * taps, acc))
    seg_ptr, seg_start, seg_length = (np.empty(batch + 1, np.int32), np.empty(batch * width, np.int32),
                                      np.empty(batch * width, np.int32))
    col_index, col_weight = np.empty(batch * taps * cols, np.int32), np.empty(batch * taps * cols, acc)
    valid_x, valid_y = np.empty((batch, mx, kx), np.uint8), np.empty((batch, my, ky), np.uint8)
    counts = np.zeros(4, np.int64)
    ptr = lambda a: a.ctypes.data  # noqa: E731
    rules = _Rules(BAND_SLACK, CUBIC_A, (ctypes.c_int64 * 3)(*(TAPS_PER_AXIS[m] for m in _MODES)))
    call = _TablesCall(0, *map(ptr, (ix, jx, iy, jy)), batch, mx, kx, my, ky, k, hogels[0], directions[0],
                       hogels[1], directions[1], _MODES[mode], int(acc is np.float64), _GAP, rules,
                       *map(ptr, (row_ptr, row_index, row_weight, seg_ptr, seg_start, seg_length, col_index,
                                  col_weight, valid_x, valid_y, counts)))
    invoke(lib.lftorch_build_tables, call, "lftorch's table builder")
    row_taps, segments, most, longest = (int(c) for c in counts)
    used = batch * most * cols
    return FusedTables(batch, (hogels[1] * directions[1], width), (rows, cols), row_ptr, row_index[:row_taps], row_weight[:row_taps], seg_ptr, seg_start[:segments],
                       seg_length[:segments], longest, col_index[:used].reshape(batch, most, cols),
                       col_weight[:used].reshape(batch, most, cols), torch.from_numpy(valid_x.view(bool)),
                       torch.from_numpy(valid_y.view(bool)))


def _span(t: Tensor) -> tuple[int, int] | None:
    """The bytes ``[first, end)`` that ``t``'s elements lie in, or ``None`` when it has none."""
    if t.numel() == 0:
        return None
    if t.is_contiguous():
        return t.data_ptr(), t.data_ptr() + t.numel() * t.element_size()
    last = sum((n - 1) * abs(d) for n, d in zip(t.shape, t.stride()))
    return t.data_ptr(), t.data_ptr() + (last + 1) * t.element_size()


def run(lf: Tensor, tables: FusedTables, out: Tensor, *, stream: bool | None = None, fresh: bool = False) -> Tensor:
    """Sample ``lf (B, C, H, W)`` with ``tables`` into ``out (B, C, R, K)`` (same dtype and device, CPU); returns
    ``out``. Both must have dense rows (column stride 1); any other strides are fine. ``stream``: write ``out``
    past the caches (default: where it is larger than :data:`_STREAM_BYTES`). ``fresh``: ``out`` was just allocated
    (untouched memory: the kernel maps its pages on all threads at once, or asks for huge pages).

    Everything the C++ code will touch is checked first: shapes against the tables, dtypes, devices, dense rows, an
    ``out`` without self-overlap and not sharing memory with ``lf``.
    """
    lib = _library()
    if lib is None:
        raise RuntimeError("lftorch's fused kernel is unavailable; use the grid_sample path")
    if not isinstance(lf, Tensor) or not isinstance(out, Tensor) or not isinstance(tables, FusedTables):
        raise TypeError(f"run takes (Tensor, FusedTables, Tensor), got ({type(lf).__name__}, "
                        f"{type(tables).__name__}, {type(out).__name__})")
    if lf.dtype != out.dtype or lf.dtype not in DTYPES or lf.device.type != "cpu" or out.device.type != "cpu":
        raise ValueError(f"the fused kernel takes CPU tensors of one of {list(DTYPES)}, got {lf.dtype} on "
                         f"{lf.device} into {out.dtype} on {out.device}")
    acc = np.float64 if lf.dtype == torch.float64 else np.float32
    if tables.row_weight.dtype != acc:
        raise ValueError(f"these tables were built for {tables.row_weight.dtype} weights, not for a {lf.dtype} "
                         f"light field")
    if lf.ndim != 4 or tuple(lf.shape[2:]) != tables.source_shape:
        raise ValueError(f"the tables read a light field (B, C, {tables.source_shape[0]}, {tables.source_shape[1]}), "
                         f"got shape {tuple(lf.shape)}")
    if tables.batch not in (1, lf.shape[0]):
        raise ValueError(f"tables for a batch of {tables.batch} cannot sample a batch of {lf.shape[0]}")
    if tuple(out.shape) != (*lf.shape[:2], *tables.out_shape):
        raise ValueError(f"out must have shape {(*lf.shape[:2], *tables.out_shape)}, got {tuple(out.shape)}")
    if lf.stride(-1) != 1 or out.stride(-1) != 1:
        raise ValueError(f"the fused kernel needs dense rows (column stride 1), got strides {lf.stride()} and "
                         f"{out.stride()}")
    if has_internal_overlap(out):
        raise ValueError(f"out has elements that share memory (strides {out.stride()} for shape "
                         f"{tuple(out.shape)}, as an expanded view): the threads would race on them")
    return _launch(lf, tables, out, stream=stream, fresh=fresh)


def _launch(lf: Tensor, tables: FusedTables, out: Tensor, *, stream: bool | None = None, fresh: bool = False) -> Tensor:
    """:func:`run` without its checks of shapes, dtypes, strides and self-overlap, for a caller of this package that
    has made them (:func:`~lftorch.translate` on the plan it built for ``lf``, ``out`` checked against it):
    ``lf (B, C, H, W)`` and ``out (B, C, R, K)`` of :func:`run`'s kinds, both with dense rows. It still refuses an
    ``out`` that shares memory with ``lf``, which no shape check rules out; returns ``out``."""
    written, read = _span(out), _span(lf)
    if written and read and written[0] < read[1] and read[0] < written[1]:
        raise ValueError("out must not share memory with lf: the output is written while the input is still read")
    if out.numel() == 0:
        return out
    call = _FusedCall()  # its fields set one by one: a positional Structure(...) costs ~10 µs more
    call.dtype, call.fresh, call.threads = DTYPES[lf.dtype], int(fresh), torch.get_num_threads()
    call.stream = int(out.numel() * out.element_size() >= _STREAM_BYTES if stream is None else stream)
    call.src, call.out = lf.data_ptr(), out.data_ptr()
    # each tensor's shape and strides (two arrays one after the other, as in FusedCall), 8 int64 written at once (a
    # ctypes array set from a tuple costs ~2.5 µs, four of them a sixth of a kept call's Python)
    struct.pack_into("@8q", call, _FusedCall.src_shape.offset, *lf.shape, *lf.stride())
    struct.pack_into("@8q", call, _FusedCall.out_shape.offset, *out.shape, *out.stride())
    (call.row_ptr, call.row_index, call.row_weight, call.seg_ptr, call.seg_start, call.seg_length, call.col_index,
     call.col_weight) = tables.addresses
    call.buffer_length, call.taps, call.table_batch = tables.buffer_length, tables.taps, tables.batch
    status = invoke(_library().lftorch_fused_translate, call, "lftorch's fused kernel")
    if status != 0:
        raise ValueError(f"the fused kernel refused its arguments (status {status})")
    return out


@torch.library.custom_op("lftorch::fused_sample", mutates_args=())
def fused_sample(lf: Tensor, ix: Tensor, jx: Tensor, iy: Tensor, jy: Tensor, hogels: list[int],
                 directions: list[int], mode: str) -> Tensor:
    """:func:`build_tables` and :func:`run` as one operator, for ``torch.compile``: the tables' sizes depend on
    the positions' values, so they are built inside the op, where the graph does not see them."""
    tables = build_tables((ix, jx), (iy, jy), tuple(hogels), tuple(directions), mode, lf.dtype)
    out, untouched = new_output((lf.shape[0], lf.shape[1], iy.shape[1] * iy.shape[2], ix.shape[1] * ix.shape[2]),
                                lf.dtype)
    return run(lf if lf.stride(-1) == 1 else lf.contiguous(), tables, out, fresh=untouched)


@fused_sample.register_fake
def _(lf, ix, jx, iy, jy, hogels, directions, mode):
    return lf.new_empty(lf.shape[0], lf.shape[1], iy.shape[1] * iy.shape[2], ix.shape[1] * ix.shape[2])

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
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from .build import load
from .taps import TAPS_PER_AXIS

__all__ = ["FusedTables", "build_tables", "run", "available", "fused_sample", "DTYPES"]

# Element types the kernel reads and writes, by the code fused.cpp knows them by. float16/bfloat16 are
# accumulated in float32, as on the grid_sample path.
DTYPES = {torch.float32: 0, torch.float64: 1, torch.float16: 2, torch.bfloat16: 3}

# Needed source columns closer than this are read as one run: a few unused columns (at most a cache line
# of float32) cost less than starting another run.
_GAP = 16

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

    @property
    def taps(self) -> int:
        return self.col_index.shape[1]


@torch.compiler.assume_constant_result
def available() -> bool:
    """Whether the C++ kernel and its table builder are built (or can be); warns once where they cannot."""
    return _library() is not None and _tables_library() is not None


def _library():
    lib = load("fused")
    if lib is not None and not getattr(lib, "_lftorch_ready", False):
        p, i64, i32 = ctypes.c_void_p, ctypes.c_int64, ctypes.c_int
        lib.lftorch_fused_translate.argtypes = [i32, p, p, p, p, p, p, i64, p, p, p, p, p, p, i64, p, p, i64, i32, i32, i32]
        lib.lftorch_fused_translate.restype = i32
        lib._lftorch_ready = True
    return lib


def _tables_library():
    lib = load("tables")
    if lib is not None and not getattr(lib, "_lftorch_ready", False):
        p, i64, i32 = ctypes.c_void_p, ctypes.c_int64, ctypes.c_int
        lib.lftorch_build_tables.argtypes = [p, p, p, p, i64, i64, i64, i64, i64, i64, i64, i64, i64, i64, i32, i32, i64,
                                             p, p, p, p, p, p, p, p, p, p, p]
        lib.lftorch_build_tables.restype = None
        lib._lftorch_ready = True
    return lib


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
    ptr = lambda a: ctypes.c_void_p(a.ctypes.data)  # noqa: E731
    lib.lftorch_build_tables(ptr(ix), ptr(jx), ptr(iy), ptr(jy), batch, mx, kx, my, ky, k, hogels[0], directions[0],
                             hogels[1], directions[1], _MODES[mode], int(acc is np.float64), _GAP,
                             *map(ptr, (row_ptr, row_index, row_weight, seg_ptr, seg_start, seg_length, col_index,
                                        col_weight, valid_x, valid_y, counts)))
    row_taps, segments, most, longest = (int(c) for c in counts)
    used = batch * most * cols
    return FusedTables(batch, row_ptr, row_index[:row_taps], row_weight[:row_taps], seg_ptr, seg_start[:segments],
                       seg_length[:segments], longest, col_index[:used].reshape(batch, most, cols),
                       col_weight[:used].reshape(batch, most, cols), torch.from_numpy(valid_x.view(bool)),
                       torch.from_numpy(valid_y.view(bool)))


def run(lf: Tensor, tables: FusedTables, out: Tensor, *, stream: bool | None = None, fresh: bool = False) -> Tensor:
    """Sample ``lf (B, C, H, W)`` with ``tables`` into ``out (B, C, R, K)`` (same dtype and device, CPU); returns
    ``out``. Both must have dense rows (column stride 1); any other strides are fine. ``stream``: write ``out``
    past the caches (default: where it is larger than :data:`_STREAM_BYTES`). ``fresh``: ``out`` was just allocated
    (untouched memory: the kernel maps its pages on all threads at once, or asks for huge pages)."""
    lib = _library()
    if lib is None:
        raise RuntimeError("lftorch's fused kernel is unavailable; use the grid_sample path")
    if lf.dtype != out.dtype or lf.dtype not in DTYPES or lf.device.type != "cpu" or out.device.type != "cpu":
        raise ValueError(f"the fused kernel takes CPU tensors of one of {list(DTYPES)}, got {lf.dtype} on "
                         f"{lf.device} into {out.dtype} on {out.device}")
    if tables.batch not in (1, lf.shape[0]):
        raise ValueError(f"tables for a batch of {tables.batch} cannot sample a batch of {lf.shape[0]}")
    shape = lambda t: (ctypes.c_int64 * 4)(*t.shape)  # noqa: E731
    strides = lambda t: (ctypes.c_int64 * 4)(*t.stride())  # noqa: E731
    ptr = lambda t: ctypes.c_void_p(t.data_ptr() if isinstance(t, Tensor) else t.ctypes.data)  # noqa: E731
    status = lib.lftorch_fused_translate(
        DTYPES[lf.dtype], ptr(lf), shape(lf), strides(lf), ptr(out), shape(out), strides(out), tables.buffer_length,
        ptr(tables.row_ptr), ptr(tables.row_index), ptr(tables.row_weight), ptr(tables.seg_ptr),
        ptr(tables.seg_start), ptr(tables.seg_length), tables.taps, ptr(tables.col_index), ptr(tables.col_weight),
        tables.batch, int(out.numel() * out.element_size() >= _STREAM_BYTES if stream is None else stream), int(fresh),
        torch.get_num_threads())
    if status != 0:
        raise ValueError(f"the fused kernel refused its arguments (status {status}): rows must be dense, "
                         f"got strides {lf.stride()} and {out.stride()}")
    return out


@torch.library.custom_op("lftorch::fused_sample", mutates_args=())
def fused_sample(lf: Tensor, ix: Tensor, jx: Tensor, iy: Tensor, jy: Tensor, hogels: list[int],
                 directions: list[int], mode: str) -> Tensor:
    """:func:`build_tables` and :func:`run` as one operator, for ``torch.compile``: the tables' sizes depend on
    the positions' values, so they are built inside the op, where the graph does not see them."""
    tables = build_tables((ix, jx), (iy, jy), tuple(hogels), tuple(directions), mode, lf.dtype)
    out = lf.new_empty(lf.shape[0], lf.shape[1], iy.shape[1] * iy.shape[2], ix.shape[1] * ix.shape[2])
    return run(lf if lf.stride(-1) == 1 else lf.contiguous(), tables, out, fresh=True)


@fused_sample.register_fake
def _(lf, ix, jx, iy, jy, hogels, directions, mode):
    return lf.new_empty(lf.shape[0], lf.shape[1], iy.shape[1] * iy.shape[2], ix.shape[1] * ix.shape[2])

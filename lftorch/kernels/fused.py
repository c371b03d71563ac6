"""The fused kernel (``fused.cpp``): both separable passes in one sweep over the output rows, without gradients.

Per output row it sums the few source rows with a non-zero weight over the source columns the sample needs
into a buffer that stays in cache, then writes the row from that buffer with a small per-column table of
indices and weights. So it reads each needed source line about once, writes the output once and allocates
nothing larger than a row. :func:`build_tables` turns the sampling positions of both axes into those tables
(float64 positions, zero weights dropped); :func:`run` calls the kernel. The ``grid_sample`` path
(:mod:`lftorch.kernels.grid`) gives the same results to float32 rounding and is the differentiable one.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass

import torch
from torch import Tensor

from .build import load
from .taps import axis_taps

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
    """What the fused kernel needs for one call, built by :func:`build_tables` (all int32 indices).

    ``batch`` is the input's batch size, or 1 where every sample shares one Δz (and so one set of tables).
    """

    batch: int
    row_ptr: Tensor  # (batch, R+1): row taps of output row r are row_index/row_weight[row_ptr[r]:row_ptr[r+1]]
    row_index: Tensor  # source row of each row tap
    row_weight: Tensor
    seg_ptr: Tensor  # (batch+1,): the column runs of sample b are seg_*[seg_ptr[b]:seg_ptr[b+1]]
    seg_start: Tensor  # first source column of a run; a sample's runs lie one after another in the buffer
    seg_length: Tensor
    buffer_length: int  # the longest sample's runs: the buffer each thread keeps (plus a zero slot)
    col_index: Tensor  # (batch, T, K): buffer position of each column tap (the zero slot where unused)
    col_weight: Tensor  # (batch, T, K)
    valid_x: Tensor  # (batch, Mx, Kx) bool: which output columns have data
    valid_y: Tensor  # (batch, My, Ky)

    @property
    def taps(self) -> int:
        return self.col_index.shape[1]


@torch.compiler.assume_constant_result
def available() -> bool:
    """Whether the C++ kernel is built (or can be); warns once where it cannot."""
    return _library() is not None


def _library():
    lib = load("fused")
    if lib is not None and not getattr(lib, "_lftorch_ready", False):
        p, i64, i32 = ctypes.c_void_p, ctypes.c_int64, ctypes.c_int
        lib.lftorch_fused_translate.argtypes = [i32, p, p, p, p, p, p, i64, p, p, p, p, p, p, i64, p, p, i64, i32, i32]
        lib.lftorch_fused_translate.restype = i32
        lib._lftorch_ready = True
    return lib


def _row_taps(line: Tensor, weight: Tensor, dtype: torch.dtype) -> tuple[Tensor, Tensor, Tensor]:
    """Row taps ``(B, R, T)`` as compressed rows: ``row_ptr (B, R+1)`` into the non-zero taps, row-major."""
    used = weight != 0
    counts = used.sum(-1)
    ends = counts.flatten().cumsum(0).view_as(counts)
    return torch.cat([ends[:, :1] - counts[:, :1], ends], 1).int(), line[used].int(), weight[used].to(dtype)


def _column_taps(line: Tensor, weight: Tensor, width: int, dtype: torch.dtype):
    """Column taps ``(B, K, T)`` -> the runs of needed source columns and the taps as buffer positions.

    Returns ``seg_ptr, seg_start, seg_length, buffer_length, col_index (B, T', K), col_weight (B, T', K)``, with
    ``T'`` the most non-zero taps of any column (unused taps padded with weight 0 on the zero slot).
    """
    batch = line.shape[0]
    used = weight != 0
    taps = max(1, int(used.sum(-1).max())) if used.numel() else 1
    first = torch.argsort((~used).to(torch.int8), dim=-1, stable=True)[..., :taps]  # non-zero taps first
    line, weight, used = (t.gather(-1, first) for t in (line, weight, used))
    key = line + torch.arange(batch, device=line.device).view(-1, 1, 1) * width  # sample-major column keys
    needed = torch.unique(key[used])  # sorted
    starts = torch.ones_like(needed, dtype=torch.bool)
    starts[1:] = (needed[1:] - needed[:-1] > _GAP) | (needed[1:] // width != needed[:-1] // width)
    first_of_run = starts.nonzero().squeeze(1)
    last_of_run = torch.cat([first_of_run[1:] - 1, first_of_run.new_full((min(1, needed.numel()),), needed.numel() - 1)])
    seg_first = needed[first_of_run]
    seg_length = needed[last_of_run] - seg_first + 1
    seg_sample = seg_first // width
    seg_ptr = torch.zeros(batch + 1, dtype=torch.int64, device=line.device)
    seg_ptr[1:] = torch.bincount(seg_sample, minlength=batch).cumsum(0)
    through = seg_length.cumsum(0)  # buffer end of each run, counted over all samples
    sample_base = torch.cat([through.new_zeros(1), through])[seg_ptr[:-1]]  # buffer start of each sample
    sample_length = torch.cat([through.new_zeros(1), through])[seg_ptr[1:]] - sample_base
    seg_offset = through - seg_length - sample_base[seg_sample]
    run = (torch.searchsorted(seg_first, key, right=True) - 1).clamp(min=0)
    position = seg_offset[run] + key - seg_first[run] if needed.numel() else key * 0
    position = torch.where(used, position, sample_length.view(-1, 1, 1))  # unused taps read the zero slot
    buffer_length = int(sample_length.max()) if batch else 0
    return (seg_ptr.int(), (seg_first % width).int(), seg_length.int(), buffer_length,
            position.transpose(1, 2).int().contiguous(), weight.transpose(1, 2).to(dtype).contiguous())


def build_tables(coords_x: tuple[Tensor, Tensor], coords_y: tuple[Tensor, Tensor], hogels: tuple[int, int],
                 directions: tuple[int, int], mode: str, dtype: torch.dtype) -> FusedTables:
    """The fused kernel's tables for sampling a source of ``hogels``/``directions`` at the given positions.

    Args:
        coords_x, coords_y: source ``(i, j)`` indices of each axis, float64 ``(B, M, K)`` (:func:`source_coordinates`).
        hogels, directions: the source frame's ``(x, y)`` counts.
        mode: ``"nearest"``, ``"bilinear"`` or ``"bicubic"``.
        dtype: the light field's dtype (weights are float64 for float64, float32 otherwise).
    """
    acc = torch.float64 if dtype == torch.float64 else torch.float32
    line_x, weight_x, valid_x = axis_taps(*coords_x, hogels[0], directions[0], mode)
    line_y, weight_y, valid_y = axis_taps(*coords_y, hogels[1], directions[1], mode)
    row_ptr, row_index, row_weight = _row_taps(line_y, weight_y, acc)
    columns = _column_taps(line_x, weight_x, hogels[0] * directions[0], acc)
    return FusedTables(line_x.shape[0], row_ptr, row_index, row_weight, *columns, valid_x, valid_y)


def run(lf: Tensor, tables: FusedTables, out: Tensor, *, stream: bool | None = None) -> Tensor:
    """Sample ``lf (B, C, H, W)`` with ``tables`` into ``out (B, C, R, K)`` (same dtype and device, CPU); returns
    ``out``. Both must have dense rows (column stride 1); any other strides are fine. ``stream``: write ``out``
    past the caches (default: where it is larger than :data:`_STREAM_BYTES`)."""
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
    ptr = lambda t: ctypes.c_void_p(t.data_ptr())  # noqa: E731
    status = lib.lftorch_fused_translate(
        DTYPES[lf.dtype], ptr(lf), shape(lf), strides(lf), ptr(out), shape(out), strides(out), tables.buffer_length,
        ptr(tables.row_ptr), ptr(tables.row_index), ptr(tables.row_weight), ptr(tables.seg_ptr),
        ptr(tables.seg_start), ptr(tables.seg_length), tables.taps, ptr(tables.col_index), ptr(tables.col_weight),
        tables.batch, int(out.numel() * out.element_size() >= _STREAM_BYTES if stream is None else stream),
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
    return run(lf if lf.stride(-1) == 1 else lf.contiguous(), tables, out)


@fused_sample.register_fake
def _(lf, ix, jx, iy, jy, hogels, directions, mode):
    return lf.new_empty(lf.shape[0], lf.shape[1], iy.shape[1] * iy.shape[2], ix.shape[1] * ix.shape[2])

"""``lftorch bench``: the speed/accuracy trade, measured side by side with peers in one run.

Each row is one implementation × mode × dtype on one workload, timed (the best of several calls), scored against the
analytic ground truth rendered at the destination (PSNR, MSE over the rays with data) and its peak memory
above the process's resting size (Linux ``VmHWM``, reset before each row), and set against the workload's
**floor**: what a translation must move — every source line with a non-zero tap read once over the columns it
is needed in, the output written once. It is the larger of two measures taken in the same run: those bytes at
this machine's read and write bandwidth (:func:`bandwidth`: 256 MB, a sum and a fill), and the **read probe**
(:func:`read_probe`: reading exactly those source values once, or the needed rows whole if that is faster, timed)
plus the output at the write bandwidth. The probe is the one that binds where the needed columns lie in many short
runs: the hardware fetches whole cache lines and its prefetchers run ahead into the gaps, so reading the 28 % of
each row's columns Table 5.1 needs, in 132 runs per row, costs about 85 % of reading the whole rows.
``x floor`` is a row's time over it (:func:`memory_floor`), and the summary gives each ratio against the bytes at
bandwidth too; a workload whose data stay in the caches can beat either. The write bandwidth is into touched
memory; what writing fresh memory costs (the page faults a drop-in call's new output takes) is measured beside it
(:func:`fresh_write_bandwidth`) and shown, not counted. Every row times a call repeated in a loop: ``translate``
reuses the plan it kept from the call before (:data:`lftorch.translation.PLANS`); the summary's ``planned`` column
times the same call with the plan built afresh.
Rows:

- lftorch: nearest / bilinear / bicubic in float32, float16, bfloat16 and float64 (the default kernel: the
  fused one where it is built); bilinear float32 on 1 thread; bilinear with ``out=`` and a kept
  :class:`~lftorch.FrameTranslation` (its plan reused, no fresh output); bilinear on the ``grid_sample``
  kernel, and on its straightforward path (``optimize=False``); bilinear with ``antialias=2``;
- onnxruntime running the exported operator (bilinear, float32, same threads as torch);
- ``scipy.ndimage.map_coordinates`` orders 0, 1, 3 on the 4D array with the same geometry;
- the seed paper's forward mapping (§4.3): each source pixel's colour written to its nearest destination
  pixel, in plain numpy;
- for scale: one copy of the input and one of the output into fresh memory (timed, not scored);
- on the training batch, :class:`~lftorch.augment.RandomFrameTranslation` (replaying the workload's Δz) and
  kornia's ``RandomAffine`` on the same pixels (timed, not scored), for the augmentation's relative cost.
- the augmentation row (:mod:`lftorch.bench_augment`, ``augment.csv``): samples/s of the batched augmentation
  pipeline against plain numpy doing the same ops, with and without refocus, on HCI antinous patches.

Peak memory is what the process's resident size rose to above its size before the row; memory freed by an
earlier row and reused shows as little or nothing, so it is a lower bound (see the README for a measurement
of the full Table 5.1 case in a fresh process).

Workloads: the seed's Table 5.1 change of frame (full and half scale; half only with ``--quick``), a training
batch (8 light fields, the same frame in and out, a small Δz per sample) and a larger batch (8×1152², one Δz).
"""

from __future__ import annotations

import csv
import ctypes
import math
import os
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from . import metrics
from .demo import seed_frames
from .frame import Frame
from .scene import demo_scene, render
from .kernels.entry import library
from .kernels.taps import axis_taps
from .translation import PLANS, FrameTranslation, source_coordinates, translate

__all__ = ["run_bench", "Row", "Workload", "workloads", "map_coordinates_translate", "forward_map_translate",
           "Floor", "memory_floor", "bandwidth", "fresh_write_bandwidth", "fresh_process_peak", "kernel_against_floor",
           "separable_taps", "separable_gather", "kernel_against_compiled_gather"]


@dataclass
class Row:
    impl: str
    mode: str
    dtype: str
    workload: str
    ms: float
    psnr_db: float
    mse: float
    peak_mb: float
    threads: int = 0
    floor_ms: float = math.nan
    x_floor: float = math.nan  # ms / floor_ms
    pareto: bool = False


@dataclass
class Workload:
    name: str
    src: Frame
    dst: Frame
    lf: torch.Tensor  # (B, C, H, W) float32
    dz: torch.Tensor  # (B,) float64
    truth: torch.Tensor  # (B, C, H', W')
    mask: torch.Tensor  # (B, 1, H', W')


def workloads(quick: bool) -> list[Workload]:
    scene = demo_scene()
    works = []
    for scale in (0.5,) if quick else (1.0, 0.5):
        src, dst = seed_frames(scale)
        lf = render(scene, src)[None]
        dz = torch.tensor([dst.z - src.z], dtype=torch.float64)
        works.append(Workload(f"table5.1@{scale:g}", src, dst, lf, dz, render(scene, dst)[None],
                              translate(lf[:, :1], src, dst, return_mask=True)[1]))
    batches = [("training-batch", Frame(hogels=64, directions=9, fov_deg=30, size=4.0, name="training"),
                torch.linspace(-0.3, 0.3, 8, dtype=torch.float64))]
    if not quick:  # the same frame at twice the hogels, a narrower fan, one Δz for the batch
        batches.append(("batch-8x1152", Frame(hogels=128, directions=9, fov_deg=20, size=8.0, name="batch-1152"),
                        torch.full((8,), 0.4, dtype=torch.float64)))
    for name, frame, dzs in batches:
        batch = render(scene, frame)[None].expand(8, -1, -1, -1).contiguous()
        truths = {float(d): render(scene, frame.replace(z=float(d))) for d in dzs.unique()}
        truth = torch.stack([truths[float(d)] for d in dzs])
        mask = translate(batch[:, :1], frame, frame, dz=dzs, return_mask=True)[1]
        works.append(Workload(name, frame, frame, batch, dzs, truth, mask))
    return works


# ------------------------------------------------------------------------------------------------ peers


def map_coordinates_translate(lf: np.ndarray, src: Frame, dst: Frame, dz: float, order: int) -> np.ndarray:
    """``lf (C, H, W)`` translated with ``scipy.ndimage.map_coordinates`` on the 4D ``(Ny, Ay, Nx, Ax)`` array,
    the same geometry (source positions from :func:`source_coordinates`, edge band clamped, 0 outside)."""
    from scipy import ndimage

    (nx, ny), (ax, ay) = src.hogels, src.directions
    d = torch.tensor([dz], dtype=torch.float64)
    (ix, jx), (iy, jy) = (tuple(c[0].numpy() for c in source_coordinates(src, dst, axis, d)) for axis in (0, 1))
    inside = lambda i, j, n, a: (i >= -0.5) & (i <= n - 0.5) & (j >= -0.5) & (j <= a - 0.5)  # noqa: E731
    valid = inside(iy, jy, ny, ay)[:, :, None, None] & inside(ix, jx, nx, ax)[None, None]
    shape = valid.shape
    coords = np.stack([np.broadcast_to(np.clip(iy, 0, ny - 1)[:, :, None, None], shape),
                       np.broadcast_to(np.clip(jy, 0, ay - 1)[:, :, None, None], shape),
                       np.broadcast_to(np.clip(ix, 0, nx - 1)[None, None], shape),
                       np.broadcast_to(np.clip(jx, 0, ax - 1)[None, None], shape)]).astype(np.float32)
    out = [np.where(valid, ndimage.map_coordinates(plane.reshape(ny, ay, nx, ax), coords, order=order,
                                                   mode="nearest"), 0) for plane in lf]
    return np.stack(out).reshape(lf.shape[0], shape[0] * shape[1], shape[2] * shape[3])


def forward_map_translate(lf: np.ndarray, src: Frame, dst: Frame, dz: float) -> np.ndarray:
    """The seed's forward mapping: every source pixel's colour written to the destination pixel nearest to
    its ray (last write wins; destination pixels no ray lands on stay 0)."""
    targets = []
    for axis in (0, 1):
        m = src.affine(axis).numpy()
        n, a = src.hogels[axis], src.directions[axis]
        i, j = np.repeat(np.arange(n), a), np.tile(np.arange(a), n)
        x, t = m[0, 0] * i + m[0, 1] * j + m[0, 2], m[1, 0] * i + m[1, 1] * j + m[1, 2]
        inv = dst.replace(z=src.z + dz).inverse_affine(axis).numpy()
        xd = x + dz * t  # where the ray crosses the destination plane
        ti = np.rint(inv[0, 0] * xd + inv[0, 1] * t + inv[0, 2]).astype(np.int64)
        tj = np.rint(inv[1, 0] * xd + inv[1, 1] * t + inv[1, 2]).astype(np.int64)
        ok = (ti >= 0) & (ti < dst.hogels[axis]) & (tj >= 0) & (tj < dst.directions[axis])
        targets.append((np.nonzero(ok)[0], (ti * dst.directions[axis] + tj)[ok]))
    (cols, col_to), (rows, row_to) = targets
    out = np.zeros((lf.shape[0], *dst.image_shape), dtype=lf.dtype)
    out[:, row_to[:, None], col_to[None, :]] = lf[:, rows[:, None], cols[None, :]]
    return out


def separable_taps(work: Workload, mode: str) -> tuple[torch.Tensor, ...]:
    """The taps of ``work``'s translation per axis, from :func:`~lftorch.kernels.taps.axis_taps` (the rules every
    kernel takes): ``(rows, row_weights, cols, col_weights)``, each ``(B', L, T)`` (``B'`` 1 where one Δz serves
    the batch), indices int64 and weights float32."""
    dz = work.dz[:1] if bool((work.dz == work.dz[0]).all()) else work.dz
    taps = []
    for axis in (1, 0):
        i, j = source_coordinates(work.src, work.dst, axis, dz)
        line, weight, _ = axis_taps(i.numpy(), j.numpy(), work.src.hogels[axis], work.src.directions[axis], mode)
        taps += [torch.from_numpy(line), torch.from_numpy(weight).float()]
    return tuple(taps)


def separable_gather(lf: torch.Tensor, rows: torch.Tensor, row_weights: torch.Tensor, cols: torch.Tensor,
                     col_weights: torch.Tensor) -> torch.Tensor:
    """A pure-torch peer of the fused kernel over the same taps (:func:`separable_taps`): gather the rows' taps and
    sum them by weight, then the columns'. ``lf (B, C, H, W)`` -> ``(B, C, R, K)``. The bench runs it under
    ``torch.compile``, which fuses each gather with its weighted sum."""
    b, c, h, w = lf.shape
    (tb, r, t), (_, k, u) = rows.shape, cols.shape
    # one weighted gather per tap, summed: compiled, each pass is one loop with indirect loads, nothing materialised
    if tb == 1:
        y = sum(lf.index_select(2, rows[0, :, s]) * row_weights[0, :, s].view(r, 1) for s in range(t))
        return sum(y.index_select(3, cols[0, :, s]) * col_weights[0, :, s] for s in range(u))
    y = sum(lf.gather(2, rows[:, None, :, s, None].expand(b, c, r, w)) * row_weights[:, None, :, s, None]
            for s in range(t))
    return sum(y.gather(3, cols[:, None, None, :, s].expand(b, c, r, k)) * col_weights[:, None, None, :, s]
               for s in range(u))


def kernel_against_compiled_gather(works: list[Workload], rounds: int = 5, echo=print) -> list[dict]:
    """Every mode, float32, on each workload: the fused kernel drop-in and with ``out=`` and a kept module, against
    :func:`separable_gather` compiled by ``torch.compile`` over the same taps (tables built beforehand, as the kept
    module's), in interleaved rounds (the best of each); and their agreement."""
    threads = torch.get_num_threads()
    summary = []
    echo(f"\nthe fused kernel ({_path_label()}) against a compiled pure-torch separable gather over the same taps, "
         f"float32, best of {rounds} interleaved rounds, {threads} threads:")
    echo(f"  {'workload':<16} {'mode':<9} {'drop-in':>9} {'out=+kept':>10} {'compiled':>9} {'compiled/kept':>14} "
         f"{'max |Δ|':>8}")
    for w in works:
        for mode in ("nearest", "bilinear", "bicubic"):
            taps = separable_taps(w, mode)
            # a fresh compiler state for each graph: past dynamo's recompile limit (8) the call would silently run
            # eagerly, as it did in earlier benches for the last workloads (training batch bicubic, 8×1152²)
            torch._dynamo.reset()
            gather = torch.compile(separable_gather, dynamic=False)
            kept, buffer = FrameTranslation(w.src, w.dst, mode=mode), torch.empty(*w.lf.shape[:2], *w.dst.image_shape)
            with torch.no_grad():
                gap = float((gather(w.lf, *taps) - translate(w.lf, w.src, w.dst, mode=mode, dz=w.dz)).abs().max())
                runs = {"drop-in": lambda: translate(w.lf, w.src, w.dst, mode=mode, dz=w.dz),
                        "kept": lambda: kept(w.lf, w.dz, buffer), "compiled": lambda: gather(w.lf, *taps)}
                best = {label: math.inf for label in runs}
                for _ in range(rounds):
                    for label, run in runs.items():
                        best[label] = min(best[label], *(_timed(run) * 1e3 for _ in range(2)))
            summary.append(dict(workload=w.name, mode=mode, drop_in_ms=best["drop-in"], kept_ms=best["kept"],
                                compiled_gather_ms=best["compiled"], gap=gap, path=_path_label()))
            echo(f"  {w.name:<16} {mode:<9} {best['drop-in']:9.2f} {best['kept']:10.2f} {best['compiled']:9.2f} "
                 f"{best['compiled'] / best['kept']:13.2f}× {gap:8.1e}")
    return summary


def _load() -> str:
    """The 1-minute load average over the CPU count: how busy the machine was (figures are ratios in one run)."""
    try:
        return f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs"
    except OSError:
        return "unknown"


def _path_label() -> str:
    """Which fused kernel ran, for every figure: its vector path and this CPU's model name."""
    from .kernels import fused

    model = "unknown CPU"
    try:
        with open("/proc/cpuinfo") as fh:
            model = next((line.partition(":")[2].strip() for line in fh if line.startswith("model name")), model)
    except OSError:
        pass
    return f"{fused.vector_path() or 'no fused kernel: grid_sample'} path on {model}"


# ------------------------------------------------------------------------------------------------ the floor


@dataclass
class Floor:
    """What a workload must move and how fast this machine moves it: the larger of the needed cache lines at the
    streaming bandwidth (:func:`bandwidth`) and the read probe's time (:func:`read_probe`), plus the output at the
    write bandwidth into touched memory."""

    read_bytes: int  # source values on a line with a non-zero tap, over the columns they are needed in, once
    write_bytes: int  # the output, once
    read_gbs: float
    write_gbs: float
    probe_ms: float = 0.0  # reading exactly those values once, timed (0: not measured)
    line_bytes: int = 0  # the 64-byte cache lines holding those values (what the hardware fetches), in bytes

    @property
    def stream_ms(self) -> float:
        """The needed cache lines at the streaming read bandwidth, plus the output at the write bandwidth: as if
        every unneeded line in between were free to skip."""
        return (max(self.line_bytes, self.read_bytes) / self.read_gbs + self.write_bytes / self.write_gbs) / 1e6

    @property
    def ms(self) -> float:
        return max(self.stream_ms, self.probe_ms + self.write_bytes / self.write_gbs / 1e6)


def bandwidth(megabytes: int = 256, rounds: int = 12) -> tuple[float, float]:
    """This machine's memory bandwidth now, GB/s ``(read, write)``: a sum over a buffer far larger than the
    caches, and a fill of one (already mapped), with torch's threads; the best of ``rounds`` interleaved rounds,
    the least disturbed on a shared machine."""
    buf = torch.empty(megabytes * 2**20 // 4)
    buf.fill_(0.0)
    read = write = math.inf
    for _ in range(rounds):
        read, write = min(read, _timed(buf.sum)), min(write, _timed(lambda: buf.fill_(1.0)))
    return buf.nbytes / read / 1e9, buf.nbytes / write / 1e9


def fresh_write_bandwidth(megabytes: int = 256, rounds: int = 3) -> tuple[float, float]:
    """GB/s filling memory just allocated, ``(torch.empty, lftorch's output allocation)``: what a drop-in call's
    fresh output costs beyond the floor's write (into touched memory), for information, not part of the floor. The
    first is mapped page by page as it is written (4 KiB faults, each zeroed); the second is
    :func:`~lftorch.kernels.output.new_output`'s, in transparent huge pages where the system allows. With torch's
    threads; the best of ``rounds`` interleaved rounds."""
    from .kernels.output import new_output

    shape = (megabytes * 2**20 // 4,)
    plain = ours = math.inf
    for _ in range(rounds):
        plain = min(plain, _timed(lambda: torch.empty(shape).fill_(1.0)))
        ours = min(ours, _timed(lambda: new_output(shape, torch.float32)[0].fill_(1.0)))
    return shape[0] * 4 / plain / 1e9, shape[0] * 4 / ours / 1e9


def _needed(coords: tuple[torch.Tensor, torch.Tensor], hogels: int, directions: int) -> list[np.ndarray]:
    """Per sample, the source lines (rows or columns, sorted) that bilinear interpolation gives a non-zero weight."""
    line, weight, _ = axis_taps(*(c.numpy() for c in coords), hogels, directions, "bilinear")
    return [np.unique(line[b][weight[b] != 0]) for b in range(line.shape[0])]


def _needed_lines(work: Workload) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """``(columns, rows)``: per sample, the source columns and rows the workload's bilinear translation reads."""
    return tuple(_needed(source_coordinates(work.src, work.dst, axis, work.dz), work.src.hogels[axis],
                         work.src.directions[axis]) for axis in (0, 1))


CACHE_LINE = 64


def _line_bytes(work: Workload, cols: list[np.ndarray], rows: list[np.ndarray]) -> int:
    """The bytes of the cache lines holding each needed value of ``work.lf`` (per sample its needed rows × the
    64-byte lines their needed columns touch at the rows' actual addresses), each line once."""
    lf, item, total = work.lf, work.lf.element_size(), 0
    for b, (r, c) in enumerate(zip(rows, cols)):
        if not (r.size and c.size):
            continue
        for channel in range(lf.shape[1]):
            starts = lf.data_ptr() + (b * lf.stride(0) + channel * lf.stride(1) + r.astype(np.int64) * lf.stride(2)) * item
            offsets, counts = np.unique(starts % CACHE_LINE, return_counts=True)
            total += sum(int(n) * np.unique((o + c.astype(np.int64) * item) // CACHE_LINE).size
                         for o, n in zip(offsets, counts))
    return total * CACHE_LINE


def memory_floor(work: Workload, rates: tuple[float, float], probe_ms: float = 0.0) -> Floor:
    """The workload's floor: its needed cache lines read at ``rates`` (GB/s read, write; :func:`bandwidth`) and its
    output written, or, where longer, ``probe_ms`` (:func:`read_probe`) and the output written at the write rate."""
    cols, rows = _needed_lines(work)
    item = work.lf.element_size()
    read = sum(r.size * c.size for r, c in zip(rows, cols)) * work.lf.shape[1] * item
    return Floor(read, work.lf.shape[0] * work.lf.shape[1] * math.prod(work.dst.image_shape) * item, *rates, probe_ms,
                 _line_bytes(work, cols, rows))


def read_probe(work: Workload, whole_rows: bool = False) -> Callable[[], float] | None:
    """A call that reads, once each, exactly the source values the workload's bilinear translation needs (each
    needed row over its runs of needed columns, on torch's threads; ``lftorch/kernels/probe.cpp``), or ``None``
    where the C++ probe cannot be built. ``whole_rows``: read the needed rows whole instead — more bytes, in one
    run per row, which can be faster; the floor takes the faster of the two."""
    lib = _probe_library()
    if lib is None or work.lf.dtype != torch.float32 or work.lf.stride(-1) != 1:
        return None
    cols, rows = _needed_lines(work)
    if whole_rows:
        cols = [np.arange(work.lf.shape[-1]) if c.size else c for c in cols]
    starts, lengths = [], []
    for c in cols:  # runs of consecutive needed columns
        breaks = np.flatnonzero(np.diff(c) != 1) + 1
        starts.append(c[np.r_[0, breaks]] if c.size else c)
        lengths.append(np.diff(np.r_[0, breaks, c.size]) if c.size else c)
    row_ptr = np.r_[0, np.cumsum([r.size for r in rows])].astype(np.int64)
    seg_ptr = np.r_[0, np.cumsum([s.size for s in starts])].astype(np.int64)
    arrays = [np.concatenate(rows).astype(np.int32), np.concatenate(starts).astype(np.int32),
              np.concatenate(lengths).astype(np.int32), row_ptr, seg_ptr]
    strides = (ctypes.c_int64 * 4)(*work.lf.stride())
    p = ctypes.c_void_p
    lf = work.lf

    def run() -> float:  # the arrays live as long as this closure
        rows_, starts_, lengths_, rp, sp = (p(a.ctypes.data) for a in arrays)
        return lib.lftorch_read_runs(p(lf.data_ptr()), strides, lf.shape[0], lf.shape[1], rp, rows_, sp, starts_,
                                     lengths_, torch.get_num_threads())

    return run


# the floor's read probe (probe.cpp): the needed runs read once, timed in C++
_probe_library = library("probe", {"lftorch_read_runs": (
    [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int64, ctypes.c_int64, *[ctypes.c_void_p] * 5, ctypes.c_int],
    ctypes.c_double)})


def _probes(work: Workload) -> list[Callable[[], float]]:
    """The read probes of ``work`` that can run: over the needed runs, and over the needed rows whole."""
    return [p for p in (read_probe(work), read_probe(work, whole_rows=True)) if p is not None]


def fresh_process_peak(scale: float = 1.0, mode: str = "bilinear") -> dict:
    """Peak memory of translating Table 5.1 (RGB, ``scale`` as :func:`~lftorch.demo.seed_frames`) in a fresh
    Python process: the rise of its peak resident size (``VmHWM``) over its size before the input was made, next
    to the input's and the output's bytes. Returns ``{"peak_mb", "input_mb", "output_mb", "ratio"}``."""
    import json
    import subprocess
    import sys

    code = f"""
import json, torch
from lftorch import translate
from lftorch.bench import _status_mb
from lftorch.demo import seed_frames
src, dst = seed_frames({scale!r})
tiny_src, tiny_dst = seed_frames(0.05)  # load the kernel and torch's lazy parts before the count starts
translate(torch.rand(1, 3, *tiny_src.image_shape), tiny_src, tiny_dst, mode={mode!r})
start = _status_mb("VmRSS")
lf = torch.rand(1, 3, *src.image_shape)
out = translate(lf, src, dst, mode={mode!r})
print(json.dumps({{"peak_mb": _status_mb("VmHWM") - start, "input_mb": lf.nbytes / 2**20,
                  "output_mb": out.nbytes / 2**20}}))
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    result["ratio"] = result["peak_mb"] / (result["input_mb"] + result["output_mb"])
    return result


def _timed(run: Callable[[], object]) -> float:
    start = time.perf_counter()
    run()
    return time.perf_counter() - start


# ------------------------------------------------------------------------------------------------ measuring


def _status_mb(key: str) -> float:
    """A memory figure of this process from ``/proc/self/status`` (``VmRSS`` now, ``VmHWM`` the peak), MB."""
    with open("/proc/self/status") as fh:
        return next(int(line.split()[1]) for line in fh if line.startswith(key)) / 1024


def _measure(run: Callable[[], torch.Tensor], repeats: int) -> tuple[torch.Tensor, float, float]:
    """``(output, best ms, peak MB above the resting size)`` of ``run``: the best of ``repeats`` calls, or of more
    (up to 15) while they take under a second in all — the least disturbed call on a shared machine."""
    times, out = [], None
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")  # reset VmHWM to the current size
        resting = _status_mb("VmRSS")
    except OSError:
        resting = math.nan
    while len(times) < repeats or (sum(times) < 1e3 and len(times) < 15):
        del out
        start = time.perf_counter()
        out = run()
        times.append((time.perf_counter() - start) * 1e3)
    peak = _status_mb("VmHWM") - resting if math.isfinite(resting) else math.nan
    return out, min(times), peak


def _cases(work: Workload, quick: bool):
    """``(impl, mode, dtype, run, repeats[, threads])`` for one workload; a mode of ``"-"`` marks a row timed, not
    scored; without ``threads`` a row runs on torch's thread count."""
    repeats = 3 if quick else 2
    # what a copy of the input and one of the output into fresh memory cost, for scale
    yield ("copy of the input", "-", "float32", lambda: work.lf.clone(), repeats)
    out_shape = (*work.lf.shape[:2], *work.dst.image_shape)
    yield ("copy of the output", "-", "float32", lambda: torch.empty(out_shape).copy_(work.truth), repeats)
    if work.src == work.dst:  # a training batch: the augmentation, and kornia's RandomAffine on as many pixels
        import kornia.augmentation as K

        from .augment import RandomFrameTranslation

        aug = RandomFrameTranslation(work.src, p=1.0)
        params = aug.forward_parameters(work.lf.shape)
        params["dz"] = work.dz.float()  # replay this workload's Δz, so that the row can be scored
        yield ("augment RandomFrameTranslation", "bilinear", "float32", lambda: aug(work.lf, params=params), repeats)
        affine = K.RandomAffine(degrees=10.0, translate=(0.1, 0.1), scale=(0.9, 1.1), p=1.0)
        yield ("kornia RandomAffine (same pixels)", "-", "float32", lambda: affine(work.lf), repeats)
    for mode in ("nearest", "bilinear", "bicubic"):
        for dtype in (torch.float32, torch.float16, torch.bfloat16, torch.float64):
            lf = work.lf.to(dtype)
            yield ("lftorch", mode, str(dtype).replace("torch.", ""),
                   lambda lf=lf, mode=mode: translate(lf, work.src, work.dst, mode=mode, dz=work.dz), repeats)
    drop_in = lambda: translate(work.lf, work.src, work.dst, dz=work.dz)  # noqa: E731
    yield ("lftorch", "bilinear", "float32", drop_in, repeats, 1)
    kept, buffer = FrameTranslation(work.src, work.dst), torch.empty(out_shape)
    yield ("lftorch out= + kept FrameTranslation", "bilinear", "float32", lambda: kept(work.lf, work.dz, buffer),
           repeats)
    yield ("lftorch kernel=grid_sample", "bilinear", "float32",
           lambda: translate(work.lf, work.src, work.dst, dz=work.dz, kernel="grid_sample"), repeats)
    yield ("lftorch grid_sample optimize=False", "bilinear", "float32",
           lambda: translate(work.lf, work.src, work.dst, dz=work.dz, optimize=False, kernel="grid_sample"), repeats)
    yield ("lftorch antialias=2", "bilinear", "float32",
           lambda: translate(work.lf, work.src, work.dst, dz=work.dz, antialias=2), repeats)
    yield ("onnxruntime", "bilinear", "float32", _onnx_runner(work), repeats)
    numpy_lf = work.lf.numpy()
    per_sample = lambda f: (lambda: torch.from_numpy(np.stack(  # noqa: E731
        [f(numpy_lf[b], float(work.dz[b])) for b in range(numpy_lf.shape[0])])))
    for order, name in ((0, "nearest"), (1, "bilinear"), (3, "spline3")):
        yield ("scipy map_coordinates", name, "float32",
               per_sample(lambda x, d, order=order: map_coordinates_translate(x, work.src, work.dst, d, order)), 1)
    yield ("seed forward mapping (numpy)", "nearest", "float32",
           per_sample(lambda x, d: forward_map_translate(x, work.src, work.dst, d)), 1)


def _onnx_runner(work: Workload) -> Callable[[], torch.Tensor]:
    import onnxruntime as ort

    from .export import export_onnx

    path = os.path.join(tempfile.mkdtemp(prefix="lftorch-bench-"), "model.onnx")
    # dz_range: the GridSample graph over the rows this workload's Δz read (the fastest in onnxruntime)
    export_onnx(work.src, work.dst.replace(z=work.src.z + float(work.dz[0])), path, channels=work.lf.shape[1],
                dz_range=(float(work.dz.min()), float(work.dz.max())))
    options = ort.SessionOptions()
    options.intra_op_num_threads = torch.get_num_threads()
    session = ort.InferenceSession(path, options, providers=["CPUExecutionProvider"])
    feed = {"lf": work.lf.numpy(), "dz": work.dz.float().numpy()}
    return lambda: torch.from_numpy(session.run(["out"], feed)[0])


def _mark_pareto(rows: list[Row]) -> None:
    """A row is on the front of its workload if no other row is both at least as fast and as accurate
    (PSNR compared to 0.01 dB: float64's last digits do not make a slower row a better one)."""
    score = {id(r): round(r.psnr_db, 2) for r in rows}
    for row in rows:
        row.pareto = math.isfinite(row.psnr_db) and not any(
            o is not row and o.workload == row.workload and o.ms <= row.ms and score[id(o)] >= score[id(row)]
            and (o.ms < row.ms or score[id(o)] > score[id(row)]) for o in rows)


def output_names(quick: bool) -> list[str]:
    """The files :func:`run_bench` writes into its folder (``compiled_gather.csv`` only in the full run)."""
    return ["tradeoff.csv", "tradeoff.png", "floor.csv", "augment.csv"] + ([] if quick else ["compiled_gather.csv"])


def run_bench(out_dir: str | os.PathLike = "bench-out", *, quick: bool = False, progress: bool = True,
              echo=print) -> list[Row]:
    """Run every row, write ``tradeoff.csv``, ``tradeoff.png``, ``floor.csv`` (:func:`kernel_against_floor`'s
    summary), ``augment.csv`` and (not ``quick``) ``compiled_gather.csv`` in ``out_dir``, return the rows."""
    out_dir = Path(out_dir)
    rows: list[Row] = []
    # before this process holds the workloads: the full Table 5.1 in a process of its own
    fresh = None if quick else fresh_process_peak(1.0)
    works = workloads(quick)
    cases = ((w, c) for w in works for c in _cases(w, quick))  # lazily: one workload's dtype copies at a time
    if progress:
        from tqdm.auto import tqdm

        cases = tqdm(cases, desc="bench", unit="row")
    rates = bandwidth()
    probes = {work.name: _probes(work) for work in works}
    floors = {work.name: memory_floor(work, rates, min((_timed(p) for p in probes[work.name] for _ in range(5)),
                                                       default=0.0) * 1e3) for work in works}
    default_threads = torch.get_num_threads()
    for work, (impl, mode, dtype, run, repeats, *threads) in cases:
        torch.set_num_threads(threads[0] if threads else default_threads)
        try:
            out, ms, peak = _measure(run, repeats)
        finally:
            torch.set_num_threads(default_threads)
        scored = out.shape == work.truth.shape and mode != "-"
        out = out.float()
        floor = floors[work.name].ms
        rows.append(Row(impl, mode, dtype, work.name, ms, metrics.psnr(out, work.truth, work.mask) if scored else
                        math.nan, metrics.mse(out, work.truth, work.mask) if scored else math.nan, peak,
                        threads[0] if threads else default_threads, floor, ms / floor))
        del out
    _mark_pareto(rows)
    out_dir.mkdir(parents=True, exist_ok=True)
    _write_csv(out_dir / "tradeoff.csv", [asdict(row) for row in rows])
    _plot(rows, out_dir / "tradeoff.png")
    for work in works:
        f = floors[work.name]
        echo(f"\n{work.name}: input {tuple(work.lf.shape)}, output {tuple(work.truth.shape)}; floor {f.ms:.2f} ms, the "
             f"larger of {f.line_bytes / 1e6:.0f} MB of cache lines ({f.read_bytes / 1e6:.0f} MB of values) needed read "
             f"at {f.read_gbs:.1f} GB/s + {f.write_bytes / 1e6:.0f} MB "
             f"written at {f.write_gbs:.1f} GB/s ({f.stream_ms:.2f} ms) and the read probe ({f.probe_ms:.2f} ms) + "
             f"the output written")
        echo(f"  {'impl':<38} {'mode':<9} {'dtype':<9} {'thr':>3} {'ms':>10} {'x floor':>8} {'PSNR dB':>8} "
             f"{'MSE':>10} {'peak MB':>8}")
        for r in (r for r in rows if r.workload == work.name):
            echo(f"  {r.impl:<38} {r.mode:<9} {r.dtype:<9} {r.threads:>3} {r.ms:10.1f} {r.x_floor:8.1f} "
                 f"{r.psnr_db:8.2f} {r.mse:10.3e} {r.peak_mb:8.0f}{'  *' if r.pareto else ''}")
    _write_csv(out_dir / "floor.csv", kernel_against_floor(works, rounds=3 if quick else 7, echo=echo))
    from .bench_augment import augment_rows, augment_workload  # the augmentation row: lftorch against numpy
    from .data import captures_folder

    _write_csv(out_dir / "augment.csv", augment_rows(augment_workload(None if quick else captures_folder()),  # quick:
                                                     rounds=2 if quick else 7, echo=echo))       # no PNGs read
    if not quick:  # (torch.compile takes minutes for the 12 graphs)
        _write_csv(out_dir / "compiled_gather.csv", kernel_against_compiled_gather(works, echo=echo))
    if fresh is not None:
        echo(f"\nA fresh process translating the full Table 5.1 (bilinear) peaks at {fresh['ratio']:.3f}× input + output "
             f"({fresh['peak_mb']:.0f} MB above its start for {fresh['input_mb']:.0f} + {fresh['output_mb']:.0f} MB).")
    written = [str(out_dir / name) for name in output_names(quick)]
    echo(f"\n(* on the Pareto front of time vs PSNR)  wrote {', '.join(written[:-1])} and {written[-1]}")
    return rows


def _write_csv(path: Path, rows: list[dict]) -> None:
    """``rows`` (dicts with the same keys) as a CSV file, floats to 4 significant digits, written atomically."""
    from .io import atomic_path

    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: (f"{v:.4g}" if isinstance(v, float) else v) for k, v in row.items()})


def kernel_against_floor(works: list[Workload], rounds: int = 7, echo=print) -> list[dict]:
    """Bilinear float32 on each workload against its floor, in interleaved rounds (the minimum of each): the
    bandwidth, the read probe (:func:`read_probe`, next to the calls it bounds), the drop-in call on all threads
    and on one, ``out=`` with a kept :class:`FrameTranslation`, the ``grid_sample`` kernel, and (first 2 rounds)
    ``map_coordinates`` order 1; plus the kernels' agreement.

    Each is called twice in a row and the faster call kept: the steady state of a loop, not the first call after
    another workload's has left the caches (and the interpreter's code) cold; the same for every row, the probe
    and the peers included."""
    threads = torch.get_num_threads()
    best: dict[tuple[str, str], float] = {}
    rates = [0.0, 0.0]

    def keep(key: tuple[str, str], run: Callable[[], object], count: int = threads) -> None:
        torch.set_num_threads(count)
        try:
            best[key] = min(best.get(key, math.inf), *(_timed(run) * 1e3 for _ in range(2)))
        finally:
            torch.set_num_threads(threads)

    kept = {w.name: (FrameTranslation(w.src, w.dst), torch.empty(*w.lf.shape[:2], *w.dst.image_shape)) for w in works}
    probes = {w.name: _probes(w) for w in works}
    fresh = [0.0, 0.0]
    for round_ in range(rounds):
        read, write = bandwidth(rounds=1)
        rates = [max(rates[0], read), max(rates[1], write)]
        fresh = [max(a, b) for a, b in zip(fresh, fresh_write_bandwidth(rounds=1))]
        for w in works:
            drop_in = lambda w=w: translate(w.lf, w.src, w.dst, dz=w.dz)  # noqa: E731
            for probe in probes[w.name]:  # in the cache state the drop-in call meets
                keep((w.name, "probe"), probe)
            keep((w.name, "drop-in"), drop_in)
            keep((w.name, "planned"), lambda drop_in=drop_in: (PLANS.clear(), drop_in()))
            keep((w.name, "1 thread"), drop_in, 1)
            for probe in probes[w.name]:  # and in the one the kept module meets
                keep((w.name, "probe"), probe)
            keep((w.name, "kept"), lambda w=w: kept[w.name][0](w.lf, w.dz, kept[w.name][1]))
            keep((w.name, "grid_sample"), lambda w=w: translate(w.lf, w.src, w.dst, dz=w.dz, kernel="grid_sample"))
            if round_ < 2:
                keep((w.name, "scipy"), lambda w=w: [map_coordinates_translate(w.lf[b].numpy(), w.src, w.dst,
                                                                               float(w.dz[b]), 1)
                                                     for b in range(w.lf.shape[0])])
    echo(f"\nbilinear float32 against the floor, best of {rounds} interleaved rounds ({_path_label()}; load average "
         f"{_load()}; {threads} threads unless said; bandwidth {rates[0]:.1f} GB/s read, {rates[1]:.1f} GB/s write "
         f"into touched memory; floor = the larger of the needed cache lines at that bandwidth and the read probe + "
         f"the output written). Not in the floor, for information: writing fresh memory runs at {fresh[0]:.1f} GB/s "
         f"(torch.empty) and {fresh[1]:.1f} GB/s (lftorch's output allocation). drop-in: translate() as a loop calls "
         f"it, its plan kept from the call before (lftorch.translation.PLANS); planned: the same with the plan built "
         f"afresh each call:")
    echo(f"  {'workload':<16} {'bytes ms':>9} {'probe ms':>9} {'floor ms':>9} {'drop-in':>9} {'x':>5} {'x bytes':>7} "
         f"{'planned':>9} {'x':>5} {'1 thread':>9} {'out=+kept':>10} {'x':>5} {'x bytes':>7} {'grid_sample':>12} "
         f"{'scipy o1':>9} {'speed-up':>9} {'max |Δ|':>8}")
    summary = []
    for w in works:
        floor = memory_floor(w, tuple(rates), best.get((w.name, "probe"), 0.0))
        get = lambda label, w=w: best[w.name, label]  # noqa: E731
        gap = float((translate(w.lf, w.src, w.dst, dz=w.dz, kernel="fused")
                     - translate(w.lf, w.src, w.dst, dz=w.dz, kernel="grid_sample")).abs().max())
        summary.append(dict(workload=w.name, stream_floor_ms=floor.stream_ms, probe_ms=floor.probe_ms,
                            floor_ms=floor.ms, drop_in_ms=get("drop-in"), planned_ms=get("planned"),
                            one_thread_ms=get("1 thread"), kept_ms=get("kept"), grid_sample_ms=get("grid_sample"),
                            scipy_ms=get("scipy"), gap=gap, line_mb=floor.line_bytes / 1e6, read_gbs=rates[0],
                            write_gbs=rates[1], fresh_write_gbs=fresh[0], fresh_output_write_gbs=fresh[1],
                            load=_load(), path=_path_label()))
        echo(f"  {w.name:<16} {floor.stream_ms:9.2f} {floor.probe_ms:9.2f} {floor.ms:9.2f} {get('drop-in'):9.2f} "
             f"{get('drop-in') / floor.ms:5.2f} {get('drop-in') / floor.stream_ms:7.2f} {get('planned'):9.2f} "
             f"{get('planned') / floor.ms:5.2f} {get('1 thread'):9.2f} "
             f"{get('kept'):10.2f} {get('kept') / floor.ms:5.2f} {get('kept') / floor.stream_ms:7.2f} "
             f"{get('grid_sample'):12.1f} {get('scipy'):9.0f} {get('scipy') / get('drop-in'):8.0f}× {gap:8.1e}")
    return summary


def _plot(rows: list[Row], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .io import atomic_path

    names = sorted({r.workload for r in rows})
    fig, axes = plt.subplots(1, len(names), figsize=(7 * len(names), 5.5), squeeze=False)
    for ax, name in zip(axes[0], names):
        mine = [r for r in rows if r.workload == name]
        for r in (r for r in mine if math.isfinite(r.psnr_db)):
            ax.scatter(r.ms, r.psnr_db, marker="o" if r.impl.startswith("lftorch") else "s",
                       edgecolors="red" if r.pareto else "none", s=60, linewidths=2)
            ax.annotate(f"{r.impl.replace('lftorch', 'lf')} {r.mode} {r.dtype}", (r.ms, r.psnr_db), fontsize=6,
                        xytext=(3, 3), textcoords="offset points")
        front = sorted((r for r in mine if r.pareto), key=lambda r: r.ms)
        ax.plot([r.ms for r in front], [r.psnr_db for r in front], "r--", lw=1, label="Pareto front")
        for r in (r for r in mine if not math.isfinite(r.psnr_db)):
            ax.axvline(r.ms, color="gray", ls=":", lw=1)
            ax.annotate(r.impl, (r.ms, ax.get_ylim()[0]), fontsize=6, rotation=90, va="bottom")
        ax.set_xscale("log")
        ax.set_xlabel("time per call (ms, log)")
        ax.set_ylabel("PSNR vs analytic ground truth (dB)")
        ax.set_title(name)
        ax.legend(loc="lower right")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)

"""The augmentation row of ``lftorch bench``: samples per second of lftorch's batched pipeline against a plain numpy
implementation of the same operations, side by side in one process (interleaved rounds, the best of each).

The workload is the training step of a disparity network (EPINET): HCI antinous (``../shared/data/hci/antinous``
when present, else a random light field of the same size, and the output says which), a batch of 16 patches of
32×32 hogels × 9×9 RGB views, each with a random scale by stride ``k ∈ {1, 2, 3}`` (a window of ``32k × 32k``
hogels, every ``k``-th kept), random mirrors, transpose and quarter turn of views and pixels together, and its
disparity labels cut, turned and divided by ``k``; optionally each patch refocused by a random shift of ``s``
hogels per view step (labels ``+ s``).

- **numpy** (the peer): per sample, strided slices of the capture as numpy views (``[y0:y0+32k:k]``, negative
  strides for mirrors, ``transpose`` for turns) copied into a preallocated batch, on the integral image's own
  memory viewed ``(C, Ny, Ay, Nx, Ax)`` (faster here than EPINET's ``(Ny, Nx, Ay, Ax, C)``); its refocus shifts
  each view with linear interpolation along hogels, axis by axis. One thread, as numpy is.
- **lftorch**: :class:`~lftorch.augment.LightFieldAugmentation` of the same ops (one gather for the batch), with
  :class:`~lftorch.augment.RandomRefocus` for the refocus (folded into the same gather: two taps per axis), on
  torch's threads; once on the capture's integral image as it is read (``expand``-ed to the batch), once on the
  capture in hogel-major memory (:func:`~lftorch.augment.hogel_major`, made once per capture: its time is printed
  and reported as ``prepare_ms``, not counted per batch), which a scale by stride reads without the cache lines of
  the hogels it skips. Both rows are reported; the outputs are the same bit for bit.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from .data import captures_folder
from .frame import Frame

__all__ = ["AugmentWorkload", "augment_workload", "augment_pipeline", "numpy_augment", "augment_rows"]

# lftorch's sources: the capture as it is read, and in hogel-major memory (made once)
SOURCES = ("integral image", "hogel-major")

BATCH, PATCH, FACTORS, SHIFT = 16, 32, (1, 2, 3), (-1.0, 1.0)


@dataclass
class AugmentWorkload:
    source: str  # where the light field came from
    lf: torch.Tensor  # (C, Ny·Ay, Nx·Ax) float32
    frame: Frame
    disparity: torch.Tensor  # (1, Ny, Nx) float32


def augment_workload(data: str | os.PathLike | None) -> AugmentWorkload:
    """HCI antinous from ``data`` (a folder holding ``hci/``, e.g. :func:`lftorch.data.captures_folder`) where it
    is, else (or with ``data=None``) a random light field of its size on its frame (the speed of re-indexing does
    not depend on the content)."""
    folder = Path(data if data is not None else ".") / "hci" / "antinous"
    if data is not None and (folder / "parameters.cfg").is_file():
        from .data import read_hci, read_pfm

        lf, frame = read_hci(folder)
        return AugmentWorkload(f"HCI antinous ({folder})", lf, frame, read_pfm(folder / "gt_disp_lowres.pfm")[None])
    frame = Frame(hogels=512, directions=9, fov_deg=2.0, size=2449.0, z=7000.0, convergence=0.0, name="synthetic")
    g = torch.Generator().manual_seed(0)
    why = "not asked for" if data is None else f"{folder} not found"
    return AugmentWorkload(f"synthetic (a random light field of antinous' size; HCI {why})",
                           torch.rand(3, *frame.image_shape, generator=g), frame,
                           torch.rand(1, 512, 512, generator=g) * 4 - 2)


def _draw(rng: np.random.Generator, hogels: tuple[int, int]) -> list[tuple[int, ...]]:
    """Per sample ``(k, x0, y0, hflip, vflip, transpose, turns, shift)``."""
    out = []
    for _ in range(BATCH):
        k = int(rng.choice(FACTORS))
        out.append((k, int(rng.integers(0, hogels[0] - k * PATCH + 1)), int(rng.integers(0, hogels[1] - k * PATCH + 1)),
                    *(int(v) for v in rng.integers(0, 2, 3)), int(rng.integers(0, 4)), float(rng.uniform(*SHIFT))))
    return out


def _shift_views(v: np.ndarray, shift: float) -> np.ndarray:
    """Views ``(C, Ny, Ay, Nx, Ax)`` with view ``(ay, ax)`` moved by ``shift·(a - centre)`` hogels on each axis,
    linear along hogels, 0 outside (the refocus of numpy training codes)."""
    for hogel_axis, view_axis in ((3, 4), (1, 2)):
        n, a = v.shape[hogel_axis], v.shape[view_axis]
        pos = np.arange(n)[:, None] - shift * (np.arange(a)[None, :] - (a - 1) / 2)  # (n, a) source hogel
        i0 = np.floor(pos).astype(np.int64)
        f = (pos - i0).astype(np.float32)
        taps = []
        for i, w in ((i0, 1 - f), (i0 + 1, f)):
            inside = (i >= 0) & (i < n)
            idx = np.clip(i, 0, n - 1)
            moved = np.take_along_axis(v, _along(idx, v.ndim, hogel_axis, view_axis), axis=hogel_axis)
            taps.append(moved * _along(w * inside, v.ndim, hogel_axis, view_axis))
        v = taps[0] + taps[1]
    return v


def _along(table: np.ndarray, ndim: int, hogel_axis: int, view_axis: int) -> np.ndarray:
    shape = [1] * ndim
    shape[hogel_axis], shape[view_axis] = table.shape
    return table.reshape(shape)


def numpy_augment(lf: np.ndarray, disparity: np.ndarray, frame: Frame, draws: list[tuple[int, ...]],
                  refocus: bool) -> tuple[np.ndarray, np.ndarray]:
    """The plain numpy pipeline: ``(batch (B, C, 32·Ay, 32·Ax), labels (B, 1, 32, 32))``."""
    (nx, ny), (ax, ay) = frame.hogels, frame.directions
    c = lf.shape[0]
    grid = lf.reshape(c, ny, ay, nx, ax)
    out = np.empty((BATCH, c, PATCH, ay, PATCH, ax), np.float32)
    labels = np.empty((BATCH, 1, PATCH, PATCH), np.float32)
    for b, (k, x0, y0, hf, vf, tr, turns, shift) in enumerate(draws):
        v = grid[:, y0:y0 + k * PATCH:k, :, x0:x0 + k * PATCH:k, :]
        d = disparity[:, y0:y0 + k * PATCH:k, x0:x0 + k * PATCH:k] / k
        if hf:
            v, d = v[:, :, :, ::-1, ::-1], d[:, :, ::-1]
        if vf:
            v, d = v[:, ::-1, ::-1], d[:, ::-1]
        if tr:
            v, d = v.transpose(0, 3, 4, 1, 2), d.transpose(0, 2, 1)
        for _ in range(turns):  # torch.rot90's quarter turn: transpose, then reverse the rows
            v, d = v.transpose(0, 3, 4, 1, 2)[:, ::-1, ::-1], d.transpose(0, 2, 1)[:, ::-1]
        if refocus:
            v, d = _shift_views(v, shift), d + shift
        out[b], labels[b] = v, d
    return out.reshape(BATCH, c, PATCH * ay, PATCH * ax), labels


def augment_pipeline(frame: Frame, refocus: bool):
    """lftorch's pipeline of the workload's ops on ``frame`` (a :class:`~lftorch.augment.LightFieldAugmentation`)."""
    from .augment import (LightFieldAugmentation, RandomLightFieldHorizontalFlip, RandomLightFieldRot90,
                          RandomLightFieldScale, RandomLightFieldTranspose, RandomLightFieldVerticalFlip, RandomRefocus)

    scale = RandomLightFieldScale(frame, hogels=(PATCH, PATCH), factors=FACTORS)
    small = scale.output_frame
    ops = [scale, RandomLightFieldHorizontalFlip(small), RandomLightFieldVerticalFlip(small),
           RandomLightFieldTranspose(small), RandomLightFieldRot90(small, times=(0, 3), p=1.0)]
    if refocus:
        ops.append(RandomRefocus(small, shift=SHIFT, p=1.0))
    return LightFieldAugmentation(*ops)


def _lftorch_run(work: AugmentWorkload, refocus: bool, source: torch.Tensor) -> Callable[[], object]:
    """One batch of lftorch's pipeline on ``source``, the capture (a batch of one, in either layout)."""
    aug = augment_pipeline(work.frame, refocus)
    lf = source.expand(BATCH, *source.shape[1:])  # the capture shared by the batch, no copy
    disp = work.disparity[None].expand(BATCH, -1, -1, -1)
    return lambda: aug(lf, disparity=disp)


def augment_rows(work: AugmentWorkload | None = None, rounds: int = 7, echo=print) -> list[dict]:
    """Samples/s of each pipeline, with and without refocus, lftorch on each of :data:`SOURCES`, the best of
    ``rounds`` interleaved rounds (each call twice in a row, the faster kept); prints the table with the CPU,
    threads, load average and the hogel-major capture's one-off preparation time. One row per (pipeline, source);
    numpy's figure is the same in both rows of a pipeline."""
    from .augment import hogel_major

    work = augment_workload(captures_folder()) if work is None else work
    rng = np.random.default_rng(0)
    array, labels = work.lf.numpy(), work.disparity.numpy()
    start = time.perf_counter()
    sources = {"integral image": work.lf[None], "hogel-major": hogel_major(work.lf[None], work.frame)}
    prepare_ms = (time.perf_counter() - start) * 1e3
    runs: dict[tuple[str, bool], Callable[[], object]] = {}
    for refocus in (False, True):
        for name in SOURCES:
            runs[name, refocus] = _lftorch_run(work, refocus, sources[name])
        runs["numpy", refocus] = lambda refocus=refocus: numpy_augment(array, labels, work.frame,
                                                                       _draw(rng, work.frame.hogels), refocus)
    best = {key: math.inf for key in runs}
    load = os.getloadavg()[0]
    for _ in range(rounds):
        for key, run in runs.items():
            for _ in range(2):
                start = time.perf_counter()
                run()
                best[key] = min(best[key], time.perf_counter() - start)
    load = max(load, os.getloadavg()[0])
    threads = torch.get_num_threads()
    rows = []
    echo(f"\naugmentation, {work.source}: batch {BATCH} of {PATCH}×{PATCH} hogels × {work.frame.directions[0]}×"
         f"{work.frame.directions[1]} views, RGB; scale by stride {FACTORS}, mirrors, transpose, quarter turns, labels; "
         f"best of {rounds} interleaved rounds on {_cpu()}, lftorch on {threads} threads, numpy on 1; load average "
         f"{load:.2f}; lftorch's hogel-major capture (augment.hogel_major) made once: {prepare_ms:.0f} ms")
    echo(f"  {'pipeline':<18} {'lftorch source':<16} {'numpy samples/s':>16} {'lftorch samples/s':>18} "
         f"{'lftorch / numpy':>16}")
    for refocus in (False, True):
        pipeline = "with refocus" if refocus else "without refocus"
        numpy_rate = BATCH / best["numpy", refocus]
        for name in SOURCES:
            rate = BATCH / best[name, refocus]
            rows.append(dict(pipeline=pipeline, lftorch_source=name, numpy_samples_per_s=numpy_rate,
                             lftorch_samples_per_s=rate, ratio=rate / numpy_rate, threads=threads, load_average=load,
                             prepare_ms=prepare_ms if name == "hogel-major" else 0.0, source=work.source))
            echo(f"  {pipeline:<18} {name:<16} {numpy_rate:16.0f} {rate:18.0f} {rate / numpy_rate:15.2f}×")
    plain = BATCH / best["numpy", False]
    echo("  lftorch with refocus against numpy without: " + ", ".join(
        f"{BATCH / best[name, True] / plain:.2f}× ({name})" for name in SOURCES))
    return rows


def _cpu() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            return next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        return "an unknown CPU"


if __name__ == "__main__":
    augment_rows()

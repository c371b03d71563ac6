"""The benchmark's peers agree with lftorch where they should, and the benchmark writes its table and plot."""

import csv

import numpy as np
import pytest
import torch

from lftorch import Frame, translate
from lftorch import bench
from lftorch.scene import demo_scene, render

SRC = Frame(hogels=(12, 10), directions=(5, 4), fov_deg=(40, 30), size=(4.0, 3.0), convergence=9.0)
DST = SRC.replace(z=0.6, hogels=(9, 8), directions=(4, 5), size=(3.0, 2.5))


def test_map_coordinates_peer_uses_the_same_geometry():
    lf = torch.rand(2, *SRC.image_shape)
    ours = translate(lf, SRC, DST)
    theirs = bench.map_coordinates_translate(lf.numpy(), SRC, DST, 0.6, order=1)
    np.testing.assert_allclose(theirs, ours.numpy(), atol=1e-4)


def test_forward_mapping_peer():
    lf = torch.rand(3, *SRC.image_shape).numpy()
    assert np.array_equal(bench.forward_map_translate(lf, SRC, SRC, 0.0), lf)  # onto itself: a copy
    moved = bench.forward_map_translate(lf, SRC, DST, 0.6)
    assert moved.shape == (3, *DST.image_shape) and 0 < (moved != 0).mean() < 1  # written pixels and holes


def test_memory_floor_counts_the_lines_with_a_non_zero_tap():
    """Onto itself every source line is needed once; a destination seeing half the source needs about half."""
    lf = torch.rand(2, 3, *SRC.image_shape)
    same = bench.Workload("same", SRC, SRC, lf, torch.zeros(2, dtype=torch.float64), lf, lf[:, :1])
    floor = bench.memory_floor(same, (10.0, 20.0))
    assert floor.read_bytes == floor.write_bytes == lf.numel() * 4
    # in cache lines: every row whole, each row's first and last lines counted where they are (per row)
    starts = lf.data_ptr() + 4 * np.arange(lf.numel() // lf.shape[-1]) * lf.shape[-1]
    lines = ((starts + 4 * lf.shape[-1] - 1) // 64 - starts // 64 + 1).sum()
    assert floor.line_bytes == 64 * lines >= floor.read_bytes
    assert floor.ms == pytest.approx((64 * lines / 10 + lf.numel() * 4 / 20) / 1e6)  # ms: bytes / (GB/s) = ns
    half = SRC.replace(hogels=(6, 10), size=(2.0, 3.0), center=(-1.0, 0.0))  # the left half of the hogels
    part = bench.Workload("half", SRC, half, lf, torch.zeros(2, dtype=torch.float64), lf, lf[:, :1])
    assert bench.memory_floor(part, (10.0, 20.0)).read_bytes == lf.numel() * 4 // 2
    read, write = bench.bandwidth(megabytes=8, rounds=2)
    assert read > 0.1 and write > 0.1  # GB/s: measured, and in a plausible unit


def test_read_probe_reads_exactly_the_needed_values():
    """The probe's sum is that of the source values on a needed row and a needed column of their sample (numpy,
    from the floor's own line counts); the floor is the larger of its two measures."""
    lf = torch.rand(2, 3, *SRC.image_shape)
    half = SRC.replace(hogels=(6, 10), size=(2.0, 3.0), center=(-1.0, 0.0))
    dz = torch.tensor([0.0, 0.4], dtype=torch.float64)
    work = bench.Workload("half", SRC, half, lf, dz, lf, lf[:, :1])
    cols, rows = bench._needed_lines(work)
    assert 0 < sum(c.size for c in cols) < 2 * SRC.image_shape[1]  # a part of the columns, in runs
    expected = sum(float(lf[b][:, r][:, :, c].double().sum()) for b, (r, c) in enumerate(zip(rows, cols)))
    probe = bench.read_probe(work)
    assert probe() == pytest.approx(expected, rel=1e-5)
    floor = bench.memory_floor(work, (10.0, 20.0), probe_ms=1e3)
    assert floor.ms == pytest.approx(1e3 + floor.write_bytes / 20.0 / 1e6) and floor.ms > floor.stream_ms
    assert bench.memory_floor(work, (10.0, 20.0), probe_ms=0.0).ms == floor.stream_ms


def test_pareto_front():
    rows = [bench.Row("a", "m", "d", "w", ms, psnr, 0.0, 0.0) for ms, psnr in
            ((1, 30), (2, 32), (3, 31), (4, 35), (5, float("nan")))]
    bench._mark_pareto(rows)
    assert [r.pareto for r in rows] == [True, True, False, True, False]


def test_bench_writes_table_and_plot(tmp_path, monkeypatch):
    scene = demo_scene()
    src = Frame(hogels=8, directions=4, fov_deg=40, size=4.0)
    dst = src.replace(z=0.5, hogels=6, directions=3)
    lf = render(scene, src)[None]
    dz = torch.tensor([0.5], dtype=torch.float64)
    tiny = bench.Workload("tiny", src, dst, lf, dz, render(scene, dst)[None],
                          translate(lf[:, :1], src, dst, return_mask=True)[1])
    monkeypatch.setattr(bench, "workloads", lambda quick: [tiny])
    lines = []
    rows = bench.run_bench(tmp_path, quick=True, progress=False, echo=lines.append)
    with open(tmp_path / "tradeoff.csv") as fh:
        table = list(csv.DictReader(fh))
    assert {"impl", "mode", "dtype", "workload", "ms", "psnr_db", "mse", "peak_mb"} <= set(table[0])
    assert len(table) == len(rows) == 2 + 12 + 5 + 1 + 3 + 1  # no augmentation rows: src differs from dst
    assert {"threads", "floor_ms", "x_floor"} <= set(table[0])
    assert all(r.floor_ms > 0 and r.x_floor == r.ms / r.floor_ms for r in rows)
    assert {r.threads for r in rows} == {1, torch.get_num_threads()} or torch.get_num_threads() == 1
    by_impl = {(r.impl, r.mode, r.dtype): r for r in rows}
    ref = by_impl["lftorch", "bilinear", "float64"].psnr_db
    assert abs(by_impl["scipy map_coordinates", "bilinear", "float32"].psnr_db - ref) < 0.01
    assert abs(by_impl["onnxruntime", "bilinear", "float32"].psnr_db - ref) < 0.01
    assert (tmp_path / "tradeoff.png").stat().st_size > 10_000
    with open(tmp_path / "floor.csv") as fh:
        floor = list(csv.DictReader(fh))
    assert [r["workload"] for r in floor] == ["tiny"] and float(floor[0]["floor_ms"]) > 0
    assert any("Pareto" in line for line in lines)
    assert any("against the floor, best of 3 interleaved rounds" in line for line in lines)
    summary = bench.kernel_against_floor([tiny], rounds=1, echo=lambda line: None)[0]
    assert summary["gap"] < 1e-5 and summary["floor_ms"] > 0 and summary["kept_ms"] > 0

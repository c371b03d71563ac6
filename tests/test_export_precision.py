"""The exported graph's precision where a runtime computes it in float32: split positions, and the demo frames."""

import numpy as np
import pytest
import torch

import lftorch.export_graph as export_graph
from lftorch import Frame, FrameTranslation
from lftorch.demo import seed_frames
import lftorch.export as export
from lftorch.export import (DEFAULT_FORMULATION, available_runtimes, check_against_torch, default_formulation,
                            export_onnx, inspect_graph)
from lftorch.export_graph import FORMULATIONS, _AxisMap
from lftorch.translation import MODES, source_coordinates
from reference import random_general_frame

VARIANTS = [("nearest", "gather")] + [(mode, f) for mode in ("bilinear", "bicubic") for f in FORMULATIONS]
# The demo frames' x axis (100 hogels × 30 directions -> 50 × 15) on one row of 2 hogels: wide enough that
# float32 positions computed from the index (7.6e-6 per ulp at 100) would break 1e-5, and small.
WIDE_SRC = Frame(hogels=(100, 2), directions=(30, 2), fov_deg=60, size=(10.0, 1.0))
WIDE_DST = Frame(hogels=(50, 2), directions=(15, 2), fov_deg=30, size=(6.0, 1.0), z=1.0)


@pytest.mark.parametrize("seed", range(8))
def test_split_positions_are_the_source_coordinates(seed):
    """whole (an integer) + part (a fraction plus the change from the traced Δz) = the geometry's positions."""
    rng = np.random.default_rng(seed)
    src = random_general_frame(rng, z=0.0)
    dst = random_general_frame(rng, z=float(rng.uniform(-0.6, 0.6)))
    dz = dst.z + torch.linspace(-0.5, 0.5, 7, dtype=torch.float64)  # well inside every convergence plane (≥ 2 away)
    for axis in (0, 1):
        axis_map = _AxisMap.fit(src, dst, axis)
        assert torch.equal(axis_map.whole, axis_map.whole.round())
        assert bool(((0 <= axis_map.frac) & (axis_map.frac < 1)).all())
        assert (axis_map.c0 is None) == (dst.replace(z=0.0).affine(axis)[1, 0] == dst.affine(axis)[1, 0])
        want = torch.stack(source_coordinates(src, dst, axis, dz), 1)
        got = axis_map.whole + axis_map.part(dz)
        assert float((got - want).abs().max()) <= 1e-10
        part_size = float(axis_map.part(dz).abs().max())
        assert part_size < 1 + float(want.abs().max()) / 2  # the part is small beside the position


def test_a_map_outside_the_basis_is_refused(monkeypatch):
    src, dst = seed_frames(0.1)
    def bent(s, d, axis, dz):  # a term in Δz² that no frame has
        return tuple(k + dz.view(-1, 1, 1) ** 2 for k in source_coordinates(s, d, axis, dz))

    monkeypatch.setattr(export_graph, "source_coordinates", bent)
    with pytest.raises(ValueError, match=r"axis 0 of 'seed-original' -> 'seed-translated': .* not in the span"):
        _AxisMap.fit(src, dst, 0)


def _float32_runtimes() -> list[str]:
    """OpenVINO computes the graph's float64 in float32: the case the split positions are for."""
    return [r for r in ("onnxruntime", "openvino") if r in available_runtimes()]


@pytest.mark.parametrize("mode,formulation", VARIANTS)
def test_a_wide_axis_agrees_in_every_runtime(tmp_path, mode, formulation):
    export_onnx(WIDE_SRC, WIDE_DST, tmp_path / "m.onnx", mode=mode, formulation=formulation)
    for runtime in _float32_runtimes():
        diff = check_against_torch(tmp_path / "m.onnx", WIDE_SRC, WIDE_DST, batch=3, tolerance=1e-5, runtime=runtime)
        if formulation == "gather":  # weights from small numbers: float32's ε, not the axis's n·ε
            assert diff <= 3e-6


def test_a_gather_too_large_for_its_temporary_falls_back_to_grid_sample(tmp_path, monkeypatch):
    src, dst = seed_frames(0.5)
    assert default_formulation(src, dst, "bicubic") == "gather"  # 3 × 750 rows × 16 taps × 3000 columns: 0.43 GB
    assert default_formulation(*seed_frames(1.0), "bicubic") == "grid_sample"  # 6.9 GB
    small_src, small_dst = seed_frames(0.1)  # 120² -> 30²
    monkeypatch.setattr(export, "GATHER_TEMPORARY_BYTES", 4 * 3 * 30 * 16 * 120 - 1)  # one byte short
    assert [default_formulation(small_src, small_dst, m) for m in MODES] == ["gather", "gather", "grid_sample"]
    assert default_formulation(small_src, small_dst, "bilinear", dz_range=(0, 1)) == "grid_sample"
    export_onnx(small_src, small_dst, tmp_path / "m.onnx", mode="bicubic")
    assert inspect_graph(tmp_path / "m.onnx").grid_sample_modes == ["cubic"] * 2


@pytest.mark.slow
def test_the_demo_frames_agree_to_1e_5_in_every_runtime(tmp_path):
    """Table 5.1 at half scale (3000² -> 750², Δz 1), each mode's default graph and bilinear's row-window graph
    (dz_range): onnxruntime, OpenVINO (compile_openvino, default threads and one) and tract on the whole input,
    the reference evaluator on the gather graphs (its GridSample takes ~30 min here; export/measure_runtimes.py
    --reference all runs it); the float16 graphs to 2e-3."""
    src, dst = seed_frames(0.5)
    lf = torch.rand(1, 3, *src.image_shape, generator=torch.Generator().manual_seed(0))
    from lftorch.export import runtime_session

    cases = [(mode, {}) for mode in MODES] + [("bilinear", {"dz_range": (0.5, 1.5)})] + \
        [(mode, {"precision": "float16"}) for mode in MODES]
    for mode, options in cases:
        formulation = default_formulation(src, dst, mode, dz_range=options.get("dz_range"))
        assert formulation == ("grid_sample" if "dz_range" in options else DEFAULT_FORMULATION[mode])
        path = tmp_path / f"{mode}-{len(options)}-{options.get('precision')}.onnx"
        export_onnx(src, dst, path, mode=mode, **options)
        half = options.get("precision") == "float16"
        feed = {"lf": (lf.half() if half else lf).numpy(), "dz": np.ones(1, np.float32)}
        want = FrameTranslation(src, dst, mode=mode)(lf, dz=torch.ones(1, dtype=torch.float64)).numpy()
        runtimes = [r for r in ("onnxruntime", "openvino", "tract") if r in available_runtimes()] + \
            (["reference"] if formulation == "gather" and "reference" in available_runtimes() else [])
        for runtime in runtimes:
            for threads in (None, 1) if runtime == "openvino" else (None,):
                got = runtime_session(path, runtime, threads=threads)(feed)[0].astype(np.float32)
                assert np.abs(got - want).max() <= (2e-3 if half else 1e-5), (mode, options, runtime, threads)

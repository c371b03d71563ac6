"""The two kernels against each other, out=, the plans FrameTranslation keeps, the fallback, torch.compile.

The fused kernel and the grid_sample path are each checked against the independent reference in
test_translate.py; here they are checked against each other on the same random sweeps, to 1e-5.
"""

import math
import warnings

import numpy as np
import pytest
import torch

import reference

from lftorch import Frame, FrameTranslation, translate
from lftorch.kernels import build, fused
from lftorch.translation import KERNELS, MODES, source_coordinates
from test_translate import CASES, EXTREMES, _lf, _ramp


@pytest.mark.parametrize("case", list(CASES) + ["thousands-of-hogels", "fov-179.9-to-0.001", "one-by-one"])
@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_fused_and_grid_sample_agree(case, mode, dtype):
    src, dst = CASES.get(case) or EXTREMES[case]
    lf = _lf(src, batch=3, channels=2, seed=3, dtype=dtype) if case in CASES else _ramp(src, batch=3, dtype=dtype)
    dz = torch.tensor([dst.z - src.z, 0.3 * (dst.z - src.z) - 0.2, 0.45], dtype=torch.float64)
    ours, our_mask = translate(lf, src, dst, mode=mode, dz=dz, return_mask=True, kernel="fused")
    theirs, their_mask = translate(lf, src, dst, mode=mode, dz=dz, return_mask=True, kernel="grid_sample")
    torch.testing.assert_close(ours, theirs, atol=1e-5 if dtype == torch.float32 else 1e-12, rtol=0)
    assert torch.equal(our_mask, their_mask) and 0 < our_mask.mean() <= 1


@pytest.mark.parametrize("case", list(CASES) + ["thousands-of-hogels", "fov-179.9-to-0.001", "one-by-one"])
@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("antialias", [1, 2])
def test_tables_are_those_of_the_array_formulation(case, mode, antialias):
    """tables.cpp against the numpy formulation of the same rules (tests/reference.py): equal indices, runs and
    counts and weights (both from the same float64 arithmetic); NaN positions, an empty batch, and the means of
    sub-rays of antialias too."""
    src, dst = CASES.get(case) or EXTREMES[case]
    fine = dst.replace(hogels=tuple(antialias * n for n in dst.hogels),
                       directions=tuple(antialias * a for a in dst.directions))
    dz = torch.tensor([dst.z - src.z, 0.3 * (dst.z - src.z) - 0.2, 0.45, math.nan], dtype=torch.float64)
    for batch in (dz, dz[:0]):
        coords = [source_coordinates(src, fine, axis, batch) for axis in (0, 1)]
        for dtype, np_dtype in ((torch.float32, np.float32), (torch.float64, np.float64)):
            ours = fused.build_tables(*coords, src.hogels, src.directions, mode, dtype, antialias)
            with np.errstate(invalid="ignore"):  # numpy casts the NaN positions' unused lines
                theirs = reference.fused_tables(*coords, src.hogels, src.directions, mode, fused._GAP, np_dtype,
                                                antialias)
            for name, expected in theirs.items():
                got = getattr(ours, name)
                got = got.numpy() if isinstance(got, torch.Tensor) else got
                if name.endswith("weight"):
                    np.testing.assert_array_max_ulp(got, expected, maxulp=0)
                else:
                    np.testing.assert_array_equal(got, expected, err_msg=name)


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("antialias", [2, 3])
def test_antialias_in_the_taps_agrees_with_pooled_sub_rays(case, mode, antialias):
    """The fused kernel's antialias (the sub-rays' mean folded into its taps) against the grid_sample path's (the
    sub-rays sampled on a finer frame, then pooled over those with data)."""
    src, dst = CASES[case]
    lf = _lf(src, batch=2, channels=2, seed=5)
    dz = torch.tensor([dst.z - src.z, 0.45], dtype=torch.float64)
    ours, our_mask = translate(lf, src, dst, mode=mode, dz=dz, antialias=antialias, return_mask=True, kernel="fused")
    theirs, their_mask = translate(lf, src, dst, mode=mode, dz=dz, antialias=antialias, return_mask=True,
                                   kernel="grid_sample")
    torch.testing.assert_close(ours, theirs, atol=1e-5, rtol=0)
    assert torch.equal(our_mask, their_mask) and 0 < our_mask.mean() <= 1


def test_fused_is_the_default_without_gradients_and_grid_sample_with_them():
    src, dst = CASES["every-parameter"]
    lf = _lf(src)
    plan = FrameTranslation(src, dst).plan(src, dst, torch.tensor([1.3], dtype=torch.float64), "bilinear",
                                           kernel="fused", dtype=lf.dtype)
    assert plan.kernel == "fused" and plan.tables is not None
    from lftorch.translation import choose_kernel

    assert choose_kernel(lf) == "fused"
    assert choose_kernel(lf.requires_grad_()) == "grid_sample"
    with torch.no_grad():
        assert choose_kernel(lf) == "fused"
    with pytest.raises(ValueError, match="fused kernel cannot run"):
        translate(lf, src, dst, kernel="fused")
    with pytest.raises(ValueError, match="kernel must be one of"):
        translate(lf, src, dst, kernel="numba")


def test_threads_do_not_change_results():
    src, dst = CASES["convergent"]
    lf = _lf(src, batch=4, channels=3, seed=9)
    before = torch.get_num_threads()
    try:
        outs = []
        for threads in (1, 2, 3):
            torch.set_num_threads(threads)
            outs.append(translate(lf, src, dst, dz=torch.tensor([0.1, 0.5, -0.3, 0.8])))
    finally:
        torch.set_num_threads(before)
    assert torch.equal(outs[0], outs[1]) and torch.equal(outs[0], outs[2])


def test_copied_and_pickled_tables_point_at_their_own_arrays():
    """The kernel takes the tables' array addresses from ``addresses`` (taken once): a copy, deep copy or pickle
    round trip must carry its own arrays' addresses, never the original's (freed with it)."""
    import copy
    import pickle

    src, dst = CASES["convergent"]
    lf = _lf(src, batch=2, channels=2, seed=4)
    coords = [source_coordinates(src, dst, axis, torch.tensor([0.3, -0.2], dtype=torch.float64)) for axis in (0, 1)]
    tables = fused.build_tables(*coords, src.hogels, src.directions, "bilinear", lf.dtype)
    expected = fused.run(lf, tables, lf.new_empty(2, 2, *dst.image_shape))
    arrays = ("row_ptr", "row_index", "row_weight", "seg_ptr", "seg_start", "seg_length", "col_index", "col_weight")
    for other in (copy.copy(tables), copy.deepcopy(tables), pickle.loads(pickle.dumps(tables))):
        assert other.addresses == tuple(getattr(other, name).ctypes.data for name in arrays)
        assert torch.equal(fused.run(lf, other, lf.new_empty(2, 2, *dst.image_shape)), expected)
    assert copy.deepcopy(tables).addresses != tables.addresses


@pytest.mark.parametrize("kernel", KERNELS)
def test_out_receives_the_result_and_strided_inputs_work(kernel):
    src, dst = CASES["anisotropic"]
    lf = _lf(src, batch=4, channels=2, seed=6)
    expected = translate(lf, src, dst, kernel=kernel)
    out = torch.full((4, 2, *dst.image_shape), float("nan"))
    assert translate(lf, src, dst, out=out, kernel=kernel) is out and torch.equal(out, expected)
    # every other sample and a channel flip (strided batch and channel dims), and transposed storage
    view = lf.flip(1)[::2]
    torch.testing.assert_close(translate(view, src, dst, kernel=kernel), expected.flip(1)[::2], atol=0, rtol=0)
    columns_strided = lf.transpose(-1, -2).contiguous().transpose(-1, -2)
    torch.testing.assert_close(translate(columns_strided, src, dst, kernel=kernel), expected, atol=0, rtol=0)
    sliced = torch.empty(4, 2, dst.image_shape[0], dst.image_shape[1] + 3)[..., 1:-2]  # out with padded rows
    assert torch.equal(translate(lf, src, dst, out=sliced, kernel=kernel), expected)
    unbatched = torch.empty(2, *dst.image_shape)
    assert torch.equal(translate(lf[1], src, dst, out=unbatched, kernel=kernel), expected[1])


def test_out_is_checked():
    src, dst = CASES["anisotropic"]
    lf = _lf(src)
    with pytest.raises(ValueError, match=r"out must be a torch.float32 tensor of shape \(1, 2, 32, 42\)"):
        translate(lf, src, dst, out=torch.empty(1, 2, 32, 41))
    with pytest.raises(ValueError, match="out must be a torch.float32"):
        translate(lf, src, dst, out=torch.empty(1, 2, 32, 42, dtype=torch.float64))
    with pytest.raises(ValueError, match="must not share memory"):
        translate(dst_lf := _lf(dst), dst, dst.replace(z=0.3), out=dst_lf)  # in place would read what it wrote
    with pytest.raises(RuntimeError, match="autograd"):
        translate(lf.requires_grad_(), src, dst, out=torch.empty(1, 2, 32, 42))


def test_module_keeps_its_plans_and_replans_when_dz_changes():
    src, dst = CASES["convergent"]
    op = FrameTranslation(src, dst, mode="bicubic")
    lf = _lf(src, batch=3, seed=8)
    first = op(lf)
    assert len(op._plans) == 1 and torch.equal(op(lf[:2]), first[:2])  # one plan serves every batch size
    assert len(op._plans) == 1
    dz = torch.tensor([0.2, -0.3, 0.9])
    moved = op(lf, dz=dz)
    torch.testing.assert_close(moved, translate(lf, src, dst, mode="bicubic", dz=dz), atol=0, rtol=0)
    assert len(op._plans) == 2
    dz[1] = 0.5  # the same tensor, changed in place: a new plan, not a stale one
    torch.testing.assert_close(op(lf, dz=dz), translate(lf, src, dst, mode="bicubic", dz=dz), atol=0, rtol=0)
    assert len(op._plans) == 3
    out = torch.empty_like(first)
    assert op(lf, out=out) is out and torch.equal(out, first) and len(op._plans) == 3
    for step in range(10):
        op(lf, dz=torch.full((3,), 0.01 * step))
    assert len(op._plans) == FrameTranslation.PLANS_KEPT


def test_module_plans_are_not_kept_for_differentiable_dz():
    src, dst = CASES["offset-centres"]
    op = FrameTranslation(src, dst)
    lf = _lf(src, dtype=torch.float64)
    dz = torch.tensor([0.3], dtype=torch.float64, requires_grad=True)
    op(lf, dz=dz).sum().backward()
    assert dz.grad is not None and len(op._plans) == 0


def test_without_a_compiler_it_warns_once_and_falls_back(monkeypatch):
    src, dst = CASES["every-parameter"]
    lf = _lf(src, batch=2)
    expected = translate(lf, src, dst, kernel="grid_sample")
    monkeypatch.setattr(build, "_compiler", lambda: None)
    build.load.cache_clear()
    try:
        with pytest.warns(build.KernelUnavailableWarning, match="no C.. compiler found"):
            assert not fused.available()
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # once: no second warning
            out = translate(lf, src, dst)
        assert torch.equal(out, expected)
    finally:
        build.load.cache_clear()
    monkeypatch.undo()
    assert fused.available()


def test_a_kernel_that_fails_to_compile_falls_back(monkeypatch, tmp_path):
    source = tmp_path / "broken.cpp"
    source.write_text("this is not C++\n")
    monkeypatch.setattr(build, "__file__", str(tmp_path / "build.py"))
    monkeypatch.setenv("LFTORCH_CACHE", str(tmp_path / "cache"))
    with pytest.warns(build.KernelUnavailableWarning, match="failed on broken.cpp"):
        assert build.load("broken") is None
    assert not list((tmp_path / "cache").glob("*.so"))  # nothing half-written is left to load later
    build.load.cache_clear()


def test_no_temporary_beyond_a_row_block():
    """A fresh process translating Table 5.1 at half its size (103 MB in) peaks at input + output, within 5 %."""
    from lftorch.bench import fresh_process_peak

    peak = fresh_process_peak(0.5)
    assert peak["input_mb"] > 100 and peak["ratio"] < 1.05, peak


@pytest.mark.slow
def test_compiled_module_has_no_graph_breaks_and_no_recompiles_per_batch():
    import torch._dynamo

    src = Frame(hogels=(12, 10), directions=(5, 4), fov_deg=(40, 30), size=(4.0, 3.0))
    dst = src.replace(z=0.4, hogels=(9, 8), size=(3.5, 2.5))
    op = FrameTranslation(src, dst)
    torch._dynamo.reset()
    with torch.no_grad():
        explained = torch._dynamo.explain(op)(_lf(src, batch=2, channels=3), torch.tensor([0.3, -0.2]))
        assert explained.graph_break_count == 0, explained.break_reasons
        from torch._dynamo.utils import counters

        counters.clear()
        # aot_eager: dynamo's graph and the fake (shape-only) run of the fused op, without inductor's codegen time
        compiled = torch.compile(op, fullgraph=True, dynamic=True, backend="aot_eager")
        for batch in (2, 3, 5, 8):
            lf = _lf(src, batch=batch, channels=3, seed=batch)  # 3 channels: no batch size coincides with it
            dz = torch.linspace(-0.4, 0.5, batch)
            torch.testing.assert_close(compiled(lf, dz), translate(lf, src, dst, dz=dz), atol=1e-6, rtol=0)
        assert counters["stats"]["unique_graphs"] == 1  # one graph for every batch size
    # with gradients: the grid_sample path, on its plan that reads no values back (whole source, static order)
    lf = _lf(src, batch=2, channels=3).requires_grad_()
    explained = torch._dynamo.explain(op)(lf, torch.tensor([0.3, -0.2]))
    assert explained.graph_break_count == 0, explained.break_reasons
    grad = torch.autograd.grad(torch.compile(op, fullgraph=True, backend="aot_eager")(lf).sum(), lf)[0]
    torch.testing.assert_close(grad, torch.autograd.grad(translate(lf, src, dst).sum(), lf)[0], atol=1e-5, rtol=0)

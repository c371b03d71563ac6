"""Every public door of the operator refuses misuse with a clear Python exception, before C++ touches memory.

Each case here crashed the process, read out of bounds or answered silently wrong before (issue 20): an ``out``
of the wrong shape or overlapping itself, a source smaller than the plan, hand-made tables, a C++ exception, one
module shared by threads, a ``dz`` the caller changes afterwards, a bool or float16 or Python-float ``dz``; and
``import lftorch`` pulling in torch._dynamo; the memory check's cgroup limit.
"""

import dataclasses
import math
import subprocess
import sys
import threading

import numpy as np
import pytest
import torch

from lftorch import Frame, FrameTranslation, translate
from lftorch.checks import _cgroup_room, check_dz, checked_dz, has_internal_overlap
from lftorch.depth_translation import depth_translate
from lftorch.kernels import depth as depth_kernel
from lftorch.kernels import fused
from lftorch.translation import KERNELS, PLANS, plan_translation, run_plan, sample_rays, source_coordinates
from test_translate import CASES, _lf


def _plan(kernel, src, dst, dtype=torch.float32):
    return plan_translation(src, dst, torch.tensor([dst.z - src.z], dtype=torch.float64), "bilinear",
                            kernel=kernel, dtype=dtype)


@pytest.mark.parametrize("kernel", KERNELS)
def test_run_plan_checks_lf_and_out_against_the_plan(kernel):
    src, dst = CASES["anisotropic"]
    plan, lf = _plan(kernel, src, dst), _lf(src, batch=2)
    with pytest.raises(ValueError, match="out must be a torch.float32 tensor of shape"):
        run_plan(lf, plan, out=torch.empty(2, 2, 3, 3))  # segfaulted
    small = lf[..., :-1, :-2].contiguous()  # read out of bounds (NaN garbage)
    with pytest.raises(ValueError, match="the plan samples a source of"):
        run_plan(small, plan)
    with pytest.raises(ValueError, match=r"\(B, C, H, W\)"):
        run_plan(lf[0], plan)
    with pytest.raises(ValueError, match="share memory"):
        run_plan(lf, plan, out=torch.empty(1, 1, *dst.image_shape).expand(2, 2, -1, -1))
    with pytest.raises(TypeError, match="SamplingPlan"):
        run_plan(lf, "plan")
    torch.testing.assert_close(run_plan(lf, plan), translate(lf, src, dst, kernel=kernel), atol=0, rtol=0)


def test_sample_rays_checks_the_source_and_positions():
    src, dst = CASES["convergent"]
    lf = _lf(src, batch=2)
    dz = torch.tensor([0.3, -0.2], dtype=torch.float64)
    coords = [source_coordinates(src, dst, axis, dz) for axis in (0, 1)]
    with pytest.raises(ValueError, match="needs"):
        sample_rays(lf[..., :-3, :], src, *coords, "bilinear")
    with pytest.raises(ValueError, match="coords_x and coords_y"):
        sample_rays(lf, src, coords[0], (coords[1][0], coords[1][1][:, :-1]), "bilinear")
    with pytest.raises(ValueError, match="coords_x and coords_y"):
        sample_rays(lf[:1].expand(3, -1, -1, -1), src, *coords, "bilinear")  # positions for 2 samples, 3 given
    out, valid_x, valid_y = sample_rays(lf, src, *coords, "bilinear")
    torch.testing.assert_close(out, translate(lf, src, dst, dz=dz), atol=0, rtol=0)


def test_translate_refuses_an_out_that_overlaps_itself():
    src, dst = CASES["anisotropic"]
    lf = _lf(src, batch=2)
    for kernel in KERNELS:
        with pytest.raises(ValueError, match="share memory"):
            translate(lf, src, dst, out=torch.empty(2, 2, 1, dst.image_shape[1]).expand(-1, -1, dst.image_shape[0],
                                                                                          -1), kernel=kernel)
    assert has_internal_overlap(torch.empty(3, 1).expand(3, 4)) and not has_internal_overlap(torch.empty(3, 4).t())
    assert not has_internal_overlap(torch.empty(4, 6)[:, ::2]) and has_internal_overlap(
        torch.empty(10).as_strided((3, 4), (2, 1)))


def test_fused_run_and_tables_check_what_the_cpp_code_reads():
    src, dst = CASES["every-parameter"]
    lf = _lf(src, batch=2)
    tables = _plan("fused", src, dst).tables
    out = torch.empty(2, 2, *dst.image_shape)
    with pytest.raises(ValueError, match="the tables read a light field"):
        fused.run(lf[..., 1:, :].contiguous(), tables, out)
    with pytest.raises(ValueError, match="out must have shape"):
        fused.run(lf, tables, out[..., 1:].contiguous())
    shared = torch.empty(lf.numel() + out.numel())
    inside = shared[lf.numel() // 2:][:out.numel()].view(out.shape)  # out's memory inside lf's
    with pytest.raises(ValueError, match="must not share memory with lf"):
        fused.run(shared[:lf.numel()].view(lf.shape), tables, inside)
    assert torch.equal(fused.run(lf, tables, shared[lf.numel():].view(out.shape)), translate(lf, src, dst))
    with pytest.raises(ValueError, match="built for float32 weights"):
        fused.run(lf.double(), tables, out.double())
    with pytest.raises(ValueError, match="the positions must be"):
        coords = [source_coordinates(src, dst, axis, torch.zeros(2, dtype=torch.float64)) for axis in (0, 1)]
        fused.build_tables(coords[0], (coords[1][0][:1], coords[1][1][:1]), src.hogels, src.directions, "bilinear",
                           torch.float32)
    with pytest.raises(ValueError, match="tables' row taps read source rows"):
        dataclasses.replace(tables, row_index=tables.row_index + 10**6)
    with pytest.raises(ValueError, match="column runs"):
        dataclasses.replace(tables, seg_length=tables.seg_length * 1000)
    with pytest.raises(ValueError, match="fit the buffer"):
        dataclasses.replace(tables, buffer_length=1)
    with pytest.raises(ValueError, match="column taps read buffer positions"):
        dataclasses.replace(tables, col_index=tables.col_index + tables.buffer_length)
    with pytest.raises(ValueError, match="int32"):
        dataclasses.replace(tables, row_index=tables.row_index.astype(np.int64))
    # tables without column taps (none the builder makes: it pads to the zero slot) sum nothing: zeros, nothing read
    untapped = dataclasses.replace(tables, col_index=tables.col_index[:, :0].copy(),
                                   col_weight=tables.col_weight[:, :0].copy())
    assert torch.equal(fused.run(lf, untapped, torch.full_like(out, float("nan"))), torch.zeros_like(out))


def test_cpp_exceptions_come_back_as_python_errors():
    """A std::bad_alloc in the kernel was an abort (exit 134); now a MemoryError, the process alive."""
    src, dst = CASES["anisotropic"]
    lf = _lf(src)
    tables = _plan("fused", src, dst).tables
    huge = dataclasses.replace(tables, buffer_length=2**44)  # a row buffer of 64 TiB: bad_alloc
    with pytest.raises(MemoryError, match="out of memory"):
        fused.run(lf, huge, torch.empty(1, 2, *dst.image_shape))
    assert torch.equal(fused.run(lf, tables, torch.empty(1, 2, *dst.image_shape)), translate(lf, src, dst))


@pytest.mark.parametrize("shared", ["module", "translate"])
def test_one_module_shared_by_threads(shared):
    """927 of 6000 calls raised KeyError from the plan cache before; translate's plans are shared the same way."""
    src, dst = CASES["convergent"]
    op = FrameTranslation(src, dst)
    lf = _lf(src, batch=2, seed=4)
    dzs = [torch.tensor([0.1 * k, -0.05 * k]) for k in range(11)]  # more Δz than plans kept: evictions race
    expected = [translate(lf, src, dst, dz=dz) for dz in dzs]
    call = (lambda dz: op(lf, dz=dz)) if shared == "module" else (lambda dz: translate(lf, src, dst, dz=dz))
    cache = op._plans if shared == "module" else PLANS
    errors, wrong = [], []

    def work(seed):
        rng = np.random.default_rng(seed)
        try:
            for _ in range(60):
                k = int(rng.integers(len(dzs)))
                if not torch.equal(call(dzs[k]), expected[k]):
                    wrong.append(k)
        except Exception as exc:  # noqa: BLE001 - any error is the failure
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(seed,)) for seed in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and not wrong and len(cache) <= cache.size


def test_a_kept_plan_owns_its_dz_and_the_module_pickles():
    import copy
    import pickle

    src, dst = CASES["offset-centres"]
    op = FrameTranslation(src, dst)
    lf = _lf(src, batch=2, dtype=torch.float64)
    dz = torch.tensor([0.3, -0.4], dtype=torch.float64)
    first = op(lf, dz=dz)
    kept = next(iter(op._plans.values()))
    dz[0] = 9.0  # the caller reuses its tensor
    assert kept.dz.tolist() == [0.3, -0.4]
    assert torch.equal(op(lf, dz=torch.tensor([0.3, -0.4], dtype=torch.float64)), first)
    for clone in (copy.deepcopy(op), pickle.loads(pickle.dumps(op))):
        assert torch.equal(clone(lf, dz=torch.tensor([0.3, -0.4], dtype=torch.float64)), first)


def test_dz_types():
    src, dst = CASES["anisotropic"]
    lf = _lf(src, batch=1, dtype=torch.float64)
    moved = dst.replace(z=src.z)
    for bad in (True, torch.tensor([True]), torch.tensor([1 + 2j])):
        with pytest.raises(TypeError, match="dz must be"):
            translate(lf, src, moved, dz=bad)
    with pytest.raises(TypeError, match="dz must be"):
        translate(lf, src, moved, dz="0.3")
    # float16 is promoted, exactly: the same as its value given as a float64
    half = torch.tensor([0.3], dtype=torch.float16)
    assert torch.equal(translate(lf, src, moved, dz=half), translate(lf, src, moved, dz=float(half)))
    # a Python float stays float64 to the tables: dz = 1 - 2e-8 is the destination frame moved by exactly that
    step = 1 - 2e-8
    for mode in ("nearest", "bilinear"):
        assert torch.equal(translate(lf, src, moved, dz=step, mode=mode),
                           translate(lf, src, moved.replace(z=src.z + step), mode=mode))
        assert not torch.equal(translate(lf, src, moved, dz=step, mode=mode),
                               translate(lf, src, moved, dz=float(np.float32(step)), mode=mode)) or mode == "nearest"


def test_checked_dz_gives_the_values_of_the_tensor_it_returns():
    """The values a plan is kept by are those of the Δz tensor the call samples with, one per sample; only
    translate's ``copy=False`` hands back the caller's own float64 tensor (its plan caches copy what they keep)."""
    src, dst = CASES["anisotropic"]
    mine = torch.tensor([0.3, -0.2, 0.1], dtype=torch.float64)
    for dz, batch in ((None, 2), (0.4, 3), (torch.tensor(0.4), 2), (torch.tensor([0.4]), 3), (mine.float(), 3),
                      (mine, 3), (torch.tensor([0.4]), 0)):
        tensor, values = checked_dz(dz, src, dst, batch, torch.device("cpu"))
        assert tensor.shape == (batch,) and values == tuple(tensor.tolist())
        assert torch.equal(tensor, check_dz(dz, src, dst, batch, torch.device("cpu")))
    assert checked_dz(mine, src, dst, 3, "cpu")[0].data_ptr() != mine.data_ptr()
    assert checked_dz(mine, src, dst, 3, "cpu", copy=False)[0].data_ptr() == mine.data_ptr()
    assert check_dz(mine, src, dst, 3, "cpu").data_ptr() != mine.data_ptr()


def test_translate_refuses_an_out_over_the_memory_of_lf_from_another_storage():
    """Two tensors made from one numpy buffer have storages of their own over the same memory: ``out`` cannot be
    told from ``lf`` by its storage, and the fused kernel's launch still refuses it (a kept module's call too)."""
    src, dst = CASES["every-parameter"]
    lf = _lf(src, batch=2)
    shape = (2, 2, *dst.image_shape)
    memory = np.zeros(lf.numel() + math.prod(shape), dtype=np.float32)
    source = torch.from_numpy(memory[:lf.numel()]).view(lf.shape).copy_(lf)
    op = FrameTranslation(src, dst)
    for start in (lf.numel() // 2, lf.numel()):
        out = torch.from_numpy(memory[start:start + math.prod(shape)]).view(shape)
        kept = lambda: op(source, out=out)  # noqa: E731 - called twice: planned, then its plan kept
        for call in (lambda: translate(source, src, dst, out=out), kept, kept):
            if start < lf.numel():
                with pytest.raises(ValueError, match="must not share memory with lf"):
                    call()
            else:
                assert call() is out and torch.equal(out, translate(lf, src, dst))


def test_import_does_not_load_dynamo():
    """``import lftorch`` cost 1.2 s more CPU than torch: a decorator at import pulled in torch._dynamo."""
    code = "import sys, lftorch; print('torch._dynamo' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True).stdout.strip() == "False"


def test_the_constant_marker_is_what_torch_sets():
    """fused.available carries the attribute torch.compiler.assume_constant_result sets (set by hand, without
    importing torch._dynamo); if torch changes how it marks constants, this fails."""

    def probe():
        return True

    marked = torch.compiler.assume_constant_result(probe)
    assert {k: v for k, v in vars(marked).items()} == {"_dynamo_marked_constant": True}
    assert fused.available._dynamo_marked_constant is True


def test_memory_limit_of_the_cgroup(tmp_path):
    proc = tmp_path / "cgroup"
    proc.write_text("0::/jobs/mine\n")
    leaf = tmp_path / "fs" / "jobs" / "mine"
    leaf.mkdir(parents=True)
    (leaf / "memory.max").write_text("1000000\n")
    (leaf / "memory.current").write_text("300000\n")
    parent = tmp_path / "fs" / "jobs"
    (parent / "memory.max").write_text("max\n")
    (parent / "memory.current").write_text("5\n")
    assert _cgroup_room(str(tmp_path / "fs"), str(proc)) == 700000
    (parent / "memory.max").write_text("400000\n")  # the tighter parent binds
    assert _cgroup_room(str(tmp_path / "fs"), str(proc)) == 400000 - 5
    v1 = tmp_path / "v1"
    (v1 / "memory" / "a").mkdir(parents=True)
    (v1 / "memory" / "a" / "memory.limit_in_bytes").write_text(str(2**63 - 4096))  # v1's "no limit"
    (v1 / "memory" / "a" / "memory.usage_in_bytes").write_text("7")
    proc.write_text("4:memory:/a\n")
    assert _cgroup_room(str(v1), str(proc)) is None
    assert _cgroup_room(str(v1), str(tmp_path / "missing")) is None
    frame = Frame(hogels=4, directions=2, fov_deg=30, size=1.0)
    assert translate(torch.rand(1, 1, 8, 8), frame, frame).shape == (1, 1, 8, 8)  # the check runs here as well


@pytest.mark.skipif(not depth_kernel.available(), reason="the C++ depth kernel is not built here")
def test_depth_kernel_checks_what_the_cpp_code_reads(monkeypatch):
    """A short stack or lines read out of bounds, a NaN direction indexed anywhere, a march too long for memory
    aborted the process (std::bad_alloc across the C ABI); now each is a Python error naming the input."""
    src = Frame(hogels=16, directions=3, fov_deg=20, size=4.0)
    dst = src.replace(directions=5)
    lf, disparity = _lf(src, batch=2), torch.rand(1, 1, 16, 16) - 0.5
    calls, guided = [], depth_kernel.guided
    # (into fresh outputs, not in_place: the planar translation kept for the calls below)
    monkeypatch.setattr(depth_kernel, "guided", lambda *args, in_place=False, confidence=True:
                        calls.append(args) or guided(*args))
    expected = depth_translate(lf, src, dst, disparity, return_mask=True)
    state, lines_x, lines_y, count, stack, hogels, directions, taps, planar_j, mode, planar, valid, w = calls[0]
    rest = (hogels, directions, taps, planar_j, mode, planar, valid, w)
    with pytest.raises(ValueError, match="stack must be"):
        guided(state, lines_x, lines_y, count, stack[..., :-1], *rest)
    with pytest.raises(ValueError, match="lines_x must be"):
        depth_kernel.surface(state, (lines_x[0][:, :-1], lines_x[1]), lines_y, count)
    with pytest.raises(ValueError, match="lines_y must be"):
        guided(state, lines_x, (lines_y[0][:1], lines_y[1][:1]), count, stack, *rest)
    with pytest.raises(ValueError, match="planar_j .* must be finite"):
        guided(state, lines_x, lines_y, count, stack, hogels, directions, taps,
               (planar_j[0] * math.nan, planar_j[1]), mode, planar, valid, w)
    with pytest.raises(ValueError, match="taps must be"):
        guided(state, lines_x, lines_y, count, stack, hogels, directions, (taps[0][:, :1], taps[1]), planar_j, mode,
               planar, valid, w)
    with pytest.raises(ValueError, match="planar must be"):
        guided(state, lines_x, lines_y, count, stack, *rest[:5], planar[..., 1:], valid, w)
    with pytest.raises(ValueError, match="count"):
        depth_kernel.surface(state, lines_x, lines_y, 0)
    with pytest.raises(ValueError, match=r"count .* up to 9223372036854775807"):  # ctypes wrapped it to 1 (of
        depth_kernel.surface(state, lines_x, lines_y, 2**64 + 1)  # 2⁶⁴ + 1) and marched once, silently
    # a map's range of 2e12 or 2e30 hogels: marched in MARCH_LIMIT samples (was: the march's count refused, or its
    # memory), finite rays
    for value in (1e12, 1e30):
        wild = depth_translate(lf, src, dst, torch.tensor([value, -value]).repeat(16, 8)[None, None])
        assert wild.shape == (lf.shape[0], lf.shape[1], *dst.image_shape) and torch.isfinite(wild).all()
    with pytest.raises(ValueError, match="steps must be"):
        depth_kernel.Surface(state.disparity, state.edge, state.ends, 2**64, 0.25, 1.0, None)
    with pytest.raises(ValueError, match="edge must be"):
        depth_kernel.Surface(state.disparity, state.edge[..., 1:], state.ends, 2, 0.25, 1.0, None)
    with pytest.raises(MemoryError, match="out of memory"):
        depth_kernel.surface(state, lines_x, lines_y, 2**42)  # a march of 16 TiB: bad_alloc, an abort before
    image, mask = guided(state, lines_x, lines_y, count, stack, *rest)
    assert torch.equal(image.reshape(expected[0].shape), expected[0])

"""The plans kept for repeated calls (lftorch/plan_cache.py): reused exactly when everything a plan depends on
repeats, bounded in count and bytes, owning their Δz, copied empty; translate's shared cache gives what planning
afresh gives (shared by threads: test_public_doors.py)."""

import collections
import copy
import os
import pickle
import time

import pytest
import torch

from lftorch import FrameTranslation, translate
from lftorch.plan_cache import PlanCache, plan_bytes
from lftorch.translation import PLANS, plan_translation, run_plan
from test_translate import CASES, _lf


class _Counting:
    """plan_translation, counting its calls (picklable: a module-level class)."""

    def __init__(self):
        self.calls = 0

    def __call__(self, *args, **kwargs):
        self.calls += 1
        return plan_translation(*args, **kwargs)


def _dz(*values):
    return torch.tensor(values, dtype=torch.float64)


def _plan(cache, dz, mode="bilinear", kernel="fused", dtype=torch.float32, case="convergent"):
    src, dst = CASES[case]
    return cache.plan(src, dst, dz, mode, kernel=kernel, dtype=dtype)


def test_a_plan_is_reused_exactly_when_its_arguments_repeat():
    planner = _Counting()
    cache = PlanCache(planner, 16)
    first = _plan(cache, _dz(0.2, -0.1))
    assert _plan(cache, _dz(0.2, -0.1)) is first and planner.calls == 1
    one = _plan(cache, _dz(0.3))
    assert _plan(cache, _dz(0.3, 0.3, 0.3)) is one and planner.calls == 2  # one Δz for all: any batch size
    for other in (dict(dz=_dz(0.2, -0.1 + 1e-15)), dict(dz=_dz(0.2, -0.1), mode="nearest"),
                  dict(dz=_dz(0.2, -0.1), kernel="grid_sample"), dict(dz=_dz(0.2, -0.1), dtype=torch.float64),
                  dict(dz=_dz(0.2, -0.1), case="anisotropic")):
        assert _plan(cache, **other) is not first
    assert planner.calls == 7 and len(cache) == 7


def test_the_least_recently_used_plans_go_first_by_count_and_by_bytes():
    cache = PlanCache(plan_translation, 3)
    plans = [_plan(cache, _dz(0.1 * k)) for k in range(3)]
    assert _plan(cache, _dz(0.0)) is plans[0]  # now the most recently used
    _plan(cache, _dz(0.5))
    kept = [id(p) for p in cache.values()]
    assert len(cache) == 3 and id(plans[1]) not in kept and id(plans[0]) in kept
    size = plan_bytes(plans[0])
    assert size > 0 and size == plan_bytes(_plan(PlanCache(plan_translation, 1), _dz(0.0)))
    sizes = [plan_bytes(_plan(PlanCache(plan_translation, 1), _dz(0.1 * k))) for k in range(4)]
    by_bytes = PlanCache(plan_translation, 10, max_bytes=sizes[2] + sizes[3])  # room for the last two
    for k in range(4):
        _plan(by_bytes, _dz(0.1 * k))
    assert [p.dz.tolist() for p in by_bytes.values()] == [[0.1 * 2], [0.1 * 3]]
    too_small = PlanCache(plan_translation, 10, max_bytes=size - 1)  # built, used, not kept
    assert _plan(too_small, _dz(0.0)).tables is not None and len(too_small) == 0


def test_a_kept_plan_owns_its_dz_and_differentiable_dz_is_not_kept():
    cache = PlanCache(plan_translation, 4)
    dz = _dz(0.3, -0.4)
    kept = _plan(cache, dz)
    dz[0] = 9.0
    assert kept.dz.tolist() == [0.3, -0.4] and _plan(cache, dz) is not kept
    wanted = _dz(0.3).requires_grad_()
    before = len(cache)
    _plan(cache, wanted, kernel="grid_sample")
    assert len(cache) == before
    with torch.no_grad():  # no gradient wanted: kept
        _plan(cache, wanted, kernel="fused")
    assert len(cache) == before + 1


def test_a_cache_pickles_and_copies_empty_and_works_after():
    cache = PlanCache(_Counting(), 4, max_bytes=1 << 20)
    _plan(cache, _dz(0.2))
    for clone in (copy.deepcopy(cache), pickle.loads(pickle.dumps(cache))):
        assert len(clone) == 0 and (clone.size, clone.max_bytes) == (4, 1 << 20)
        assert _plan(clone, _dz(0.2)) is _plan(clone, _dz(0.2)) and len(clone) == 1


def test_a_module_pickled_before_the_plan_cache_still_runs():
    """A FrameTranslation pickled (torch.save) by lftorch before PlanCache held its plans in an empty OrderedDict
    (its ``__getstate__`` then): unpickled now, its first call raised AttributeError."""
    src, dst = CASES["convergent"]
    state = FrameTranslation(src, dst).__dict__.copy()
    state["_plans"] = collections.OrderedDict()  # what the former __getstate__ wrote
    old = pickle.loads(pickle.dumps(FrameTranslation(src, dst)))
    old.__setstate__(state)
    lf = _lf(src, batch=2)
    assert torch.equal(old(lf), translate(lf, src, dst)) and len(old._plans) == 1


def test_a_bad_size_is_refused():
    for size in (-1, 1.5, True):
        with pytest.raises(ValueError, match="size must be a non-negative integer"):
            PlanCache(plan_translation, size)


@pytest.mark.parametrize("kernel", ["fused", "grid_sample"])
def test_translate_with_its_kept_plans_gives_what_planning_afresh_gives(kernel):
    src, dst = CASES["every-parameter"]
    lf = _lf(src, batch=2, seed=5)
    dz = _dz(0.4, -0.25)
    fresh = run_plan(lf, plan_translation(src, dst, dz, "bicubic", kernel=kernel, dtype=lf.dtype))
    PLANS.clear()
    for _ in range(2):  # planned, then kept
        assert torch.equal(translate(lf, src, dst, mode="bicubic", dz=dz, kernel=kernel), fresh)
    assert len(PLANS) >= 1
    dz[1] = 0.1  # the caller's tensor changed in place: planned again
    assert torch.equal(translate(lf, src, dst, mode="bicubic", dz=dz, kernel=kernel),
                       run_plan(lf, plan_translation(src, dst, dz, "bicubic", kernel=kernel, dtype=lf.dtype)))


@pytest.mark.skipif(not hasattr(os, "fork"), reason="fork is POSIX's")
def test_a_forked_child_plans_even_when_the_lock_was_held_at_the_fork():
    src, dst = CASES["anisotropic"]
    lf = _lf(src, seed=2)
    expected = translate(lf, src, dst, dz=_dz(0.15))
    with PLANS._lock:  # another thread inside the cache at the moment of the fork
        pid = os.fork()
        if pid == 0:  # the child: exits 0 where it translated (a deadlock would hang it, and time out below)
            os._exit(0 if torch.equal(translate(lf, src, dst, dz=_dz(0.15)), expected) else 1)
    for _ in range(200):
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        time.sleep(0.05)
    else:
        os.kill(pid, 9)
        os.waitpid(pid, 0)
        raise AssertionError("the forked child hung on the plan cache's lock")
    assert os.waitstatus_to_exitcode(status) == 0


def test_plans_made_in_inference_mode_are_not_kept_for_a_later_backward():
    src, dst = CASES["offset-centres"]
    lf = _lf(src, seed=3)
    dz = _dz(0.35)
    PLANS.clear()
    with torch.inference_mode():
        translate(lf, src, dst, dz=dz, kernel="grid_sample")
    assert len(PLANS) == 0
    wanted = lf.clone().requires_grad_()
    translate(wanted, src, dst, dz=dz, kernel="grid_sample").sum().backward()  # its grids saved for backward
    assert wanted.grad is not None and len(PLANS) == 1


def test_plans_are_kept_by_the_values_of_dz_as_numbers():
    """One plan for every spelling of the same Δz (a float32, float64 or one-element tensor, a Python float, the
    values read by the caller or here); another for another value or a batch of 0."""
    planner = _Counting()
    cache = PlanCache(planner, 8)
    first = _plan(cache, _dz(0.25, 0.25))
    assert _plan(cache, _dz(0.25)) is first and _plan(cache, _dz(0.25, 0.25, 0.25)) is first
    src, dst = CASES["convergent"]
    for values in ((0.25,), (0.25, 0.25, 0.25)):
        assert cache.plan(src, dst, _dz(*values), "bilinear", kernel="fused", dtype=torch.float32,
                          values=values) is first
    assert planner.calls == 1
    assert _plan(cache, _dz(0.25, 0.5)) is not first and _plan(cache, _dz(0.25, 0.5)).dz.tolist() == [0.25, 0.5]
    empty = _plan(cache, _dz(0.25)[:0])
    assert empty.batch == 0 and _plan(cache, _dz(0.25)) is first and planner.calls == 3
    op = FrameTranslation(src, dst)
    lf = _lf(src, batch=2)
    outs = [op(lf, dz=dz) for dz in (0.25, torch.tensor([0.25, 0.25], dtype=torch.float32), _dz(0.25), _dz(0.25)[0])]
    assert len(op._plans) == 1 and all(torch.equal(out, outs[0]) for out in outs)
    assert torch.equal(outs[0], run_plan(lf, plan_translation(src, dst, _dz(0.25, 0.25), "bilinear", kernel="fused",
                                                              dtype=lf.dtype)))


def test_a_subclass_overriding_plan_without_values_still_runs():
    src, dst = CASES["convergent"]

    class Counted(FrameTranslation):
        calls = 0

        def plan(self, src, dst, dz, mode, *, kernel, dtype, crop=True):  # the signature before ``values``
            Counted.calls += 1
            return super().plan(src, dst, dz, mode, kernel=kernel, dtype=dtype, crop=crop)

    lf = _lf(src, batch=2)
    out = Counted(src, dst)(lf, dz=0.1)
    assert Counted.calls == 1
    assert torch.equal(out, translate(lf, src, dst, dz=0.1))

"""The fused kernel's threads (lftorch/kernels/pool.h): kept for the process, shared out by a counter.

- a thread the system refuses to start leaves its rows to the threads that run (the result is the one-thread
  result, the process lives on), on a kept output and on a fresh one that the threads map up front;
- an exception on any thread comes back to the caller as a Python error, the threads still there for the next call;
- calls from several Python threads at once each get the one-thread result.
"""

import dataclasses
import os
import platform
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import pytest
import torch

from lftorch import Frame, translate
from lftorch.kernels import build, fused
from lftorch.translation import PLANS

# pthread_create that refuses (EAGAIN) once the test has allowed `n` more: LD_PRELOADed, so that it stands for the
# C library's for every thread the process starts
REFUSING = r"""
#include <cerrno>
#include <dlfcn.h>
#include <pthread.h>

static int allowed = -1;  // -1: no limit
extern "C" void lftorch_test_allow_threads(int n) { allowed = n; }
extern "C" int pthread_create(pthread_t* thread, const pthread_attr_t* attr, void* (*start)(void*), void* arg) {
    using Create = int (*)(pthread_t*, const pthread_attr_t*, void* (*)(void*), void*);
    static Create real = reinterpret_cast<Create>(dlsym(RTLD_NEXT, "pthread_create"));
    if (allowed == 0) return EAGAIN;
    if (allowed > 0) --allowed;
    return real(thread, attr, start, arg);
}
"""

# In the child: the one-thread results first, then 4 threads of which the system starts only one more (the old
# kernel aborted here: a std::thread vector destroyed while joinable), kept and fresh outputs (32 MB: mapped up
# front by every thread that runs), then without the limit
CHILD = r"""
import ctypes, sys, torch
from lftorch import Frame, translate
frame = Frame(hogels=64, directions=9, fov_deg=30, size=4.0)
lf = torch.rand(8, 3, *frame.image_shape, generator=torch.Generator().manual_seed(0))
dz = torch.linspace(-0.3, 0.3, 8, dtype=torch.float64)
torch.set_num_threads(1)
expected = translate(lf, frame, frame, dz=dz)
torch.set_num_threads(4)
torch.ones(1 << 22).sum()  # torch's own threads started before the limit
limit = ctypes.CDLL(sys.argv[1])
limit.lftorch_test_allow_threads(1)
kept = torch.empty_like(expected)
translate(lf, frame, frame, dz=dz, out=kept)
fresh = translate(lf, frame, frame, dz=dz)
limit.lftorch_test_allow_threads(-1)
again = translate(lf, frame, frame, dz=dz)
assert all(torch.equal(x, expected) for x in (kept, fresh, again)), "results differ from one thread's"
print("ok")
"""


@pytest.mark.slow  # a fresh Python process with torch: ~5 s on a loaded 2-core machine
@pytest.mark.skipif(platform.system() != "Linux" or build._compiler() is None,
                    reason="needs Linux (LD_PRELOAD) and a C++ compiler")
def test_a_thread_the_system_refuses_leaves_its_rows_to_the_others(tmp_path):
    (tmp_path / "refusing.cpp").write_text(REFUSING)
    shim = tmp_path / "refusing.so"
    subprocess.run([build._compiler(), "-O1", "-std=c++17", "-fPIC", "-shared", str(tmp_path / "refusing.cpp"),
                    "-o", str(shim), "-ldl"], check=True, capture_output=True)
    env = {**os.environ, "LD_PRELOAD": str(shim), "OMP_NUM_THREADS": "4"}
    proc = subprocess.run([sys.executable, "-c", CHILD, str(shim)], env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr[-3000:]


def test_calls_from_several_threads_at_once_each_get_the_one_thread_result():
    frame = Frame(hogels=32, directions=9, fov_deg=30, size=4.0)
    lf = torch.rand(4, 3, *frame.image_shape, generator=torch.Generator().manual_seed(1))
    dzs = [torch.full((4,), d, dtype=torch.float64) for d in (-0.2, 0.1, 0.3)]
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        expected = [translate(lf, frame, frame, dz=dz) for dz in dzs]
        torch.set_num_threads(2)

        def caller(k: int) -> list[bool]:
            out = torch.empty_like(expected[0])
            return [torch.equal(translate(lf, frame, frame, dz=dzs[(k + step) % 3], out=out),
                                expected[(k + step) % 3]) for step in range(12)]

        with ThreadPoolExecutor(4) as callers:  # (an exception in a caller is raised here)
            same = [s for outcome in callers.map(caller, range(4)) for s in outcome]
    finally:
        torch.set_num_threads(before)
    assert len(same) == 48 and all(same)


def test_an_exception_on_the_kept_threads_is_the_caller_s_error():
    """A row buffer of 64 TiB fails on every thread that runs (std::bad_alloc on the caller, and on each helper that
    woke in time): a MemoryError, and the pool, back in order, then gives the one-thread result."""
    frame = Frame(hogels=32, directions=9, fov_deg=30, size=4.0)
    lf = torch.rand(2, 3, *frame.image_shape, generator=torch.Generator().manual_seed(2))
    dz = torch.full((2,), 0.2, dtype=torch.float64)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        expected = translate(lf, frame, frame, dz=dz)
        tables = PLANS.plan(frame, frame, dz, "bilinear", kernel="fused", dtype=lf.dtype).tables
        torch.set_num_threads(4)  # 3 helpers: the output has rows enough for each
        huge = dataclasses.replace(tables, buffer_length=2**44)
        with pytest.raises(MemoryError, match="out of memory"):
            fused.run(lf, huge, torch.empty_like(expected))
        assert torch.equal(fused.run(lf, tables, torch.empty_like(expected)), expected)
    finally:
        torch.set_num_threads(before)

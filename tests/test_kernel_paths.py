"""The fused kernel on every compiler and vector path this machine has, and its cache's safety.

- every C++ compiler installed (CI installs g++-11 and clang, tests/../.ci/run) builds the five sources without a
  warning and, built into an empty cache, gives the grid_sample path's results;
- every vector path this CPU runs equals the scalar code bit for bit (modes, dtypes, streamed or not, strided,
  batches with their own tables), and so do the augmentations' gather kernel (copies of every element size,
  weighted taps, transposed samples in 8 × 8 tiles, streamed into a large output or not) and the depth-guided
  kernel;
- a C++ exception inside a kernel comes back as a Python one (never an abort);
- the cache: files 0644 with a checksum, a damaged library rebuilt and never loaded, stale temporaries removed,
  a file owned by another user never loaded, a line on stderr for a slow first build.
"""

import math
import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from lftorch import translate
from lftorch.augment import functional as FN
from lftorch.augment import hogel_major, maps
from lftorch.depth_translation import _fast_path, depth_translate
from lftorch.frame import Frame
from lftorch.kernels import build, depth, fused
from lftorch.translation import MODES, PLANS
from test_augment import _random_map
from test_depth_translation import surfaces
from test_translate import CASES, _lf

SOURCES = [Path(build.__file__).with_name(f"{name}.cpp") for name in ("fused", "tables", "probe", "gather", "depth")]
# each installed compiler once (c++ is usually g++ under another name)
COMPILERS = list({os.path.realpath(shutil.which(c)): c for c in ("clang++", "g++-11", "g++", "c++")
                  if shutil.which(c)}.values())
# what CI must have (.ci/run installs them): a missing one fails there rather than passing quietly
REQUIRED = ("g++-11", "clang++") if os.environ.get("CI") else ()


@pytest.fixture
def fresh_kernels(monkeypatch, tmp_path):
    """Builds go to an empty cache; the loaded libraries and translate's kept plans (built by the libraries loaded
    before) are forgotten before and after."""
    monkeypatch.setenv("LFTORCH_CACHE", str(tmp_path / "cache"))
    build.load.cache_clear()
    PLANS.clear()
    yield tmp_path / "cache"
    build.load.cache_clear()
    PLANS.clear()


@pytest.mark.parametrize("compiler", list(dict.fromkeys(COMPILERS + list(REQUIRED))))
def test_every_compiler_builds_warning_free_and_agrees_with_grid_sample(compiler, fresh_kernels, monkeypatch,
                                                                        tmp_path):
    assert shutil.which(compiler), f"{compiler} is not installed (CI installs it in .ci/run)"
    best = build.runnable_paths()[0]
    # the strictest flags on the widest path this compiler can target (AVX-512 compiles anywhere on x86-64)
    widest = "avx512" if build.runnable_paths() != ["scalar"] else "scalar"
    for source in SOURCES:
        proc = subprocess.run([compiler, *build._FLAGS, *build.PATHS[widest][1], "-Wall", "-Wextra",
                               str(source), "-o", str(tmp_path / "check.so")], capture_output=True, text=True)
        assert proc.returncode == 0 and not proc.stderr.strip(), f"{compiler} on {source.name}:\n{proc.stderr}"
    monkeypatch.setenv("CXX", compiler)
    src, dst = CASES["every-parameter"]
    lf = _lf(src, batch=2, channels=3, seed=1)
    dz = torch.tensor([dst.z - src.z, -0.35], dtype=torch.float64)
    assert fused.available() and fused.vector_path() == best
    assert sorted(p.name.split("-")[1] for p in fresh_kernels.glob("*.so")) == [best, best]  # fused, tables
    for mode in MODES:
        ours = translate(lf, src, dst, mode=mode, dz=dz, kernel="fused")
        torch.testing.assert_close(ours, translate(lf, src, dst, mode=mode, dz=dz, kernel="grid_sample"),
                                   atol=1e-5, rtol=0)


def test_the_best_path_this_cpu_runs_is_the_one_used():
    flags = build._cpu_flags()
    expected = ("avx512" if {"avx512f", "avx512bw", "avx512vl", "avx512dq"} <= flags else
                "avx2" if {"avx2", "fma", "f16c"} <= flags else "scalar")
    if os.uname().machine not in ("x86_64", "AMD64"):
        expected = "scalar"
    assert build.runnable_paths()[0] == expected and fused.vector_path() == expected
    assert "-march=native" not in " ".join(f for _, flags in build.PATHS.values() for f in flags) + " ".join(
        build._FLAGS)


def _outputs(monkeypatch, path: str) -> list[torch.Tensor]:
    """The fused kernel's outputs on ``path`` over modes, dtypes, streamed and strided outputs, a batch of Δz."""
    monkeypatch.setenv("LFTORCH_VECTOR_PATH", path)
    build.load.cache_clear()
    assert fused.vector_path() == path
    outs = []
    for case in ("anisotropic", "convergent", "every-parameter", "offset-centres"):
        src, dst = CASES[case]
        dz = torch.tensor([dst.z - src.z, 0.4, -0.25], dtype=torch.float64)
        lf = _lf(src, batch=3, channels=2, seed=7)
        lf[0, 0, 0, :3] = torch.tensor([float("inf"), float("nan"), -0.0])  # specials travel the same way
        for mode in MODES:
            for dtype in (torch.float32, torch.float64, torch.float16, torch.bfloat16):
                x = lf.to(dtype)
                plan = fused.build_tables(*[_coords(src, dst, axis, dz) for axis in (0, 1)], src.hogels,
                                          src.directions, mode, dtype)
                for stream in (False, True):
                    out = torch.empty(3, 2, dst.image_shape[0], dst.image_shape[1] + 5, dtype=dtype)[..., 2:-3]
                    outs.append(fused.run(x, plan, out, stream=stream).clone())
        outs.append(translate(lf, src, dst, dz=dz, antialias=2))
    return outs


def _coords(src, dst, axis, dz):
    from lftorch.translation import source_coordinates

    return source_coordinates(src, dst, axis, dz)


def test_every_vector_path_equals_the_scalar_code_bit_for_bit(monkeypatch):
    paths = build.runnable_paths()
    try:
        scalar = _outputs(monkeypatch, "scalar")
        for path in paths[:-1]:
            for ours, theirs in zip(_outputs(monkeypatch, path), scalar):
                assert torch.equal(ours.view(torch.uint8) if ours.element_size() == 1 else ours, theirs) or \
                    torch.equal(torch.isnan(ours), torch.isnan(theirs)) and torch.equal(
                        ours.nan_to_num(0.0, 1.0, -1.0), theirs.nan_to_num(0.0, 1.0, -1.0)), path
    finally:
        monkeypatch.delenv("LFTORCH_VECTOR_PATH")
        build.load.cache_clear()
    assert len(paths) > 1 or paths == ["scalar"]


def _other_kernels(monkeypatch, path: str) -> list[torch.Tensor]:
    """The gather kernel's outputs on ``path`` (copies of 1-, 2-, 4- and 8-byte elements, box filters and refocus
    taps, on batches whose samples are made row by row and transposed, in whole 8 × 8 tiles and in partial ones) and
    the depth-guided kernel's (a frame with a y-disparity of its own, four channels: two groups of vector lanes;
    rows of whole and partial blocks of rays; bilinear, nearest and bicubic) and its splat-seeded surfaces (whole
    groups of eight rays and a row's remainder)."""
    monkeypatch.setenv("LFTORCH_VECTOR_PATH", path)
    build.load.cache_clear()
    assert maps._library()._lftorch_path == path and depth._library()._lftorch_path == path
    outs = []
    for directions in ((5, 5), (8, 8)):  # outputs of 15² (partial tiles) and 24² (whole ones)
        source = torch.rand(1, 3, 12 * directions[1], 12 * directions[0], generator=torch.Generator().manual_seed(2))
        source[0, 0, 0, :3] = torch.tensor([float("inf"), float("nan"), -0.0])  # specials travel the same way
        for dtype, boxed, shifted in ((torch.uint8, False, False), (torch.float16, False, False),
                                      (torch.float32, False, False), (torch.float64, False, False),
                                      (torch.float32, True, True), (torch.float64, True, False),
                                      (torch.float32, False, True)):
            index = _random_map(5, directions=directions, boxed=boxed, shifted=shifted)[0]
            assert len({bool(s) for s in index.tables[0].axis}) == 2  # transposed samples and plain ones
            x = (source * 200).to(dtype).expand(5, -1, -1, -1)
            outs.append(maps.gather(x, index).view(torch.uint8))  # bits, whatever the dtype
    for hogels in (32, 31):  # outputs of 288 and 279 columns: streamed whole tiles, and (not 8-aligned) stored
        source, index = _large_batch(hogels)
        out = maps.gather(source, index)
        straightforward = maps._gather_torch(source, *maps._offsets(source, index)[:1], source.stride(1),
                                             *maps._offsets(source, index)[1:5], False)
        assert torch.equal(out, straightforward), f"{path}: a batch of {hogels}² hogels"
        # the same batch from a hogel-major source (a segment per hogel read): the same output
        frame = Frame(hogels=index.source_hogels, directions=index.source_directions, fov_deg=30, size=2.0)
        assert torch.equal(maps.gather(hogel_major(source[:1], frame).expand(len(source), *[-1] * 5), index), out)
        outs.append(out)
    skewed = Frame(hogels=(12, 10), directions=(3, 5), fov_deg=(30, 20), size=(4.0, 3.0), z=5.0, convergence=0.0)
    gen = torch.Generator().manual_seed(5)
    lf = torch.rand(2, 4, *skewed.image_shape, generator=gen)
    disparity = F.avg_pool2d(torch.randn(2, 1, 10, 12, generator=gen), 3, 1, 1) * 2
    assert _fast_path(lf, disparity, skewed)  # the C++ kernel, not the torch path
    # 48 and 60 columns: whole blocks of 8 (or 4) rays, and a partial one
    for mode, directions in (("bilinear", (4, 6)), ("nearest", (4, 6)), ("bilinear", (5, 6)), ("bicubic", (4, 6)),
                             ("bicubic", (5, 6))):
        out, seen = depth_translate(lf, skewed, skewed.replace(directions=directions, z=5.2), disparity, skewed,
                                    mode=mode, return_mask=True)
        assert float(seen.mean()) > 0.5  # the taps see their points: not only the planar fill
        outs += [out.view(torch.uint8), seen.view(torch.uint8)]
    moved = skewed.replace(directions=(4, 6), z=5.2)
    # the splat-seeded surface: rows of 48 rays (six groups of eight lanes) and of 36 (four, and four rays after)
    outs += [surfaces(disparity, rays, skewed, seeded=True, fast=True).view(torch.uint8)
             for rays in (moved, skewed.replace(z=5.2))]
    return outs


def _large_batch(hogels: int):
    """A float32 source of 96² hogels, 9² directions, its rows 4 elements longer than its samples (a strided
    view), and a map of samples of ``hogels``² at scale 1, 2, 3: plain and transposed, mirrored or not, as many
    (a multiple of 6) as make an output past gather.cpp's stream_bytes (read from the kernel: its transposed
    samples' tiles are streamed on AVX2)."""
    g = torch.Generator().manual_seed(3)
    n, a = 96, 9
    sample_bytes = 3 * (hogels * a) ** 2 * 4
    batch = 6 * math.ceil(maps.kernel_limits().stream_bytes / (6 * sample_bytes))
    source = torch.rand(1, 3, n * a, n * a + 4, generator=g)[..., 2:-2].expand(batch, -1, -1, -1)
    k = torch.tensor([1, 2, 3] * (batch // 3))
    x0, y0 = ((torch.rand(batch, generator=g) * (n - k * hogels + 1)).long() for _ in range(2))
    index = maps.IndexMap.identity(batch, (n, n), (a, a)).then(
        FN.window_step(batch, (n, n), (a, a), (hogels, hogels), x0, y0, k))
    index = index.then(FN.d4_step(batch, (hogels, hogels), (a, a), torch.arange(batch) % 2 == 1,
                                  torch.rand(batch, 2, generator=g) > 0.5))
    assert sample_bytes * batch >= maps.kernel_limits().stream_bytes
    assert {bool(s) for s in index.tables[0].axis} == {False, True}  # transposed samples and plain ones
    return source, index


def test_the_gather_and_depth_kernels_equal_the_scalar_code_bit_for_bit_on_every_path(monkeypatch):
    try:
        scalar = _other_kernels(monkeypatch, "scalar")
        for path in build.runnable_paths()[:-1]:
            ours = _other_kernels(monkeypatch, path)
            assert len(ours) == len(scalar)
            for k, (a, b) in enumerate(zip(ours, scalar)):
                assert torch.equal(a, b), f"{path}: output {k} differs from the scalar code's"
    finally:
        monkeypatch.delenv("LFTORCH_VECTOR_PATH")
        build.load.cache_clear()


@pytest.mark.skipif(not depth.available(), reason="the C++ depth kernel is not built here")
def test_a_cpp_exception_inside_a_kernel_is_a_python_error_not_an_abort():
    """A march too long for a std::vector (std::length_error inside depth.cpp) comes back through the C ABI as a
    RuntimeError with C++'s reason; the process lives on and the kernel still works."""
    flat, half = torch.full((1, 1, 4, 4), 0.5), torch.full((1, 1, 1), 0.5)
    state = depth.Surface(flat, torch.zeros_like(flat), (half, half), 2, 0.1, 1.0, None)
    lines = (torch.zeros(1, 3), torch.ones(1, 3))
    with pytest.raises(RuntimeError, match="lftorch's depth kernel failed: .+"):
        depth.surface(state, lines, lines, 2**61)
    assert torch.equal(depth.surface(state, lines, lines, 8), torch.full((1, 3, 3), 0.5))  # a flat map's disparity


def test_a_path_the_cpu_lacks_or_an_unknown_one_is_refused(monkeypatch):
    monkeypatch.setenv("LFTORCH_VECTOR_PATH", "sse9")
    with pytest.raises(ValueError, match="LFTORCH_VECTOR_PATH must be one of"):
        build.vector_path()
    missing = [p for p in build.PATHS if p not in build.runnable_paths()]
    if missing:  # (an AVX-512 machine runs them all)
        monkeypatch.setenv("LFTORCH_VECTOR_PATH", missing[0])
        with pytest.raises(ValueError, match="lacks"):
            build.vector_path()


TINY = 'extern "C" int lftorch_answer() { return 42; }\n'


@pytest.fixture
def tiny(monkeypatch, tmp_path, fresh_kernels):
    """A one-line library built by build.py's machinery (fast to compile on a busy machine): the cache's directory."""
    (tmp_path / "tiny.cpp").write_text(TINY)
    monkeypatch.setattr(build, "__file__", str(tmp_path / "build.py"))
    return fresh_kernels


def test_cache_files_are_readable_checksummed_and_a_damaged_one_is_rebuilt(tiny, tmp_path):
    # in processes of their own: a library this process had mapped would crash it when truncated under it
    code = (f"from lftorch.kernels import build; build.__file__ = {str(tmp_path / 'build.py')!r}; "
            f"assert build.load('tiny').lftorch_answer() == 42")
    run = lambda: subprocess.run([os.sys.executable, "-c", code], capture_output=True, text=True,  # noqa: E731
                                 env={**os.environ, "LFTORCH_CACHE": str(tiny)})
    assert run().returncode == 0
    library = next(tiny.glob("tiny-*.so"))
    assert library.stat().st_mode & 0o777 == 0o644 and build._sidecar(library).stat().st_mode & 0o777 == 0o644
    size = library.stat().st_size
    with open(library, "r+b") as fh:  # truncated, as by a full disk or a killed copy: loading it would SIGBUS
        fh.truncate(size // 2)
    proc = run()
    assert proc.returncode == 0, proc.stderr  # a crash would be -7 (SIGBUS)
    assert library.stat().st_size == size and build._intact(library)
    build._sidecar(library).write_text("12 0000\n")  # a checksum that does not match: rebuilt, not loaded
    assert not build._intact(library)
    assert build.load("tiny").lftorch_answer() == 42 and build._intact(library)


def test_stale_temporaries_are_removed_and_fresh_ones_kept(tiny):
    tiny.mkdir(parents=True)
    stem = f"tiny-{build.vector_path()}"
    stale, recent = tiny / f".{stem}-x-abc.tmp", tiny / f".{stem}-x-def.tmp"
    for path in (stale, recent):
        path.write_bytes(b"half a library")
    old = time.time() - 2 * build._STALE_SECONDS
    os.utime(stale, (old, old))
    build._remove_stale(tiny, "tiny")
    assert not stale.exists() and recent.exists()
    os.utime(recent, (old, old))
    assert build.load("tiny") is not None  # a build sweeps its own name's leftovers
    assert [p.name for p in tiny.iterdir() if p.name.endswith(".tmp")] == []


@pytest.mark.skipif(os.getuid() != 0, reason="giving a file to another user needs root")
def test_a_library_owned_by_another_user_is_never_loaded(tiny):
    assert build.load("tiny") is not None
    library = next(tiny.glob("tiny-*.so"))
    os.chown(library, 65534, 65534)  # nobody's
    build.load.cache_clear()
    lib = build.load("tiny")
    assert lib is not None and lib._name != str(library) and lib._name.endswith(f"-u{os.getuid()}.so")
    assert library.stat().st_uid == 65534  # left alone


def test_a_slow_first_build_says_so(tiny, monkeypatch, capfd):
    monkeypatch.setattr(build, "_PROGRESS_SECONDS", 0.0)
    assert build.load("tiny") is not None
    err = capfd.readouterr().err
    assert "building the fast kernel, once" in err and "built in" in err
    build.load.cache_clear()
    assert build.load("tiny") is not None and "building" not in capfd.readouterr().err  # cached: silent


def test_the_rules_are_one_definition_for_numpy_and_torch():
    """taps.cubic (the one Keys kernel) gives the same weights on numpy arrays (tables.cpp's formulation) and
    torch tensors (for the graph builders), and sums to 1 over its 4 taps; the constants are those tables.cpp gets."""
    import numpy as np

    from lftorch.kernels import taps

    frac = np.linspace(0, 1, 101)
    offsets = np.array(taps.tap_offsets("bicubic"), dtype=np.float64)
    weights = taps.cubic(frac[:, None] - offsets)
    np.testing.assert_allclose(weights.sum(1), 1.0, atol=1e-12)
    assert torch.equal(taps.cubic(torch.from_numpy(frac[:, None] - offsets)), torch.from_numpy(weights))
    assert len(taps.tap_offsets("bilinear")) == taps.TAPS_PER_AXIS["bilinear"] and taps.CUBIC_A == -0.75
    pieces = np.stack([taps.keys_far(frac + 1), taps.keys_near(frac), taps.keys_near(1 - frac),
                       taps.keys_far(2 - frac)], -1)  # the branch-free form a graph may use
    assert np.array_equal(pieces, weights)
    # tables.cpp indexes the taps per axis it receives by mode code: the codes follow taps.py's modes
    assert [m for m, code in sorted(fused._MODES.items(), key=lambda kv: kv[1])] == list(taps.TAPS_PER_AXIS)


def test_a_header_beside_the_sources_is_part_of_every_kernel_s_cache_key(tmp_path):
    source = tmp_path / "kernel.cpp"
    source.write_text('#include "c_abi.h"\n')
    (tmp_path / "c_abi.h").write_text("// one\n")
    before = build._key(source, "g++ 12", ("-O2",))
    assert build._key(source, "g++ 12", ("-O2",)) == before
    (tmp_path / "c_abi.h").write_text("// two\n")  # an edited header: every kernel that includes it is rebuilt
    assert build._key(source, "g++ 12", ("-O2",)) != before
    assert build._key(source, "g++ 12", ("-O3",)) != build._key(source, "g++ 12", ("-O2",))

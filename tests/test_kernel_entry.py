"""lftorch.kernels.entry: a library declared from its table of entry points, and the status/message convention,
on a toy kernel built for the test (so that every status can be asked for)."""

import ctypes
import warnings

import pytest

from lftorch.kernels import build, entry

TOY = r"""
#include <cstdint>
#include <cstdio>
struct Toy { int64_t size; int32_t status; };
extern "C" int lftorch_toy(const Toy* call, char* message, int64_t bytes) {
    std::snprintf(message, static_cast<size_t>(bytes), "it saw a call of %lld bytes",
                  static_cast<long long>(call->size));
    return call->status;
}
"""


class _Toy(ctypes.Structure):
    _fields_ = [("size", ctypes.c_int64), ("status", ctypes.c_int32)]


class _Other(ctypes.Structure):
    _fields_ = [("size", ctypes.c_int64)]


@pytest.fixture
def kernels_here(monkeypatch, tmp_path):
    """``build`` compiles the sources of ``tmp_path`` into a cache of its own; its cache is cleared after."""
    if build._compiler() is None:
        pytest.skip("no C++ compiler here")
    monkeypatch.setattr(build, "__file__", str(tmp_path / "build.py"))
    monkeypatch.setenv("LFTORCH_CACHE", str(tmp_path / "cache"))
    build.load.cache_clear()
    yield tmp_path
    build.load.cache_clear()


def test_a_library_is_loaded_once_with_its_table_declared_and_invoke_reads_every_status(kernels_here):
    (kernels_here / "toy.cpp").write_text(TOY)
    toy = entry.library("toy", {"lftorch_toy": entry.takes(_Toy)})
    lib = toy()
    assert lib is not None and toy() is lib  # once per process
    with pytest.raises(ctypes.ArgumentError):  # the table's argtypes are declared: another struct is refused
        entry.invoke(lib.lftorch_toy, _Other(), "toy")
    seen = f"it saw a call of {ctypes.sizeof(_Toy)} bytes"  # invoke sets the size field the C++ code checks
    for status in (0, 1, 2):
        assert entry.invoke(lib.lftorch_toy, _Toy(0, status), "toy") == status
    with pytest.raises(MemoryError, match=f"^toy: {seen}$"):
        entry.invoke(lib.lftorch_toy, _Toy(0, 3), "toy")
    with pytest.raises(RuntimeError, match=f"^toy failed: {seen}$"):
        entry.invoke(lib.lftorch_toy, _Toy(0, 4), "toy")
    with pytest.raises(RuntimeError, match="^toy: the compiled library does not match the Python that calls it "
                                           r"\(rebuild it: remove lftorch.kernels.build cache files\)$"):
        entry.invoke(lib.lftorch_toy, _Toy(0, 5), "toy")
    build.load.cache_clear()  # a cleared cache loads it again, and the new handle is declared too
    again = toy()
    assert again is not lib and again.lftorch_toy.argtypes == entry.takes(_Toy)[0]


def test_a_library_that_does_not_build_is_none_with_one_warning(kernels_here):
    (kernels_here / "broken.cpp").write_text("this is not C++\n")
    broken = entry.library("broken", {"lftorch_broken": entry.takes(_Toy)})
    with pytest.warns(build.KernelUnavailableWarning, match="kernel 'broken' is unavailable .*failed on broken.cpp"):
        assert broken() is None
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # remembered: no second build, no second warning
        assert broken() is None


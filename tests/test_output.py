"""The fused kernel's fresh outputs (lftorch/kernels/output.py): ordinary torch tensors the caller owns, freed when
they die, in huge pages where the system allows, and the same values as a result written into a kept buffer."""

import ctypes
import mmap
import pickle
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from lftorch import Frame, translate
from lftorch.kernels import fused, output
from lftorch.translation import PLANS

pytestmark = pytest.mark.skipif(not fused.available(), reason="the fused kernel is not built here")

# 8 light fields of 594² rays, 3 channels: a 34 MB output, above glibc's largest mmap threshold (32 MiB), so fresh
# memory on every call (the kernel's threads map it up front from 8 MiB)
FRAME = Frame(hogels=66, directions=9, fov_deg=30, size=4.0)
BIG = (8, 3, *FRAME.image_shape)


def _lf(shape=BIG, seed=0):
    return torch.rand(shape, generator=torch.Generator().manual_seed(seed))


def _moved(lf):
    return translate(lf, FRAME, FRAME.replace(z=0.2))


def _status_kb(key: str) -> int:
    with open("/proc/self/status") as fh:
        return next(int(line.split()[1]) for line in fh if line.startswith(key))


def _vm_flags(address: int) -> list[str]:
    """The ``VmFlags`` of the mapping that holds ``address`` (``/proc/self/smaps``)."""
    inside = False
    with open("/proc/self/smaps") as fh:
        for line in fh:
            head = line.split()[0]
            if "-" in head and not head.endswith(":"):
                low, high = (int(a, 16) for a in head.split("-"))
                inside = low <= address < high
            elif inside and head == "VmFlags:":
                return line.split()[1:]
    raise AssertionError(f"no mapping holds {address:#x}")


@pytest.mark.parametrize("shape,dtype", [((3, 1000, 1000), torch.float32), ((2, 700, 900), torch.float64),
                                         ((5,), torch.bfloat16), ((0, 4), torch.float16)])
def test_a_new_output_is_an_ordinary_tensor_of_torch(shape, dtype):
    out, _ = output.new_output(shape, dtype)
    assert out.shape == shape and out.dtype == dtype and out.is_contiguous() and out.device.type == "cpu"
    assert out.untyped_storage().nbytes() == out.nbytes and out.storage_offset() == 0
    out.resize_(7, 3)  # torch's own allocation: resizable
    assert out.shape == (7, 3)


def _in_a_fresh_process(check: str) -> None:
    """Run this module's function ``check`` in a new Python process: whether an allocation is fresh memory depends on
    the allocator's state, which the tests before change (in the full suite a 40 MB ``torch.empty`` came back with
    its pages already mapped, which ``new_output`` rightly reported); a fresh process starts from the defaults."""
    here = Path(__file__).parent
    proc = subprocess.run([sys.executable, "-c", f"import sys; sys.path.insert(0, {str(here)!r}); "
                           f"import test_output; test_output.{check}()"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def _untouched_large_output_is_advised_huge_pages():
    out, untouched = output.new_output((40 << 20,), torch.uint8)  # above glibc's mmap threshold: fresh memory
    inner = -(-out.data_ptr() // (2 << 20)) * (2 << 20)
    assert untouched and "hg" in _vm_flags(inner)  # MADV_HUGEPAGE on its whole 2 MiB pages


@pytest.mark.skipif(not output.huge_pages_available(), reason="transparent huge pages are not on request here")
def test_an_untouched_large_output_is_advised_huge_pages():
    _in_a_fresh_process("_untouched_large_output_is_advised_huge_pages")


class _FakeLibc:
    """A C library whose ``mincore`` reports the first ``mapped_pages`` pages asked about as mapped and the rest as
    untouched, and whose ``madvise`` counts its calls and returns ``status``."""

    def __init__(self, status: int = 0, mapped_pages: int = 0):
        self.status, self.mapped_pages, self.calls = status, mapped_pages, []

    def madvise(self, address, length, advice):
        self.calls.append((address, length, advice))
        return self.status

    def mincore(self, address, length, vector):
        pages = length // mmap.PAGESIZE
        mapped = min(self.mapped_pages, pages)
        ctypes.memmove(vector, bytes([1] * mapped + [0] * (pages - mapped)), pages)
        return 0


def test_only_whole_huge_pages_inside_the_output_are_advised(monkeypatch):
    libc = _FakeLibc()
    monkeypatch.setattr(output, "_state", {"libc": libc, "advise": True})
    small, untouched = output.new_output((100_000,), torch.float32)  # 400 kB: no whole 2 MiB page inside
    assert untouched and not libc.calls
    big, _ = output.new_output((5 << 20,), torch.float32)
    ((address, length, advice),) = libc.calls
    huge = 2 << 20
    assert advice == mmap.MADV_HUGEPAGE and address % huge == 0 and length % huge == 0 and length >= 8 * huge
    assert big.data_ptr() <= address < big.data_ptr() + huge and address + length <= big.data_ptr() + big.nbytes


def test_memory_mapped_in_part_counts_as_untouched_and_mapped_in_whole_does_not(monkeypatch):
    shape = (5 << 20,)  # 20 MiB: 5120 pages
    partly = _FakeLibc(mapped_pages=3)  # what a temporary freed just before left mapped at its start
    monkeypatch.setattr(output, "_state", {"libc": partly, "advise": True})
    assert output.new_output(shape, torch.float32)[1] and len(partly.calls) == 1
    wholly = _FakeLibc(mapped_pages=10**6)  # memory the allocator reused
    monkeypatch.setattr(output, "_state", {"libc": wholly, "advise": True})
    assert not output.new_output(shape, torch.float32)[1] and not wholly.calls


@pytest.mark.skipif(output._libc() is None, reason="mincore is Linux's")
def test_residency_is_what_mincore_says():
    region = mmap.mmap(-1, 4 * mmap.PAGESIZE)
    address = ctypes.addressof(ctypes.c_char.from_buffer(region))
    assert output._residency(output._libc(), address, address + 4 * mmap.PAGESIZE) == bytes(4)
    region[2 * mmap.PAGESIZE] = 1  # the first write maps the page
    assert output._residency(output._libc(), address, address + 4 * mmap.PAGESIZE) == bytes([0, 0, 1, 0])
    del address
    region.close()


def test_drop_in_outputs_equal_a_kept_buffer_in_every_dtype():
    _in_a_fresh_process("_drop_in_outputs_equal_a_kept_buffer_in_every_dtype")


def _drop_in_outputs_equal_a_kept_buffer_in_every_dtype():
    assert output.new_output(BIG, torch.float32)[1]  # untouched memory: the kernel maps it up front
    for dtype in (torch.float32, torch.float64, torch.float16, torch.bfloat16):
        lf = _lf().to(dtype)
        kept = torch.full(BIG, float("nan"), dtype=dtype)
        assert torch.equal(_moved(lf), translate(lf, FRAME, FRAME.replace(z=0.2), out=kept))
        PLANS.clear()  # and when planned afresh
        assert torch.equal(_moved(lf), kept)


def test_fresh_outputs_are_freed_when_they_die():
    lf = _lf()
    first = _moved(lf)
    del first
    before = _status_kb("VmRSS")
    for _ in range(40):  # 40 × 34 MB: kept, they would add 1.4 GB
        out = _moved(lf)
        del out
    assert _status_kb("VmRSS") - before < 3 * 34 * 2**10  # (a few outputs' worth of slack for the allocator)


def test_fresh_outputs_take_part_in_autograd_pickle_and_share():
    lf = _lf()
    out = _moved(lf)
    weight = torch.rand(BIG, requires_grad=True)
    (out * weight).sum().backward()
    assert torch.equal(weight.grad, out)
    assert torch.equal(pickle.loads(pickle.dumps(out)), out)
    expected = out.clone()
    assert out.share_memory_().is_shared() and torch.equal(out, expected)


class _Moved(torch.utils.data.Dataset):
    def __len__(self):
        return 2

    def __getitem__(self, index):
        return _moved(_lf(seed=index))


def test_fresh_outputs_come_back_from_dataloader_workers():
    loader = torch.utils.data.DataLoader(_Moved(), batch_size=None, num_workers=1)
    for index, got in enumerate(loader):
        assert torch.equal(got, _moved(_lf(seed=index)))


def test_where_the_system_cannot_it_falls_back_to_torch_empty(monkeypatch):
    lf = _lf()
    expected = _moved(lf)
    monkeypatch.setattr(output, "_state", {"libc": None, "advise": False})  # not Linux
    out, untouched = output.new_output(BIG, torch.float32)
    assert untouched and out.shape == BIG
    assert torch.equal(_moved(lf), expected)
    refusing = _FakeLibc(status=-1)
    monkeypatch.setattr(output, "_state", {"libc": refusing, "advise": True})  # madvise refused: asked once
    for _ in range(3):
        assert torch.equal(_moved(lf), expected)
    assert len(refusing.calls) == 1 and not output.huge_pages_available()

"""The kernels' fresh outputs: ``torch.empty``, with a large one's untouched pages asked for as huge pages.

A fresh output of tens of MB is memory the operating system has not mapped yet: every 4 KiB page faults on its
first write and is zeroed then, which costs more than the kernel's own work (on the 2-core EPYC VM the bench runs
on, ~1.8 µs a page, 2.6 GB/s; a 127 MB batch spent 40 % of its drop-in call there). Transparent huge pages cut the
faults 512-fold, and the kernel's threads map the output together before writing it (``fresh``): in 2 MiB pages the
zeroing then runs at several GB/s per thread.

:func:`new_output` therefore allocates with ``torch.empty`` — an ordinary tensor of torch's own allocator that the
caller owns (freed when it dies, resizable, picklable, shareable) — and, where its memory is still untouched,
asks ``madvise(MADV_HUGEPAGE)`` for the 2 MiB-aligned pages inside it (the partial pages at its ends stay small).
Nothing changes where that cannot help or cannot be done: outputs smaller than a huge page, memory the allocator
reused (every page already mapped: ``mincore``), a kernel with transparent huge pages off (``never``) or on for everything
(``always``), a refused ``madvise``, or a system other than Linux.

Torch's own ``THP_MEM_ALLOC_ENABLE=1`` (``c10/core/impl/alloc_cpu.cpp``) advises every CPU allocation of 2 MiB or
more in the same way, but it is read once, at torch's first allocation, and holds for the whole process: a library
can neither set it after ``import torch`` nor impose it on its users' other tensors. Where it is set, this advice is
redundant and harmless.
"""

from __future__ import annotations

import ctypes
import mmap
import sys

import torch
from torch import Tensor

__all__ = ["new_output", "huge_pages_available"]

_HUGE_PAGE = 2 << 20  # the PMD size of x86-64 and (4 KiB base pages) arm64
_PAGE = mmap.PAGESIZE
_THP_SETTING = "/sys/kernel/mm/transparent_hugepage/enabled"
_RESIDENT_BIT = bytes(b & 1 for b in range(256))  # mincore's bit 0; the others are reserved

# "libc": the C library (madvise, mincore) or None off Linux; "advise": whether to ask. No lock: working it out twice
# in two threads gives the same answer, and one item set is atomic (nor can a fork leave a lock held in the child).
_state: dict = {}


def _libc():
    """The C library with ``madvise`` and ``mincore`` (Linux), else ``None``; and whether to ask for huge pages:
    transparent huge pages set to ``madvise`` (``always`` maps them anyway, ``never`` refuses them). Decided once per
    process, and the asking stopped where ``madvise`` refuses it."""
    if "libc" not in _state:
        libc, advise = _load_libc()
        _state["advise"] = advise  # first: "libc" present means both are
        _state["libc"] = libc
    return _state["libc"]


def _load_libc():
    if not sys.platform.startswith("linux") or not hasattr(mmap, "MADV_HUGEPAGE"):
        return None, False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.madvise.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
        libc.mincore.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_char_p]
    except (OSError, AttributeError):
        return None, False
    try:
        with open(_THP_SETTING) as fh:
            return libc, "[madvise]" in fh.read()
    except OSError:  # a kernel without transparent huge pages
        return libc, False


def huge_pages_available() -> bool:
    """Whether :func:`new_output` asks for huge pages here (Linux, transparent huge pages set to ``madvise``, and no
    ``madvise`` refused so far in this process)."""
    return _libc() is not None and _state["advise"]


def _residency(libc, first: int, last: int) -> bytes | None:
    """Per page of ``[first, last)`` (page-aligned addresses), 1 where it is mapped (resident) and 0 where it is not
    (``mincore``); ``None`` where that cannot be told."""
    vector = ctypes.create_string_buffer((last - first) // _PAGE)
    if libc.mincore(first, last - first, vector) != 0:
        return None
    return vector.raw.translate(_RESIDENT_BIT)


def new_output(shape: tuple[int, ...], dtype: torch.dtype) -> tuple[Tensor, bool]:
    """A new uninitialised contiguous CPU tensor of ``shape`` and ``dtype`` for a kernel to write, and whether some
    of its memory is untouched (the kernel's ``fresh``: its threads then map the pages up front). That is judged
    page by page (``mincore``: the allocator may hand out memory of which only a part was used before); where it
    cannot be (off Linux), every output counts as untouched.

    As ``torch.empty(shape, dtype=dtype)``, with the whole 2 MiB pages inside an output that has untouched pages
    advised as transparent huge pages where the system allows it (see the module's docstring; the pages already
    mapped stay as they are)."""
    out = torch.empty(shape, dtype=dtype)
    libc = _libc()
    if libc is None:
        return out, True
    start, stop = out.data_ptr(), out.data_ptr() + out.nbytes
    first, last = -(-start // _PAGE) * _PAGE, stop // _PAGE * _PAGE
    if last <= first:  # not a whole page: nothing to map up front
        return out, False
    resident = _residency(libc, first, last)
    if resident is None:
        return out, True
    if 0 not in resident:  # memory the allocator reused, mapped already
        return out, False
    begin, end = -(-start // _HUGE_PAGE) * _HUGE_PAGE, stop // _HUGE_PAGE * _HUGE_PAGE
    if huge_pages_available() and end > begin and libc.madvise(begin, end - begin, mmap.MADV_HUGEPAGE) != 0:
        _state["advise"] = False  # refused (a kernel built without them, a sandbox): not asked again in this process
    return out, True

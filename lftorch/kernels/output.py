"""The fused kernel's fresh outputs: ``torch.empty``, with a large one's untouched pages asked for as huge pages.

A fresh output of tens of MB is memory the operating system has not mapped yet: every 4 KiB page faults on its
first write and is zeroed then, which costs more than the kernel's own work (on the 2-core EPYC VM the bench runs
on, ~1.8 µs a page, 2.6 GB/s; a 127 MB batch spent 40 % of its drop-in call there). Transparent huge pages cut the
faults 512-fold, and the kernel's threads map the output together before writing it (``fresh``): in 2 MiB pages the
zeroing then runs at several GB/s per thread.

:func:`new_output` therefore allocates with ``torch.empty`` — an ordinary tensor of torch's own allocator that the
caller owns (freed when it dies, resizable, picklable, shareable) — and, where its memory is still untouched,
asks ``madvise(MADV_HUGEPAGE)`` for the 2 MiB-aligned pages inside it (the partial pages at its ends stay small).
Nothing changes where that cannot help or cannot be done: outputs smaller than a huge page, memory the allocator
reused (already mapped: ``mincore``), a kernel with transparent huge pages off (``never``) or on for everything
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


def _untouched(libc, page: int) -> bool:
    """Whether the page at address ``page`` is not mapped yet (``mincore``: not resident)."""
    resident = ctypes.create_string_buffer(1)
    return libc.mincore(page, _PAGE, resident) == 0 and not resident.raw[0] & 1


def new_output(shape: tuple[int, ...], dtype: torch.dtype) -> tuple[Tensor, bool]:
    """A new uninitialised contiguous CPU tensor of ``shape`` and ``dtype`` for a kernel to write, and whether its
    memory is untouched (the kernel's ``fresh``: its threads then map the pages up front). That is judged by its
    first whole page (``mincore``); off Linux, where it cannot be, every output counts as untouched.

    As ``torch.empty(shape, dtype=dtype)``, with the whole 2 MiB pages inside an untouched output advised as
    transparent huge pages where the system allows it (see the module's docstring)."""
    out = torch.empty(shape, dtype=dtype)
    libc = _libc()
    if libc is None:
        return out, True
    start, stop = out.data_ptr(), out.data_ptr() + out.nbytes
    page = -(-start // _PAGE) * _PAGE
    if page + _PAGE > stop or not _untouched(libc, page):  # reused memory, or not a page of it
        return out, False
    begin, end = -(-start // _HUGE_PAGE) * _HUGE_PAGE, stop // _HUGE_PAGE * _HUGE_PAGE
    if huge_pages_available() and end > begin and libc.madvise(begin, end - begin, mmap.MADV_HUGEPAGE) != 0:
        _state["advise"] = False  # refused (a kernel built without them, a sandbox): not asked again in this process
    return out, True

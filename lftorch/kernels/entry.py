"""How Python reaches a C++ kernel: its library with its entry points declared, and the call of one entry point.

Each kernel module declares its library once, as a table of entry points (:func:`library`); the function that
returns loads it through :func:`~lftorch.kernels.build.load` — built and loaded once per process, ``None`` with one
:class:`~lftorch.kernels.build.KernelUnavailableWarning` where it cannot be built — and declares the table's
``argtypes``/``restype`` the first time it sees that library. Most entry points take one call struct and report
through a status and a message (``int f(const Call*, char* message, int64_t bytes)``, :func:`takes`);
:func:`invoke` runs one and turns its C++ errors into Python ones.

No lock is taken (a forked child never waits on one its parent held): two threads that load a library at once each
get it declared, the flag that says so set only once every entry point is.
"""

from __future__ import annotations

import ctypes
import threading
from typing import Callable, Mapping, Sequence

from .build import load

__all__ = ["Signature", "library", "takes", "invoke"]

Signature = tuple[Sequence[type], type | None]  # an entry point's argtypes and restype

_MESSAGE_BYTES = 512

# each thread's message buffer, made at its first invoke and kept (a ctypes.create_string_buffer per call costs an
# allocation and an audit event); an entry point writes it only on an error, and invoke empties it again once read
_messages = threading.local()


def takes(call: type[ctypes.Structure]) -> Signature:
    """The signature of an entry point that takes one ``call`` struct, a message buffer and its size, and returns a
    status: the convention :func:`invoke` calls."""
    return [ctypes.POINTER(call), ctypes.c_char_p, ctypes.c_int64], ctypes.c_int


def library(name: str, entries: Mapping[str, Signature]) -> Callable[[], ctypes.CDLL | None]:
    """The function that returns the library built from ``<name>.cpp`` (``None`` where it cannot be built), with
    the ``entries`` (entry point name → :data:`Signature`) declared. It costs a cache lookup once the library is
    loaded, and follows :func:`~lftorch.kernels.build.load`'s cache (a cleared one loads the library again)."""

    def get() -> ctypes.CDLL | None:
        lib = load(name)
        if lib is not None and not getattr(lib, "_lftorch_ready", False):
            for entry, (argtypes, restype) in entries.items():
                function = getattr(lib, entry)
                function.argtypes, function.restype = list(argtypes), restype
            lib._lftorch_ready = True  # (after every entry point: a thread that sees it sees them all declared)
        return lib

    get.__qualname__ = get.__name__ = f"{name}_library"
    get.__doc__ = f"The library of ``{name}.cpp`` with its entry points declared; ``None`` where it cannot be built."
    return get


def invoke(function, call: ctypes.Structure, what: str) -> int:
    """Run the entry point ``function`` (of :func:`takes`'s signature) on ``call``, its ``size`` field set; returns
    the status, its C++ errors raised as Python ones (never an abort): ``MemoryError`` for an allocation that failed,
    ``RuntimeError`` for another error or a library built for other structs. ``what`` names the kernel in them."""
    call.size = ctypes.sizeof(call)
    message = getattr(_messages, "buffer", None)
    if message is None:
        message = _messages.buffer = ctypes.create_string_buffer(_MESSAGE_BYTES)
    status = function(ctypes.byref(call), message, _MESSAGE_BYTES)
    if status in (3, 4):
        text, message[0] = message.value.decode(errors="replace"), b"\0"  # (no message left for the next call)
        raise MemoryError(f"{what}: {text}") if status == 3 else RuntimeError(f"{what} failed: {text}")
    if status == 5:
        raise RuntimeError(f"{what}: the compiled library does not match the Python that calls it (rebuild it: "
                           f"remove {load.__module__} cache files)")
    return status

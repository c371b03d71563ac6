"""A small cache of frame-translation plans, by everything a plan depends on: the frames, Δz's values, the mode, the
kernel, the dtype and the window rule (``crop``).

A plan (:class:`~lftorch.translation.SamplingPlan`: the source positions, the fused kernel's tables or the
``grid_sample`` grids) costs about a millisecond to build — as much as the kernel's whole run on Table 5.1 at half
scale — and is a pure function of those; calls that repeat them reuse it. :class:`~lftorch.FrameTranslation` keeps
one cache per module; :func:`~lftorch.translate` shares one per process (:data:`lftorch.translation.PLANS`), as
torch keeps its cuFFT plans.

A cache is thread-safe (its entries change under a lock; a plan is built outside it, so threads that miss at once
each build a correct one; a forked child, a DataLoader worker, gets a fresh lock even where another thread held it
at the fork), owns its Δz (each plan is built on a copy, so a caller changing its tensor afterwards
changes nothing kept), keeps at most ``size`` plans and ``max_bytes`` of their tensors and tables (the least
recently used go first; a plan larger than that is built and not kept), and is pickled or copied empty.
"""

from __future__ import annotations

import collections
import os
import threading
import weakref
from typing import Callable

import numpy as np
import torch
from torch import Tensor

from .checks import values_visible

__all__ = ["PlanCache", "plan_bytes"]


def plan_bytes(value) -> int:
    """The bytes of the tensors and numpy arrays that ``value`` (a plan, its tables, a tuple of them) holds."""
    if value is None or isinstance(value, (str, int, float)):  # first: isinstance(_, Tensor) is slow
        return 0
    if isinstance(value, (tuple, list)):
        return sum(map(plan_bytes, value))
    fields = getattr(type(value), "__dataclass_fields__", None)  # a dataclass: its fields' bytes
    if fields is not None:
        return sum(plan_bytes(getattr(value, name)) for name in fields)
    return value.nbytes if isinstance(value, (np.ndarray, Tensor)) else 0


_CACHES: weakref.WeakSet = weakref.WeakSet()  # every cache, for the fork hook below


def _after_fork_in_child() -> None:
    for cache in list(_CACHES):
        cache._lock = threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork_in_child)


class PlanCache:
    """Plans kept for repeated calls (see the module's docstring).

    Args:
        planner: builds a plan, with :func:`~lftorch.translation.plan_translation`'s signature.
        size: the most plans kept.
        max_bytes: the most bytes of plans kept (:func:`plan_bytes`); ``None``: no limit besides ``size``.
    """

    def __init__(self, planner: Callable, size: int, max_bytes: int | None = None):
        if isinstance(size, bool) or not isinstance(size, int) or size < 0:
            raise ValueError(f"size must be a non-negative integer, got {size!r}")
        self.planner, self.size, self.max_bytes = planner, size, max_bytes
        self._plans: collections.OrderedDict = collections.OrderedDict()  # key -> (plan, bytes)
        self._lock = threading.Lock()
        _CACHES.add(self)

    def __getstate__(self) -> dict:  # pickled or copied without its lock and its plans (rebuilt on first use)
        return {"planner": self.planner, "size": self.size, "max_bytes": self.max_bytes}

    def __setstate__(self, state: dict) -> None:
        self.__init__(**state)

    def __len__(self) -> int:
        return len(self._plans)

    def values(self) -> list:
        """The plans kept, least recently used first."""
        with self._lock:
            return [plan for plan, _ in self._plans.values()]

    def clear(self) -> None:
        with self._lock:
            self._plans.clear()

    def plan(self, src, dst, dz: Tensor, mode: str, *, kernel: str, dtype: torch.dtype, crop: bool = True,
             values: tuple[float, ...] | None = None):
        """The planner's plan for these arguments (``dz``: float64 ``(B,)``), kept for the next call with the same
        frames, Δz values, mode, kernel, dtype and ``crop``. Planned afresh and not kept where ``dz`` needs a
        gradient, is not on the CPU, inside ``torch.compile``, or in ``torch.inference_mode`` (its tensors could
        not be saved for a later call's backward).

        ``values``: ``dz``'s values as Python floats (:func:`~lftorch.checks.checked_dz`'s, one per element or one
        for all), where the caller has read them already; by default read here. The plans are kept by those values,
        compared as numbers: the key holds floats of its own, never a view of the caller's tensor."""
        if (not values_visible() or dz.device.type != "cpu" or (torch.is_grad_enabled() and dz.requires_grad)
                or torch.is_inference_mode_enabled()):  # (values_visible first: the rest breaks a compiled graph)
            return self.planner(src, dst, dz, mode, kernel=kernel, dtype=dtype, crop=crop)
        if values is None:
            values = tuple(dz.detach().tolist())
        if values and values.count(values[0]) == len(values):  # one Δz for all: one plan for every batch size
            values = values[:1]
        key = (src, dst, mode, kernel, dtype, crop, values)
        with self._lock:
            entry = self._plans.get(key)
            if entry is not None:
                self._plans.move_to_end(key)
                return entry[0]
        # planned outside the lock; on a copy of Δz, so that the kept plan never sees the caller change its tensor
        plan = self.planner(src, dst, dz.clone(), mode, kernel=kernel, dtype=dtype, crop=crop)
        size = plan_bytes(plan)
        if self.size == 0 or (self.max_bytes is not None and size > self.max_bytes):
            return plan
        with self._lock:
            self._plans[key] = (plan, size)
            self._plans.move_to_end(key)
            while len(self._plans) > self.size or (self.max_bytes is not None and sum(
                    n for _, n in self._plans.values()) > self.max_bytes):
                self._plans.popitem(last=False)
        return plan

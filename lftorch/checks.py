"""Input checks of the translation functions, in one place: each raises an error that says what it got.

Checks that need a tensor's values (``dz`` finite, off a convergence plane) read them back to the host; they are
skipped inside ``torch.compile`` and ONNX tracing, where the graph must not depend on values.
"""

from __future__ import annotations

import math
from typing import Callable

import torch
from torch import Tensor

from .frame import Frame

__all__ = ["MODES", "MAX_ANTIALIAS", "check_mode", "check_antialias", "check_light_field", "check_dz", "checked_dz",
           "check_out", "check_memory", "values_visible", "has_internal_overlap"]

MODES = ("nearest", "bilinear", "bicubic")
# Supersampling beyond 16×16 rays per axis (65536 per output sample) buys nothing a smaller factor does not.
MAX_ANTIALIAS = 16
# Below this estimate a call is not checked against the available memory (no /proc read in training loops).
_UNCHECKED_BYTES = 256 * 2**20


def values_visible() -> bool:
    """Whether tensor values may be read back here: not while ``torch.compile`` or the ONNX tracer builds a graph."""
    return not (torch.jit.is_tracing() or torch.compiler.is_compiling())


def check_mode(mode: str) -> None:
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")


def check_antialias(antialias: int) -> None:
    if isinstance(antialias, bool) or not isinstance(antialias, int) or not 1 <= antialias <= MAX_ANTIALIAS:
        raise ValueError(f"antialias must be an integer >= 1 and at most {MAX_ANTIALIAS}, got {antialias!r}")


def check_light_field(lf: Tensor, frame: Frame) -> None:
    """``lf`` is a floating-point integral image of ``frame``: ``(B, C, Ny·Ay, Nx·Ax)`` or ``(C, Ny·Ay, Nx·Ax)``."""
    if not isinstance(lf, Tensor):
        raise TypeError(f"lf must be a torch.Tensor, got {type(lf).__name__}")
    if lf.ndim not in (3, 4):
        raise ValueError(f"lf must be an integral image (B, C, H, W) or (C, H, W), got shape {tuple(lf.shape)}")
    if not lf.is_floating_point():
        raise TypeError(f"lf must be a floating-point tensor, got {lf.dtype}")
    if tuple(lf.shape[-2:]) != frame.image_shape:
        (nx, ny), (ax, ay) = frame.hogels, frame.directions
        raise ValueError(
            f"lf has shape {tuple(lf.shape)}, but the source {frame.describe()} needs (..., {ny * ay}, {nx * ax}) "
            f"= (hogels_y·directions_y, hogels_x·directions_x)"
        )


def check_dz(dz: Tensor | float | None, src: Frame, dst: Frame, batch: int, device) -> Tensor:
    """Δz per sample as a float64 tensor ``(B,)`` of its own (``dst.z - src.z`` where ``dz`` is None); finite, and
    not putting ``dst`` on its own convergence plane.

    A Python or numpy number (or sequence) becomes float64 as it is, never rounded through float32; a tensor of any
    real dtype is promoted to float64, which is exact for float16, bfloat16 and float32 (gradients flow through the
    promotion). A bool, a complex or a non-numeric ``dz`` is refused. The result never shares memory with ``dz``: a
    plan kept with it does not change when the caller's tensor does."""
    return checked_dz(dz, src, dst, batch, device)[0]


def checked_dz(dz: Tensor | float | None, src: Frame, dst: Frame, batch: int, device,
               copy: bool = True) -> tuple[Tensor, tuple[float, ...] | None]:
    """:func:`check_dz`, and the values of the ``(B,)`` tensor it returns as Python floats (``B`` of them), or
    ``None`` where values are not visible (:func:`values_visible`): what a plan cache keys its plans by without
    reading the tensor again. ``copy=False``: a float64 tensor ``dz`` on ``device`` is returned as it is
    (or expanded), not copied, for a caller whose plan cache keeps copies of its own."""
    if dz is None:
        value = dst.z - src.z
        return (torch.full((batch,), value, dtype=torch.float64, device=device),
                (value,) * batch if values_visible() else None)
    if isinstance(dz, bool) or (isinstance(dz, Tensor) and dz.dtype == torch.bool):
        raise TypeError(f"dz must be a real number or a tensor of them, got the bool {dz!r}")
    if isinstance(dz, Tensor):
        if dz.is_complex():
            raise TypeError(f"dz must be real, got a {dz.dtype} tensor")
        dz = dz.to(device=device, dtype=torch.float64, copy=copy)
    else:
        try:
            dz = torch.tensor(dz, dtype=torch.float64, device=device)
        except (TypeError, ValueError, RuntimeError) as exc:
            raise TypeError(f"dz must be a real number or a tensor of them, got {type(dz).__name__} {dz!r}") from exc
    if dz.ndim > 1 or (dz.ndim == 1 and dz.shape[0] not in (1, batch)):
        raise ValueError(f"dz must be a scalar or a tensor of shape ({batch},) (one Δz per sample), "
                         f"got shape {tuple(dz.shape)}")
    values = None
    if values_visible():  # as Python floats: float64 arithmetic as torch's, without a tensor op per test
        values = dz.detach().tolist()
        values = tuple(values) if dz.ndim else (values,)
        if not all(map(math.isfinite, values)):
            raise ValueError(f"dz must be finite, got {dz.detach().cpu().tolist()}")
        for plane in (zc for zc in dst.convergence_z if zc is not None):  # per axis: a general frame has one each
            if any(src.z + v == plane for v in values):
                raise ValueError(f"dz = {dz.detach().cpu().tolist()} puts {dst.describe()} on its own convergence "
                                 f"plane z = {plane:g}, where its rays are undefined")
    if dz.shape == (batch,):
        return dz, values
    return dz.expand(batch), (None if values is None else values * batch)  # one value per sample, as the tensor


def has_internal_overlap(t: Tensor) -> bool:
    """Whether two elements of ``t`` may share memory, as in a broadcast (``expand``) view. The test is sufficient
    for safety: each dimension's stride, in increasing order, must pass beyond the extent of those below it."""
    if t.is_contiguous():  # the common case, told at once
        return False
    extent = 1
    for stride, size in sorted((abs(d), s) for s, d in zip(t.shape, t.stride()) if s > 1):
        if stride < extent:
            return True
        extent += stride * (size - 1)
    return False


def check_out(out: Tensor, lf: Tensor, shape: tuple[int, ...]) -> None:
    """``out`` can take a result of ``shape`` computed from ``lf``: that shape, ``lf``'s dtype and device."""
    if not isinstance(out, Tensor):
        raise TypeError(f"out must be a torch.Tensor, got {type(out).__name__}")
    if tuple(out.shape) != tuple(shape) or out.dtype != lf.dtype or out.device != lf.device:
        raise ValueError(f"out must be a {lf.dtype} tensor of shape {tuple(shape)} on {lf.device}, got "
                         f"{out.dtype} of shape {tuple(out.shape)} on {out.device}")
    if has_internal_overlap(out):
        raise ValueError(f"out has elements that share memory (strides {out.stride()} for shape {tuple(out.shape)}, "
                         f"as an expanded view), which a result cannot be written into")
    if out.untyped_storage().data_ptr() == lf.untyped_storage().data_ptr():
        raise ValueError("out must not share memory with lf: the output is written while the input is still read")
    if torch.is_grad_enabled() and (lf.requires_grad or out.requires_grad):
        raise RuntimeError("out= does not take part in autograd (as torch's own out= arguments); "
                           "leave it out where gradients must flow")


def check_memory(lf: Tensor, dst: Frame, return_mask: bool, limit: int | None, what: Callable[[], str],
                 temporaries: int | None = None) -> None:
    """Fail at once where translating ``lf (B, C, H, W)`` onto ``dst`` would allocate more than ``limit`` bytes
    (default: the memory available now). The estimate counts the output, the mask, the float64 sampling
    positions, and ``temporaries`` elements of the compute dtype (default: as many as input and output, what
    the ``grid_sample`` path allows itself). ``what()`` names the call in the error (made only where the check
    fails: a destination's description costs microseconds at every call of a loop)."""
    if limit is not None and not (isinstance(limit, (int, float)) and not isinstance(limit, bool) and limit > 0):
        raise ValueError(f"memory_limit must be a positive number of bytes, got {limit!r}")
    batch, channels = lf.shape[:2]
    (mx, my), (kx, ky) = dst.hogels, dst.directions
    rays = my * ky * mx * kx
    compute = torch.promote_types(lf.dtype, torch.float32).itemsize
    temporaries = batch * channels * rays + lf.numel() if temporaries is None else temporaries
    needed = (batch * channels * rays * lf.element_size() + temporaries * compute
              + batch * (mx * kx + my * ky) * 64 + (batch * rays * (1 + lf.element_size()) if return_mask else 0))
    if limit is None and needed < _UNCHECKED_BYTES:
        return
    available = _available_bytes(lf.device) if limit is None else limit
    if available is not None and needed > available:
        gib = lambda b: f"{b / 2**30:.3g} GiB"  # noqa: E731
        raise MemoryError(
            f"{what()} would allocate about {gib(needed)} ({batch}×{channels}×{my * ky}×{mx * kx} output samples "
            f"and their temporaries), more than the {gib(available)} "
            f"{'available' if limit is None else 'memory_limit'}; use a smaller destination or batch, "
            f"or raise memory_limit (bytes)")


def _available_bytes(device: torch.device) -> int | None:
    """Memory free for new tensors on ``device``: the CUDA device's, else the machine's ``MemAvailable``, or less
    where this process's control group (cgroup v2 ``memory.max``, v1 ``memory.limit_in_bytes``) allows less."""
    if device.type == "cuda":
        return torch.cuda.mem_get_info(device)[0]
    available = None
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    available = int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    room = _cgroup_room()
    if room is not None:
        available = room if available is None else min(available, room)
    return available


def _cgroup_room(root: str = "/sys/fs/cgroup", proc: str = "/proc/self/cgroup") -> int | None:
    """Bytes this process's memory cgroup (and every cgroup above it) still allows: limit minus usage, the least
    over the hierarchy; ``None`` where no limit is set or none can be read."""
    try:
        with open(proc) as fh:
            entries = [line.rstrip("\n").split(":", 2) for line in fh]
    except OSError:
        return None
    rooms = []
    for _, controllers, path in (e for e in entries if len(e) == 3):
        if controllers == "":  # v2: memory.max / memory.current along the path
            names, base = ("memory.max", "memory.current"), root
        elif "memory" in controllers.split(","):  # v1
            names, base = ("memory.limit_in_bytes", "memory.usage_in_bytes"), f"{root}/memory"
        else:
            continue
        parts = [p for p in path.split("/") if p]
        for depth in range(len(parts), -1, -1):
            folder = "/".join([base, *parts[:depth]])
            try:
                with open(f"{folder}/{names[0]}") as fh:
                    limit = fh.read().strip()
                with open(f"{folder}/{names[1]}") as fh:
                    usage = int(fh.read().strip())
            except (OSError, ValueError):
                continue
            if limit != "max" and int(limit) < 2**60:  # v1 writes "no limit" as a huge number
                rooms.append(max(0, int(limit) - usage))
    return min(rooms) if rooms else None

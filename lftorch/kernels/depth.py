"""The depth-guided way back's fast path (C++ in ``depth.cpp``, built at first use by :mod:`.build`): the surface a
ray meets (:func:`surface`: the seeds' check and fixed point eight rays at a time on AVX2, the march one ray at a
time) and, given it, the visibility-weighted sum over the ray's direction taps in every mode (:func:`guided`, eight
rays of a row at a time), in float32 on the CPU, with no gradients. It follows :mod:`lftorch.depth_translation`'s
torch path operation for operation, up to an ulp of ``exp`` (the tests compare the two); :func:`available` says
whether it is built.
"""

from __future__ import annotations

import ctypes

import torch
from torch import Tensor

from .entry import invoke, library
from .entry import takes as call_signature  # (takes: the source-size check below)
from .fused import _MODES
from .output import new_output
from .taps import CUBIC_A

__all__ = ["available", "takes", "surface", "guided", "Surface"]

_MAX_OFFSET = 2**31 - 1  # the kernel's offsets into a group of a sample's source are int32
_PADDING = 3  # hogels added to each row of a view in the kernel's layout (depth.cpp's Guided::PADDING)
_MAX_COUNT = 2**63 - 1  # the march's samples and steps are int64 (ctypes would wrap a larger int silently)


class _March(ctypes.Structure):
    """depth.cpp's March, field for field."""

    _fields_ = [("disp", ctypes.c_void_p), ("edge", ctypes.c_void_p),
                *((n, ctypes.c_int64) for n in ("batch", "ny", "nx")), ("nearest", ctypes.c_void_p),
                ("farthest", ctypes.c_void_p), ("count", ctypes.c_int64), ("steps", ctypes.c_int64),
                ("tolerance", ctypes.c_float), ("nearer", ctypes.c_float), ("has_y", ctypes.c_int32),
                *((n, ctypes.c_float) for n in ("ya", "yb", "yc", "yd"))]


class _Rays(ctypes.Structure):
    """depth.cpp's Rays, field for field."""

    _fields_ = [("march", _March), ("px", ctypes.c_void_p), ("qx", ctypes.c_void_p), ("cols", ctypes.c_int64),
                ("py", ctypes.c_void_p), ("qy", ctypes.c_void_p), ("rows", ctypes.c_int64)]


class _Guided(ctypes.Structure):
    """depth.cpp's Guided, field for field."""

    _fields_ = [("stack", ctypes.c_void_p),
                *((n, ctypes.c_int64) for n in ("channels", "hogels_y", "hogels_x", "dirs_y", "dirs_x")),
                *((n, ctypes.c_void_p) for n in ("taps_x", "taps_y", "j_x", "j_y")),
                ("mode", ctypes.c_int32), ("cubic_a", ctypes.c_float),
                *((n, ctypes.c_void_p) for n in ("planar", "valid_x", "valid_y")), ("planar_weight", ctypes.c_float),
                ("out", ctypes.c_void_p), ("confidence", ctypes.c_void_p)]


class _SurfaceCall(ctypes.Structure):
    """depth.cpp's SurfaceCall, field for field."""

    _fields_ = [("size", ctypes.c_int64), ("rays", _Rays), ("dirs_x", ctypes.c_int64), ("dirs_y", ctypes.c_int64),
                ("out", ctypes.c_void_p), ("out_batch", ctypes.c_int64), ("threads", ctypes.c_int32)]


class _GuidedCall(ctypes.Structure):
    """depth.cpp's GuidedCall, field for field."""

    _fields_ = [("size", ctypes.c_int64), ("rays", _Rays), ("surface", ctypes.c_void_p), ("guided", _Guided),
                ("threads", ctypes.c_int32)]


# The depth kernel for the vector path in use, built at first use; ``None`` where it cannot be.
_library = library("depth", {"lftorch_depth_surface": call_signature(_SurfaceCall),
                             "lftorch_depth_guided": call_signature(_GuidedCall)})


def available() -> bool:
    """Whether the kernel is built (or can be) on this machine."""
    return _library() is not None


def takes(hogels: tuple[int, int], directions: tuple[int, int]) -> bool:
    """Whether :func:`guided` takes a source of ``hogels`` × ``directions`` (each ``(x, y)``): its offsets into a
    group of four channels of the laid-out source (:func:`_layout`: four floats per ray, each row of a view padded
    by three hogels) fit in 32 bits, whatever the channels."""
    (nx, ny), (ax, ay) = hogels, directions
    return (nx + _PADDING) * ny * ax * ay * 4 <= _MAX_OFFSET


def _layout(stack: Tensor, hogels: tuple[int, int], directions: tuple[int, int]) -> Tensor:
    """``stack`` ``(B, C + 1, H·W)`` (integral-image order) as the kernel reads it: ``(B, G, A_y, A_x, N_y, N_x + 3,
    4)`` float32, ``G = C // 4 + 1`` groups of four channels (zero-padded), each group's views one after the other,
    a view's hogels channels last, each row with copies of its edge hogels (one before, two after): a row's 2 or 4
    corners of a read side by side, clamped to the edge as the torch path clamps them."""
    (nx, ny), (ax, ay) = hogels, directions
    batch, depth = stack.shape[:2]
    views = stack.detach().view(batch, depth, ny, ay, nx, ax).permute(0, 3, 5, 2, 4, 1)  # (B, Ay, Ax, Ny, Nx, C + 1)
    out = torch.zeros(batch, (depth - 1) // 4 + 1, ay, ax, ny, nx + _PADDING, 4, dtype=torch.float32)
    for group in range(out.shape[1]):
        part = views[..., 4 * group:4 * group + 4]
        out[:, group, ..., 1:nx + 1, :part.shape[-1]] = part
    out[..., 0, :] = out[..., 1, :]
    out[..., nx + 1:, :] = out[..., nx:nx + 1, :]
    return out


def _check(name: str, t: Tensor, shape: tuple[int, ...]) -> None:
    """``t`` must be a CPU tensor of ``shape``: what the C++ code reads (its checks come before any call)."""
    if not isinstance(t, Tensor) or t.device.type != "cpu" or tuple(t.shape) != tuple(shape):
        got = f"{tuple(t.shape)} on {t.device}" if isinstance(t, Tensor) else type(t).__name__
        raise ValueError(f"the depth kernel's {name} must be a CPU tensor of shape {tuple(shape)}, got {got}")


def _entry(name: str):
    """The kernel's entry point ``name``; a ``RuntimeError`` where the kernel is not built."""
    lib = _library()
    if lib is None:
        raise RuntimeError("lftorch's depth kernel is not built here (depth.available() is False)")
    return getattr(lib, name)


class Surface:
    """What both entry points share: the disparity map, its occluding edges and how rays are marched through it
    (see :func:`lftorch.depth_translation.surface_disparity`), as contiguous CPU tensors.

    Args:
        disparity: ``(B, 1, Ny, Nx)`` float32.
        edge: ``(B, 1, Ny, Nx)``, nonzero on an occluding edge.
        ends: the map's nearest and farthest disparity, each ``(B, 1, 1)``.
        steps: the false-position steps.
        tolerance, nearer, to_y: as in ``surface_disparity``.
    """

    def __init__(self, disparity: Tensor, edge: Tensor, ends: tuple[Tensor, Tensor], steps: int, tolerance: float,
                 nearer: float, to_y: tuple[float, float, float, float] | None):
        if not isinstance(disparity, Tensor) or disparity.ndim != 4 or disparity.shape[1] != 1:
            raise ValueError(f"the depth kernel's disparity must be a (B, 1, Ny, Nx) tensor, got "
                             f"{tuple(disparity.shape) if isinstance(disparity, Tensor) else type(disparity).__name__}")
        _check("disparity", disparity, disparity.shape)
        _check("edge", edge, disparity.shape)
        for end in ends:
            _check("ends", end, (disparity.shape[0], 1, 1))
        if not (isinstance(steps, int) and 0 <= steps <= _MAX_COUNT):
            raise ValueError(f"the depth kernel's steps must be a non-negative integer up to {_MAX_COUNT} (int64), "
                             f"got {steps!r}")
        self.disparity = disparity.detach().to(torch.float32).contiguous()
        self.edge = (edge != 0).to(torch.uint8).contiguous()
        self.ends = [e.detach().to(torch.float32).contiguous() for e in ends]
        self.steps, self.tolerance, self.nearer = steps, tolerance, nearer
        self.to_y = (0, 0.0, 0.0, 0.0, 1.0) if to_y is None else (1, *to_y)

    def rays(self, lines_x: tuple[Tensor, Tensor], lines_y: tuple[Tensor, Tensor], count: int) -> tuple[_Rays, list]:
        """The C struct of rays with these lines (each ``(B, K)`` and ``(B, R)``) marched in ``count`` samples, and
        the tensors it points into (kept alive by the caller)."""
        batch, ny, nx = self.disparity.shape[0], *self.disparity.shape[-2:]
        for name, (p, q) in (("lines_x", lines_x), ("lines_y", lines_y)):
            _check(name, p, (batch, p.shape[-1] if isinstance(p, Tensor) else -1))
            _check(name, q, p.shape)
        if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= _MAX_COUNT:
            raise ValueError(f"the depth kernel's count (the march's samples) must be a positive integer up to "
                             f"{_MAX_COUNT} (int64), got {count!r}")
        keep = [t.detach().to(torch.float32).contiguous() for t in (*lines_x, *lines_y)]
        px, qx, py, qy = keep
        march = _March(self.disparity.data_ptr(), self.edge.data_ptr(), batch, ny, nx, self.ends[0].data_ptr(),
                       self.ends[1].data_ptr(), count, self.steps, self.tolerance, self.nearer, *self.to_y)
        rays = _Rays(march, px.data_ptr(), qx.data_ptr(), px.shape[1], py.data_ptr(), qy.data_ptr(), py.shape[1])
        return rays, keep


def surface(state: Surface, lines_x: tuple[Tensor, Tensor], lines_y: tuple[Tensor, Tensor], count: int,
            directions: tuple[int, int] | None = None, out: Tensor | None = None) -> Tensor:
    """The disparity of the surface each ray meets (marched in ``count`` samples), ``(B, R, K)`` float32.

    ``directions`` ``(Ax, Ay)``: the rays are whole directions (columns ``h·Ax + a``, rows ``h·Ay + a``), each seeded
    by its direction's splat and marched only where the seed fails (``surface_disparity``'s ``directions``).
    ``out``: where to write them (returned), a float32 ``(B, R, K)`` whose samples each lie contiguous (such as one
    channel of a ``(B, C, R, K)`` stack); by default a new tensor."""
    rays, keep = state.rays(lines_x, lines_y, count)
    dirs = (0, 0) if directions is None else directions
    if not (all(isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in dirs) and (min(dirs) > 0) ==
            (max(dirs) > 0) and (directions is None or (rays.cols % dirs[0] == 0 and rays.rows % dirs[1] == 0))):
        raise ValueError(f"the depth kernel's directions must be None or two positive integers dividing the rays' "
                         f"{rays.cols} columns and {rays.rows} rows, got {directions!r}")
    shape = (rays.march.batch, rays.rows, rays.cols)
    if out is None:
        out = new_output(shape, torch.float32)[0]  # (huge pages: fewer faults)
    else:
        _check("out", out, shape)
        if out.dtype != torch.float32 or (len(out) and not out[0].is_contiguous()) or \
                (len(out) > 1 and out.stride(0) < out[0].numel()):  # (samples overlapping: an expanded out)
            raise ValueError(f"the depth kernel's out must be float32 with each sample contiguous, the samples apart, "
                             f"got {out.dtype} of strides {out.stride()}")
    invoke(_entry("lftorch_depth_surface"), _SurfaceCall(0, rays, *dirs, out.data_ptr(), out.stride(0),
                                                         torch.get_num_threads()), "lftorch's depth kernel")
    return out


def guided(state: Surface, lines_x: tuple[Tensor, Tensor], lines_y: tuple[Tensor, Tensor], surface_u: Tensor,
           stack: Tensor, hogels: tuple[int, int], directions: tuple[int, int], taps: tuple[Tensor, Tensor],
           planar_j: tuple[Tensor, Tensor], mode: str, planar: Tensor, valid: tuple[Tensor, Tensor],
           planar_weight: float, *, in_place: bool = False, confidence: bool = True) -> tuple[Tensor, Tensor | None]:
    """The way back of every ray, and the weight of its visible taps at most 1: ``(B, C, R, K)`` and ``(B, 1, R, K)``
    float32 (the torch path's ``(sum + blend·planar) / max(weight + blend, 1e-30)``, ``blend = has_data ·
    planar_weight`` with ``has_data`` :func:`lftorch.translation.ray_mask` of ``valid``, and
    ``weight.clamp(max=1)``).

    Args:
        state: the map and the march (only its tolerance and y-disparity are read here: the surfaces are given).
        lines_x, lines_y: the rays' lines ``(p, q)``, each ``(B, K)`` and ``(B, R)``.
        surface_u: the disparity of the surface each ray meets, ``(B, R, K)`` float32 (:func:`surface` of the
            same rays).
        stack: the source light field with its rays' own surface as last channel, ``(B, C + 1, H·W)`` float32.
        hogels, directions: the source frame's ``(x, y)`` counts.
        taps: ``(p₀, p₁, q₀, q₁)`` per source direction, ``(B, A_x, 4)`` and ``(B, A_y, 4)``.
        planar_j: the planar source direction of each column ``(B, K)`` and row ``(B, R)``, float64.
        mode: ``"nearest"``, ``"bilinear"`` or ``"bicubic"`` (:func:`lftorch.depth_translation._sample`'s reads of
            the hogels; the directions bilinear but in ``"nearest"``).
        planar: the planar translation, ``(B, C, R, K)``.
        valid: where it has data, per column ``(B, K)`` and per row ``(B, R)`` (bool): a ray has data where both
            of its axes do, translate's mask (their outer product, made per ray here rather than read as an image).
        planar_weight: its weight in each ray's blend where it has data.
        in_place: write the way back over ``planar`` (each ray reads its own elements before it writes them), where
            it is contiguous float32: a caller that has no further use for it saves a fresh output (some hundreds of
            MB whose pages would fault on their first write).
        confidence: return the weight; ``False``: ``None`` in its place (not written).
    """
    rays, keep = state.rays(lines_x, lines_y, 1)  # (a march of one sample: the kernel does not march here)
    batch, cols, rows = rays.march.batch, rays.cols, rays.rows
    _check("surface_u", surface_u, (batch, rows, cols))
    if surface_u.dtype != torch.float32 or not surface_u.is_contiguous():
        raise ValueError(f"the depth kernel's surface_u must be contiguous float32 (as surface() makes it), got "
                         f"{surface_u.dtype}{'' if surface_u.is_contiguous() else ', not contiguous'}")
    (nx, ny), (ax, ay) = hogels, directions
    if mode not in _MODES or min(nx, ny, ax, ay) < 1:
        raise ValueError(f"the depth kernel takes a mode of {tuple(_MODES)} and a source of at least one hogel and "
                         f"direction per axis, got {mode!r}, {hogels} hogels × {directions} directions")
    channels = stack.shape[1] - 1 if isinstance(stack, Tensor) and stack.ndim == 3 else -1
    _check("stack", stack, (batch, max(channels, 0) + 1, nx * ax * ny * ay))
    _check("taps", taps[0], (batch, ax, 4))
    _check("taps", taps[1], (batch, ay, 4))
    _check("planar_j", planar_j[0], (batch, cols))
    _check("planar_j", planar_j[1], (batch, rows))
    if not all(bool(torch.isfinite(j).all()) for j in planar_j):  # a NaN direction would index anywhere
        raise ValueError("the depth kernel's planar_j (the planar source directions) must be finite")
    _check("planar", planar, (batch, channels, rows, cols))
    _check("valid", valid[0], (batch, cols))
    _check("valid", valid[1], (batch, rows))
    if not takes(hogels, directions):
        raise ValueError(f"the depth kernel indexes a group of four channels of a sample's source in 32 bits: "
                         f"{hogels} hogels × {directions} directions exceed it (takes() says which sources it takes)")
    laid_out = _layout(stack, hogels, directions)
    taps_x, taps_y = (t.to(torch.float32).contiguous() for t in taps)
    j_x, j_y = (j.to(torch.float64).contiguous() for j in planar_j)
    planar = planar.detach().to(torch.float32).contiguous()
    valid_x, valid_y = (v.to(torch.bool).contiguous() for v in valid)
    out = planar if in_place else new_output((batch, channels, rows, cols), torch.float32)[0]
    weight = new_output((batch, 1, rows, cols), torch.float32)[0] if confidence else None
    source = _Guided(laid_out.data_ptr(), channels, ny, nx, ay, ax, taps_x.data_ptr(), taps_y.data_ptr(),
                     j_x.data_ptr(), j_y.data_ptr(), _MODES[mode], CUBIC_A, planar.data_ptr(), valid_x.data_ptr(),
                     valid_y.data_ptr(), planar_weight, out.data_ptr(), None if weight is None else weight.data_ptr())
    call = _GuidedCall(0, rays, surface_u.data_ptr(), source, torch.get_num_threads())
    status = invoke(_entry("lftorch_depth_guided"), call, "lftorch's depth kernel")
    if status != 0:
        raise ValueError(f"the depth kernel does not take a source of {hogels} hogels × {directions} directions")
    return out, weight

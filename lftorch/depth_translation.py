"""Depth-guided frame translation: re-sample a light field along the scene's surface instead of along a plane.

Planar translation (:func:`lftorch.translate`) interpolates between the source's directions at the point where a
destination ray crosses the source plane: exact for a scene on that plane, blurred by the scene's disparity
elsewhere. With the scene's depth, a destination ray is followed to the surface it meets and interpolated from the
source rays that see that surface point.

**Coordinates.** The depth is a disparity map ``u`` (hogels a point moves per +1 direction index along x, lftorch's
and HCI's convention) on the centre view of a *disparity frame* ``D`` (by default the source). A scene point is
written ``(h, u)``: the centre-view hogel ``h`` that sees it and its disparity. Per axis, every ray of any frame is
then a straight line ``h = p + q·u`` (the ray's points at the depth of disparity ``u`` are seen by ``D``'s centre
view at hogel ``h``; derived in :func:`ray_lines`); on ``D``'s own centre view ``q = 0``, on its direction
``j_c + k``, ``h = i − k·u``. Along y the disparity of the same point is a fixed Möbius function of ``u``
(:func:`y_disparity`; the identity for a frame whose axes agree).

**The surface a ray meets** (:func:`surface_disparity`): the first solution of ``u = U(p + q·u)``, ``U`` the
disparity map. The ray is marched from the map's nearest disparity to its farthest in samples about a hogel apart
(the map read at the nearest hogel; at most :data:`MARCH_LIMIT` samples): it meets a surface where ``U(h) − u``
changes sign with ``U`` continuous, or where it clips or enters an occluder's edge between two samples; a sign change
across a jump of ``U`` is the ray passing behind an occluding edge into what the centre view cannot see, whose hidden
surface is taken to be the far side's continued. A few steps of the fixed point ``u ← U(p + q·u)`` (read
bilinearly, at the nearest hogel across an occluding edge) then settle it on that surface. Where the rays come as
whole directions of a frame, a direction's rays are lines whose ``p`` and ``q`` are affine in the hogel index, so
the centre view forward-warped (splatted, the nearer point winning) onto that direction's hogels gives each ray a
seed in O(points) (:func:`_splat`); where the map confirms the seed, the fixed point starts from it and only the
other rays (occluding edges, holes, the view's border) are marched.

**The way back.** For each destination ray the planar direction taps (the source direction index of the same ray,
:func:`lftorch.translation.source_coordinates`, two per axis in bilinear mode, one in nearest) each give the source
hogel whose ray meets the surface point, ``i = (h − p₀ − q₀·u)/(p₁ + q₁·u)`` (``p``, ``q`` affine in ``i`` at a
fixed direction); the light field is read there (bilinear in hogels, or nearest). Each tap is weighted by its
direction weight and by its *visibility*: the disparity of the surface that source ray meets itself (the same
march on the source's rays, read at the same position) must agree with the point's, within
:data:`VISIBILITY_TOLERANCE` disparity; an occluded source ray meets a nearer surface. Where no tap sees the point,
the planar translation fills in. The weights are smooth, so the result is differentiable with respect to ``lf``
and, through the fixed point's steps, to the disparity.

**Modes.** ``"bilinear"`` and ``"nearest"`` apply to the direction taps and to the hogels read; ``"bicubic"`` reads
the hogels with translate's Keys cubic taps (:mod:`lftorch.kernels.taps`: the same weights and edge rule), the 4×4
hogels around the point, while the directions stay bilinear (two per axis: the depth, not the interpolation,
carries a point between directions). The visibility channel is read bilinearly (a surface disparity jumps at an
occluding edge, where a cubic read overshoots by up to a tenth of the jump, a visible point then taken for an
occluded one), and so is the light field where the 4×4 hogels span an occluding edge (:func:`_sample`).

**Two paths.** Where no gradient is needed (float32 on the CPU), a C++ kernel (:mod:`lftorch.kernels.depth`) finds
every ray's surface and runs the way back, in every mode: the same operations in the same order as the torch path,
which is the autograd path (the tests compare the two).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .checks import MODES, check_light_field
from .kernels import depth as depth_kernel
from .kernels.output import new_output
from .kernels.taps import cubic, in_band, tap_offsets
from .frame import Frame
from .translation import ray_mask, source_coordinates, translate

__all__ = ["depth_translate", "DepthTranslation", "ray_lines", "y_disparity", "surface_disparity",
           "VISIBILITY_TOLERANCE", "MARCH_SPACING", "MARCH_LIMIT", "REFINE_STEPS"]

# A source ray sees a surface point when the surface it meets itself lies within this disparity of the point:
# the fixed point's error on smooth surfaces is far below it, an occluder in front differs by more.
VISIBILITY_TOLERANCE = 0.25
# A ray is marched through the disparity range in samples this many centre-view hogels apart, then refined by a few
# steps of the fixed point u <- U(p + q·u).
MARCH_SPACING = 1.0
# At most this many samples: a march whose positions would move more than MARCH_LIMIT·MARCH_SPACING hogels along a
# ray (a disparity range of hundreds of hogels per direction, such as a map with a few wild values) spreads its
# samples evenly at a wider spacing instead, so that its time and the torch path's memory stay bounded (a ray may then
# step over an occluder thinner than the spacing; the seeded rays, most of a frame's, do not march).
MARCH_LIMIT = 1024
REFINE_STEPS = 2
# Weight of the planar result in every ray's blend: negligible where a source ray sees the point, all of it where
# none does.
_PLANAR_WEIGHT = 1e-3
# Rays handled at once (memory: some tens of floats per ray and channel).
_RAYS_PER_CHUNK = 1 << 20


def ray_lines(frame: Frame, z: Tensor, disparity_frame: Frame, axis: int) -> tuple[Tensor, Tensor]:
    """The rays of one axis of ``frame`` placed at ``z``, as lines ``h = p + q·u`` in ``disparity_frame``'s
    centre-view coordinates.

    With ``disparity_frame``'s map ``x = x0 + a·i + b·j``, ``t = t0 + c·i + d·j``, centre direction ``j_c`` and a ray
    ``(x, t)`` at ``z``: the point of disparity ``u`` lies ``s = −(b + u·a)/(u·c + d)`` from ``D``'s plane, where the
    ray is at ``x + t·(z_D − z + s)``; the centre view sees that at the hogel ``h`` with
    ``x0 + b·j_c + a·h + (t0 + d·j_c + c·h)·s`` equal to it. Solving and multiplying through by ``u·c + d``, ``s``
    cancels to a line: ``h = (X·d − T·b + (X·c − T·a)·u)/(a·d − b·c)`` with ``X = x + t·(z_D − z) − x0 − b·j_c``,
    ``T = t − t0 − d·j_c``.

    Args:
        frame: the rays' frame.
        z: where it sits, float64 ``(B,)``.
        disparity_frame: the frame of the disparity map.
        axis: 0 for x, 1 for y (``u`` is then the y-disparity, :func:`y_disparity`).

    Returns:
        ``(p, q)``, float64 ``(B, N, A)`` (hogels × directions of ``frame`` on that axis).
    """
    m = frame.affine(axis, z)  # (B, 3, 3)
    n, count = frame.hogels[axis], frame.directions[axis]
    i = torch.arange(n, dtype=torch.float64).view(1, n, 1)
    j = torch.arange(count, dtype=torch.float64).view(1, 1, count)
    x, t = (m[:, row, 0, None, None] * i + m[:, row, 1, None, None] * j + m[:, row, 2, None, None] for row in (0, 1))
    (a, b, x0), (c, d, t0), _ = disparity_frame.affine(axis).tolist()
    centre = (disparity_frame.directions[axis] - 1) / 2
    big_x = x + t * (disparity_frame.z - z.view(-1, 1, 1)) - x0 - b * centre
    big_t = t - t0 - d * centre
    det = a * d - b * c
    return (big_x * d - big_t * b) / det, (big_x * c - big_t * a) / det


def y_disparity(disparity_frame: Frame) -> tuple[float, float, float, float] | None:
    """``(α, β, γ, δ)`` with ``u_y = (α·u + β)/(γ·u + δ)``: the y-disparity on ``disparity_frame`` of the point whose
    x-disparity is ``u`` (both axes' maps at the same depth); ``None`` where that is ``u`` itself."""
    (ax, bx, _), (cx, dx, _), _ = disparity_frame.affine(0).tolist()
    (ay, by, _), (cy, dy, _), _ = disparity_frame.affine(1).tolist()
    coefficients = (dy * ax - by * cx, dy * bx - by * dx, ay * cx - cy * ax, ay * dx - cy * bx)
    alpha, beta, gamma, delta = coefficients
    scale = max(abs(alpha), abs(delta))
    if abs(beta) <= 1e-12 * scale and abs(gamma) <= 1e-12 * scale and abs(alpha - delta) <= 1e-12 * scale:
        return None
    return coefficients


def _to_y(u: Tensor, coefficients: tuple[float, float, float, float] | None) -> Tensor:
    if coefficients is None:
        return u
    alpha, beta, gamma, delta = coefficients
    return (alpha * u + beta) / (gamma * u + delta)


def _read(values: Tensor, hx: Tensor, hy: Tensor, mode: str = "bilinear") -> Tensor:
    """``values (B, 1, Ny, Nx)`` read at centre-view hogels ``hx``, ``hy`` (broadcast to ``(B, R, K)``), the positions
    clamped to the view (its edge repeated beyond): bilinear, or the nearest hogel (ties to even, as
    :func:`torch.round`). Plain index arithmetic, which the C++ kernel repeats operation for operation."""
    ny, nx = values.shape[-2:]
    x, y = torch.broadcast_tensors(hx.clamp(0, nx - 1), hy.clamp(0, ny - 1))
    flat = values.flatten(1)

    def at(ix: Tensor, iy: Tensor) -> Tensor:
        return flat.gather(1, (iy * nx + ix).flatten(1)).view(x.shape)

    if mode == "nearest":
        return at(x.round().long(), y.round().long())
    x0, y0 = x.floor(), y.floor()
    fx, fy = x - x0, y - y0
    ix, iy = x0.long(), y0.long()
    jx, jy = (ix + 1).clamp(max=nx - 1), (iy + 1).clamp(max=ny - 1)
    return (at(ix, iy) * (1 - fx) + at(jx, iy) * fx) * (1 - fy) + (at(ix, jy) * (1 - fx) + at(jx, jy) * fx) * fy


def _y_rate(ends: tuple[Tensor, Tensor], to_y: tuple[float, float, float, float] | None) -> float:
    """The largest ``|du_y/du|`` of :func:`y_disparity`'s map over the disparities between ``ends`` (a Möbius map is
    monotonic between its pole's sides, so its rate peaks at an end)."""
    if to_y is None:
        return 1.0
    alpha, beta, gamma, delta = to_y
    return max(float((abs(alpha * delta - beta * gamma) / (gamma * e + delta).square()).amax()) for e in ends)


def _edges(disparity: Tensor) -> Tensor:
    """``(B, 1, Ny, Nx)``, 1 where the map's range over a hogel's 3×3 neighbourhood exceeds
    ``2·VISIBILITY_TOLERANCE``: an occluding edge (read at its nearest hogel, so that no surface bridges it)."""
    d = disparity.detach()
    return ((_box_maximum(d) + _box_maximum(-d)) > 2 * VISIBILITY_TOLERANCE).to(disparity.dtype)


def _box_maximum(values: Tensor) -> Tensor:
    """``values (B, 1, Ny, Nx)``'s maximum over each 3×3 neighbourhood inside the map: ``F.max_pool2d(values, 3, 1,
    1)``, by rows then columns of element-wise maxima (max_pool2d on one channel runs on one thread, ~20× slower)."""
    padded = F.pad(values, (1, 1, 1, 1), value=-math.inf)
    rows = torch.maximum(torch.maximum(padded[..., :-2], padded[..., 1:-1]), padded[..., 2:])
    return torch.maximum(torch.maximum(rows[..., :-2, :], rows[..., 1:-1, :]), rows[..., 2:, :])


def _ends(disparity: Tensor, nearer: float) -> tuple[Tensor, Tensor]:
    """The map's nearest and farthest disparity, each ``(B, 1, 1)``: where a march starts and ends."""
    low, high = (e.view(-1, 1, 1) for e in torch.aminmax(disparity.flatten(1), dim=1))  # (one pass)
    return (high, low) if nearer > 0 else (low, high)


def _march_count(lines_x: tuple[Tensor, Tensor], lines_y: tuple[Tensor, Tensor], ends: tuple[Tensor, Tensor],
                 to_y: tuple[float, float, float, float] | None, spacing: float) -> int:
    """Samples of a march from one end to the other whose centre-view positions lie at most ``spacing`` hogels
    apart on every ray (``h`` moves ``|q|·du`` along x, and along y the y-disparity's rate times that), at most
    :data:`MARCH_LIMIT`."""
    ends = tuple(e.detach() for e in ends)
    rate = max(float(lines_x[1].abs().amax()), float(lines_y[1].abs().amax()) * _y_rate(ends, to_y))
    steps = float((ends[0] - ends[1]).abs().amax()) * rate / spacing
    return 1 + math.ceil(min(steps, MARCH_LIMIT - 1))


def _splat(disparity: Tensor, lines_x: tuple[Tensor, Tensor], lines_y: tuple[Tensor, Tensor],
           directions: tuple[int, int], to_y: tuple[float, float, float, float] | None,
           nearer: float) -> Tensor:
    """Each ray's seed: the nearest centre-view point on (or around) its hogel, the map forward-warped onto every
    direction's hogels.

    A direction's rays are the lines ``h = p + q·u`` with ``p``, ``q`` affine in the hogel index
    (:func:`_hogel_affine`), so the ray of that direction through the centre view's point ``(h, U(h))`` is the one of
    hogel ``i = (h − p₀ − q₀·U)/(p₁ + q₁·U)`` per axis (``U`` the y-disparity along y). Every point goes to its
    nearest such hogel and the nearer point wins (a z-buffer, O(points) per direction). A surface stretched or
    jittered by noise leaves cracks, where a hogel has no point or one from behind the surface: where its 3×3
    neighbourhood's nearest point is nearer by more than ``2·VISIBILITY_TOLERANCE`` (a jump), the hogel takes that
    (which also crosses an occluding edge by a hogel: the caller checks every seed against the map).

    Args:
        disparity: ``(B, 1, Ny, Nx)``.
        lines_x, lines_y: the rays' lines, ``(B, Nx'·Ax)`` and ``(B, Ny'·Ay)`` in the integral image's order.
        directions: ``(Ax, Ay)``, the rays' directions per axis.
        to_y, nearer: as in :func:`surface_disparity`.

    Returns:
        ``(B, R, K)``: the seed's disparity times ``nearer`` (larger is nearer) for each ray ``(r, k)``; ``-inf``
        where no point reaches its hogel or a neighbour.
    """
    u = disparity.detach()[:, 0]  # (B, Ny, Nx): a seed, not differentiated
    batch, ny, nx = u.shape
    (ax, ay), dtype = directions, u.dtype
    (px, qx), (py, qy) = ((v.to(dtype) for v in lines) for lines in (lines_x, lines_y))
    hogels_x, hogels_y = px.shape[1] // ax, py.shape[1] // ay
    cx = _hogel_affine(px.view(batch, hogels_x, ax), qx.view(batch, hogels_x, ax))[..., None, None, :]
    cy = _hogel_affine(py.view(batch, hogels_y, ay), qy.view(batch, hogels_y, ay))[..., None, None, :]

    def hogel(h: Tensor, v: Tensor, c: Tensor, count: int) -> tuple[Tensor, Tensor]:  # (B, A, Ny, Nx) per direction
        i = ((h - c[..., 0] - c[..., 2] * v[:, None]) / (c[..., 1] + c[..., 3] * v[:, None])).round()
        return i.clamp(0, count - 1).long(), (i >= 0) & (i <= count - 1)

    ix, inside_x = hogel(torch.arange(nx, dtype=dtype), u, cx, hogels_x)
    iy, inside_y = hogel(torch.arange(ny, dtype=dtype)[:, None], _to_y(u, to_y), cy, hogels_y)
    cols = hogels_x * ax
    rays = hogels_y * ay * cols
    depth = torch.full((batch, rays + 1), -math.inf, dtype=dtype)  # the last slot takes the points outside
    near = (nearer * u)[:, None].expand(-1, ax, -1, -1).flatten(1)
    column = ix * ax + torch.arange(ax).view(1, ax, 1, 1)
    for a in range(ay):
        index = (iy[:, a, None] * ay + a) * cols + column
        index = torch.where(inside_x & inside_y[:, a, None], index, rays)
        depth.scatter_reduce_(1, index.flatten(1), near, "amax")
    grid = depth[:, :rays].view(batch, hogels_y, ay, hogels_x, ax).permute(0, 2, 4, 1, 3)
    neighbours = F.max_pool2d(grid.reshape(-1, 1, hogels_y, hogels_x), 3, 1, 1).view(grid.shape)
    seed = torch.where(neighbours - grid > 2 * VISIBILITY_TOLERANCE, neighbours, grid)  # (-inf - -inf: NaN, grid)
    return seed.permute(0, 3, 1, 4, 2).reshape(batch, hogels_y * ay, cols)


def surface_disparity(disparity: Tensor, lines_x: tuple[Tensor, Tensor], lines_y: tuple[Tensor, Tensor],
                      to_y: tuple[float, float, float, float] | None = None, nearer: float = 1.0,
                      spacing: float = MARCH_SPACING, steps: int = REFINE_STEPS, count: int | None = None,
                      directions: tuple[int, int] | None = None, seed: Tensor | None = None) -> Tensor:
    """The disparity of the surface each ray meets first: the nearest solution of ``u = U(p + q·u)``.

    Each ray is marched from the map's nearest disparity to its farthest in samples whose centre-view positions
    ``h = p + q·u`` lie at most ``spacing`` hogels apart, the map read at the nearest hogel. The ray meets a surface
    between two samples where ``U(h) − u`` changes sign (the centre view's surface passes from behind the ray to in
    front of it) and ``U`` is continuous there (it changes by at most ``2·VISIBILITY_TOLERANCE``), or where it clips
    an edge: the previous sample's surface, or across a jump the occluder's, lies within the step and the map has it
    (within half the tolerance) where the ray reaches that disparity. A sign change across a jump of ``U`` with no
    such edge is the ray passing behind an occluding edge into what the centre view cannot see: where no surface
    follows, the ray is taken to meet the far side's surface continued, the map's value just before the last such
    jump. From the surface found, ``steps`` steps of the fixed point ``u ← U(p + q·u)``, reading the map bilinearly
    (at the nearest hogel across an occluding edge), settle on it while they stay within the tolerance of the step:
    on a noisy map, the local surface rather than the nearest value the first crossing takes.

    Args:
        disparity: the map ``U``, ``(B, 1, Ny, Nx)``, on the disparity frame's centre view.
        lines_x: ``(p, q)`` of the rays' columns, each ``(B, K)`` (:func:`ray_lines`, flattened).
        lines_y: ``(p, q)`` of their rows, each ``(B, R)``.
        to_y: :func:`y_disparity`'s coefficients.
        nearer: ``+1`` where a larger disparity is nearer the frame's viewers (the usual case), ``−1`` where smaller.
        spacing: the march's step, in centre-view hogels.
        steps: fixed-point steps.
        count: the march's samples, where a block of rays shares the march of a larger set (default: the fewest
            that keep ``spacing`` on these rays).
        directions: ``(Ax, Ay)`` where the rays are whole directions of a frame, columns ``h·Ax + a`` and rows
            ``h·Ay + a`` (as :func:`ray_lines` flattened): then each ray is first seeded by the map forward-warped
            onto its direction (:func:`_splat`). Where the map has the seed's disparity within the tolerance at
            the ray's point of that disparity (the ray meets that surface) and every fixed-point step from the
            map's value there stays within the tolerance of it, that is the ray's surface; the march is kept for
            the other rays (occluding edges, holes, and those that leave the view between the map's ends: they
            meet the map's edge continued, which no point splats). ``None``: every ray is marched.
        seed: :func:`_splat`'s seeds of these rays, ``(B, R, K)``, where they come from a larger set of rays (a
            block of rows of a frame splatted whole: the splat's 3×3 neighbourhoods cross the block's edges); given,
            it stands for ``directions``.

    Returns:
        ``u``, ``(B, R, K)`` in the map's dtype.
    """
    px, qx = (v.to(disparity.dtype)[:, None, :] for v in lines_x)
    py, qy = (v.to(disparity.dtype)[:, :, None] for v in lines_y)
    shape = (px.shape[0], py.shape[1], px.shape[2])
    edge = _edges(disparity)

    def at(u: Tensor) -> tuple[Tensor, Tensor]:
        return px + qx * u, py + qy * _to_y(u, to_y)

    def smooth(u: Tensor) -> Tensor:  # U read bilinearly, at the nearest hogel across an occluding edge
        hx, hy = at(u)
        return torch.where(_read(edge, hx, hy, "nearest") > 0, _read(disparity, hx, hy, "nearest"),
                           _read(disparity, hx, hy))

    near, far = _ends(disparity, nearer)
    count = _march_count(lines_x, lines_y, (near, far), to_y, spacing) if count is None else count
    lo_u, hi_u = far.expand(shape).clone(), far.expand(shape).clone()  # the step met in (hi_u its nearer end)
    found = torch.zeros(shape, dtype=torch.bool, device=disparity.device)
    hidden = far.expand(shape).clone()  # the far side of the last jump passed
    previous = None
    for m in range(count):
        u = (near + (far - near) * (m / max(count - 1, 1))).expand(shape)
        v = _read(disparity, *at(u), "nearest")
        g = nearer * (v - u)  # >= 0: the centre view's surface is at or in front of the ray's point
        if previous is None:
            hit = g >= 0
            lo_u, hi_u = torch.where(hit, u, lo_u), torch.where(hit, u, hi_u)
        else:
            u0, v0, g0 = previous
            # a ray that clips an edge meets the surface of the previous sample between the two samples: where
            # that surface's disparity lies in the step and the map has it there too
            between = ~found & (g0 < 0) & (nearer * (v0 - u) >= 0)
            clips = between & ((_read(disparity, *at(v0), "nearest") - v0).abs() <= VISIBILITY_TOLERANCE / 2)
            crossing = ~found & ~clips & (g >= 0) & (g0 < 0)
            jump = (v - v0).abs() > 2 * VISIBILITY_TOLERANCE
            # across a jump, the ray meets the occluder's side where the occluder's disparity lies in the step
            # (and the map has it there); else it passes behind the occluder
            enters = crossing & jump & (nearer * (u0 - v) >= 0) & \
                ((_read(disparity, *at(v), "nearest") - v).abs() <= VISIBILITY_TOLERANCE / 2)
            hit = clips | (crossing & ~jump) | enters
            lo_u = torch.where(clips, v0, torch.where(enters, v, torch.where(hit, u, lo_u)))
            hi_u = torch.where(hit, u0, hi_u)
            hidden = torch.where(crossing & jump & ~enters, v0, hidden)
        found = found | hit
        previous = (u, v, g)
    def settle(lo: Tensor, hi: Tensor) -> tuple[Tensor, Tensor]:
        """The fixed point u <- U(p + q·u) from ``lo`` while it stays within the tolerance of the step [lo, hi];
        and whether every step stayed."""
        u, held = lo, torch.ones_like(found)
        for _ in range(steps):
            ahead = smooth(u)
            stays = (nearer * (ahead - lo) >= -VISIBILITY_TOLERANCE) & (nearer * (hi - ahead) >= -VISIBILITY_TOLERANCE)
            u, held = torch.where(stays, ahead, u), held & stays
        return u, held

    u = torch.where(found, settle(lo_u, hi_u)[0], hidden)
    if directions is None and seed is None:
        return u
    seed = nearer * (_splat(disparity, lines_x, lines_y, directions, to_y, nearer) if seed is None else seed)
    # a ray that leaves the view between the map's ends meets the map's edge continued, which no point splats
    ny, nx = disparity.shape[-2:]
    for end in (near, far):
        hx, hy = at(end)
        seed = torch.where((hx >= 0) & (hx <= nx - 1) & (hy >= 0) & (hy <= ny - 1), seed, -math.inf)
    has_seed = torch.isfinite(seed)
    seed = torch.where(has_seed, seed, far)
    value = _read(disparity, *at(seed), "nearest")
    settled, held = settle(value, value)
    return torch.where(has_seed & ((value - seed).abs() <= VISIBILITY_TOLERANCE) & held, settled, u)


def _tap_coefficients(src: Frame, z: Tensor, disparity_frame: Frame, axis: int) -> Tensor:
    """``(B, A, 4)``: per integer source direction, ``(p₀, p₁, q₀, q₁)`` of its rays' lines ``h = p + q·u`` with
    ``p = p₀ + p₁·i``, ``q = q₀ + q₁·i`` (exactly affine in the hogel index ``i``)."""
    return _hogel_affine(*ray_lines(src, z, disparity_frame, axis))


def _hogel_affine(p: Tensor, q: Tensor) -> Tensor:
    """``(B, A, 4)``: the lines ``(p, q)`` ``(B, N, A)`` of one axis as ``(p₀, p₁, q₀, q₁)`` per direction, ``p = p₀ +
    p₁·i`` and ``q = q₀ + q₁·i`` along the hogel index ``i`` (:func:`ray_lines`: exactly affine in ``i``); so the ray
    of that direction meeting the point ``(h, u)`` is the one of hogel ``i = (h − p₀ − q₀·u)/(p₁ + q₁·u)``."""
    if p.shape[1] == 1:  # one hogel: no slope along i; any finite p1 keeps the solve defined and lands on hogel 0
        p1, q1 = torch.ones_like(p[:, 0]), torch.zeros_like(q[:, 0])
    else:
        p1, q1 = p[:, 1] - p[:, 0], q[:, 1] - q[:, 0]
    return torch.stack([p[:, 0], p1, q[:, 0], q1], dim=-1)


def _direction_taps(j: Tensor, count: int, mode: str) -> list[tuple[Tensor, Tensor]]:
    """``[(index, weight), ...]``: the source directions a fractional direction ``j`` reads (clamped to the
    edge, as planar translation clamps its outermost half sample)."""
    j = j.clamp(0, count - 1)
    if mode == "nearest":
        return [(torch.floor(j + 0.5).clamp(max=count - 1).long(), torch.ones_like(j))]
    below = j.floor().clamp(max=max(count - 2, 0))
    part = j - below
    below = below.long()
    return [(below, 1 - part), ((below + 1).clamp(max=count - 1), part)]


def check_disparity(disparity: Tensor, frame: Frame, batch: int) -> Tensor:
    """``disparity`` as ``(B, 1, Ny, Nx)`` on ``frame``'s centre view, finite, floating point."""
    if not isinstance(disparity, Tensor):
        raise TypeError(f"disparity must be a torch.Tensor, got {type(disparity).__name__}")
    (nx, ny) = frame.hogels
    if disparity.ndim == 2:
        disparity = disparity[None, None]
    elif disparity.ndim == 3:
        disparity = disparity[:, None] if disparity.shape[0] == batch and batch > 1 else disparity[None]
    if disparity.ndim != 4 or disparity.shape[1] != 1 or tuple(disparity.shape[-2:]) != (ny, nx) \
            or disparity.shape[0] not in (1, batch):
        batches = f"B = {batch} or 1" if batch != 1 else "B = 1"
        raise ValueError(f"disparity must be (B, 1, {ny}, {nx}) ({batches}): the centre view of "
                         f"{frame.describe()}, the disparity frame; got shape {tuple(disparity.shape)}")
    if not disparity.is_floating_point():
        raise TypeError(f"disparity must be a floating-point tensor, got {disparity.dtype}")
    if not bool(torch.isfinite(disparity).all()):
        raise ValueError("disparity has non-finite values (NaN or inf); fill or mask them before depth_translate")
    return disparity.expand(batch, -1, -1, -1)


def depth_translate(lf: Tensor, src: Frame, dst: Frame, disparity: Tensor, disparity_frame: Frame | None = None, *,
                    mode: str = "bilinear", return_mask: bool = False) -> Tensor | tuple[Tensor, Tensor]:
    """Re-sample an integral image from ``src`` onto ``dst`` along the scene's surface (see the module docstring).

    Args:
        lf: integral image of ``src``, ``(B, C, Ny·Ay, Nx·Ax)`` or ``(C, Ny·Ay, Nx·Ax)``, floating point.
        src: its frame.
        dst: the frame to sample onto (any frame :func:`lftorch.translate` takes), at ``dst.z``.
        disparity: the scene's disparity on the centre view of ``disparity_frame``, ``(B, 1, N_y, N_x)`` (a batch
            of 1, or ``(N_y, N_x)``, for every sample), in lftorch's convention (HCI's ground truth as it is).
        disparity_frame: the frame the disparity is measured on (by default ``src``); its centre view is the
            direction ``(A − 1)/2`` of each axis.
        mode: ``"bilinear"`` (two directions per axis, bilinear in hogels), ``"bicubic"`` (two directions per axis,
            Keys cubic in hogels) or ``"nearest"``.
        return_mask: also return the confidence: the share of each ray's direction weight carried by source rays
            that see its surface point (1: all, 0: the planar result filled in).

    Returns:
        ``(B, C, N'y·A'y, N'x·A'x)`` in ``lf``'s dtype (no batch dimension if ``lf`` had none) and, with
        ``return_mask``, the confidence ``(B, 1, N'y·A'y, N'x·A'x)``. Rays that no source ray reaches and planar
        translation has no data for are 0.

    Example:
        >>> f = Frame(hogels=16, directions=3, fov_deg=20, size=4.0)
        >>> lf = torch.rand(1, 3, *f.image_shape)
        >>> out = depth_translate(lf, f, f.replace(directions=5), torch.zeros(1, 1, 16, 16))
        >>> out.shape
        torch.Size([1, 3, 80, 80])
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES} for depth_translate, got {mode!r}")
    check_light_field(lf, src)
    frame_d = src if disparity_frame is None else disparity_frame
    unbatched = lf.ndim == 3
    x = lf[None] if unbatched else lf
    batch, channels = x.shape[:2]
    disp = check_disparity(disparity, frame_d, batch).to(torch.promote_types(x.dtype, torch.float32))
    planar = translate(x, src, dst, mode=mode)
    dz = torch.full((batch,), dst.z - src.z, dtype=torch.float64)
    z_src, z_dst = torch.full((batch,), src.z, dtype=torch.float64), dz + src.z
    to_y = y_disparity(frame_d)
    (a, b, _), (c, d, _), _ = frame_d.affine(0).tolist()
    nearer = 1.0 if a * d - b * c > 0 else -1.0  # the distance from D's plane falls as u grows where a·d - b·c > 0
    own_lines = [_flat(ray_lines(src, z_src, frame_d, axis)) for axis in (0, 1)]
    lines = [_flat(ray_lines(dst, z_dst, frame_d, axis)) for axis in (0, 1)]
    taps = [_tap_coefficients(src, z_src, frame_d, axis) for axis in (0, 1)]
    planar_j, valid = _planar_directions(src, dst, dz)
    # one march for the source's rays and the destination's, so that a ray of both meets the same surface
    ends = _ends(disp, nearer)
    count = max(_march_count(*both, ends, to_y, MARCH_SPACING) for both in (own_lines, lines)) \
        if batch else 1  # (an empty batch has no rays to march)
    if _fast_path(x, disp, src):  # the surfaces (which carry no gradient here) and the way back from the C++ kernel
        state = depth_kernel.Surface(disp, _edges(disp), ends, REFINE_STEPS, VISIBILITY_TOLERANCE, nearer, to_y)
        # the surface each source ray meets itself, written into one more channel of the light field (its visibility
        # test: (B, C + 1, H·W), no copy of the two together), then the one each destination ray meets
        stack = new_output((batch, channels + 1, x.shape[-2] * x.shape[-1]), torch.float32)[0]
        stack[:, :channels] = x.flatten(2)
        depth_kernel.surface(state, *own_lines, count, src.directions,
                             out=stack[:, channels].view(batch, *x.shape[-2:]))
        u = depth_kernel.surface(state, *lines, count, dst.directions)
        image, mask = depth_kernel.guided(state, *lines, u, stack, src.hogels, src.directions, taps, planar_j, mode,
                                          planar, valid, _PLANAR_WEIGHT, in_place=True,  # (planar's own memory)
                                          confidence=return_mask)
    else:
        own = surface_disparity(disp, *own_lines, to_y, nearer, count=count, directions=src.directions)
        stack = torch.cat([x.to(disp.dtype), own[:, None]], dim=1).flatten(2)  # (B, C + 1, H·W)
        chunk = max(1, _RAYS_PER_CHUNK // dst.image_shape[1])
        # blocks of rows, each ray seeded as in the whole frame's splat (whose 3×3 neighbourhoods cross the blocks)
        seeds = _splat(disp, *lines, dst.directions, to_y, nearer)
        sums = []
        for r0 in range(0, dst.image_shape[0], chunk):
            rows = tuple(v[:, r0:r0 + chunk] for v in lines[1])
            u = surface_disparity(disp, lines[0], rows, to_y, nearer, count=count, seed=seeds[:, r0:r0 + chunk])
            sums.append(_guided(stack, src, u, lines[0], rows, to_y, taps[0], taps[1], planar_j[0],
                                planar_j[1][:, r0:r0 + chunk], mode))
        value, weight = (torch.cat(parts, dim=2) for parts in zip(*sums))
        blend = _PLANAR_WEIGHT * ray_mask(*valid).to(x.dtype)  # translate's mask, as translate makes it
        image = (value + blend * planar.to(value.dtype)) / (weight + blend).clamp(min=1e-30)
        mask = weight.clamp(max=1)
    image = image.to(lf.dtype)[0] if unbatched else image.to(lf.dtype)
    if not return_mask:
        return image
    return image, (mask.to(lf.dtype)[0] if unbatched else mask.to(lf.dtype))


def _planar_directions(src: Frame, dst: Frame, dz: Tensor) -> tuple[list[Tensor], list[Tensor]]:
    """The planar translation's source direction of each column ``(B, K)`` and row ``(B, R)`` (float64), and
    where it has data on that axis (bool, the same shapes): translate's mask is the outer product of the two
    (:func:`lftorch.translation.ray_mask`), its rule :func:`lftorch.kernels.taps.in_band` at the same positions."""
    directions, valid = [], []
    for axis in (0, 1):
        i, j = source_coordinates(src, dst, axis, dz)  # (B, N', A')
        directions.append(j.flatten(1))
        valid.append(in_band(i, j, src.hogels[axis], src.directions[axis]).flatten(1))
    return directions, valid


def _fast_path(lf: Tensor, disparity: Tensor, src: Frame) -> bool:
    """Whether the C++ kernel runs: float32 on the CPU, no gradient needed, a source frame the kernel takes
    (:func:`lftorch.kernels.depth.takes`) and the kernel built. It then finds the surfaces and runs the way back."""
    needs_grad = torch.is_grad_enabled() and (lf.requires_grad or disparity.requires_grad)
    return (not needs_grad and lf.device.type == "cpu" and lf.dtype == disparity.dtype == torch.float32
            and depth_kernel.takes(src.hogels, src.directions) and depth_kernel.available())


def _flat(lines: tuple[Tensor, Tensor]) -> tuple[Tensor, Tensor]:
    """``(p, q)`` ``(B, N, A)`` -> ``(B, N·A)``: the integral image's column (or row) order ``h·A + a``."""
    return tuple(v.flatten(1) for v in lines)


def _guided(stack: Tensor, src: Frame, u: Tensor, lines_x, lines_y, to_y, taps_x: Tensor, taps_y: Tensor,
            j_x: Tensor, j_y: Tensor, mode: str) -> tuple[Tensor, Tensor]:
    """The visibility-weighted sum over the direction taps of a block of destination rays, and its weight.

    Args:
        stack: the source light field with its own surface disparity as last channel, ``(B, C + 1, H·W)``.
        u: the disparity of the surface each ray meets (:func:`surface_disparity`), ``(B, R, K)``.
        lines_x, lines_y: the rays' lines, ``(B, K)`` (columns) and ``(B, R)`` (rows).
        taps_x, taps_y: :func:`_tap_coefficients` of the source's axes.
        j_x, j_y: the planar source direction of each column ``(B, K)`` and row ``(B, R)``.

    Returns:
        ``(sum (B, C, R, K), weight (B, 1, R, K))``.
    """
    u_y = _to_y(u, to_y)
    dtype = u.dtype
    h_x = lines_x[0].to(dtype)[:, None] + lines_x[1].to(dtype)[:, None] * u
    h_y = lines_y[0].to(dtype)[:, :, None] + lines_y[1].to(dtype)[:, :, None] * u_y
    (nx, ny), (ax, ay) = src.hogels, src.directions
    width = nx * ax
    channels = stack.shape[1] - 1
    total = stack.new_zeros(stack.shape[0], channels, *u.shape[1:])
    weight = stack.new_zeros(stack.shape[0], 1, *u.shape[1:])
    directions = "bilinear" if mode == "bicubic" else mode  # bicubic is cubic in hogels alone
    for jx, wx in _direction_taps(j_x, ax, directions):
        cx = taps_x.gather(1, jx[..., None].expand(-1, -1, 4)).to(dtype)[:, None]  # (B, 1, K, 4)
        i_x = (h_x - cx[..., 0] - cx[..., 2] * u) / (cx[..., 1] + cx[..., 3] * u)
        for jy, wy in _direction_taps(j_y, ay, directions):
            cy = taps_y.gather(1, jy[..., None].expand(-1, -1, 4)).to(dtype)[:, :, None]  # (B, R, 1, 4)
            i_y = (h_y - cy[..., 0] - cy[..., 2] * u_y) / (cy[..., 1] + cy[..., 3] * u_y)
            inside = (i_x >= -0.5) & (i_x <= nx - 0.5) & (i_y >= -0.5) & (i_y <= ny - 0.5)
            sample = _sample(stack, i_x.clamp(0, nx - 1), i_y.clamp(0, ny - 1), jx[:, None], jy[:, :, None],
                             ax, ay, width, mode)
            seen = torch.exp(-((sample[:, -1:] - u[:, None]) / VISIBILITY_TOLERANCE).square())
            direction = wx.to(dtype)[:, None, None] * wy.to(dtype)[:, None, :, None]
            w = direction * seen * inside[:, None]
            # a tap outside or of direction weight 0 adds nothing, as in the C++ kernel (0·NaN would add a NaN)
            total = total + torch.where(inside[:, None] & (direction != 0), w * sample[:, :-1], 0)
            weight = weight + w
    return total, weight


def _sample(stack: Tensor, i_x: Tensor, i_y: Tensor, j_x: Tensor, j_y: Tensor, ax: int, ay: int, width: int,
            mode: str) -> Tensor:
    """``stack (B, C, H·W)`` read at hogels ``(i_x, i_y)`` ``(B, R, K)`` (inside the hogel range) of directions
    ``(j_x, j_y)`` (broadcast to it), in ``mode`` between hogels (:func:`_hogel_taps`). In ``"bicubic"`` the last
    channel, the rays' own surface disparity, is read bilinearly, and so are the others where the 4×4 hogels read
    span an occluding edge (their own surfaces' range exceeds ``2·VISIBILITY_TOLERANCE``, :func:`_edges`' rule): a
    cubic read assumes one smooth surface under its footprint, and across an edge its outer taps, with weights up to
    a tenth, would bring in the other surface. Returns ``(B, C, R, K)``."""
    nx, ny = width // ax, stack.shape[-1] // width // ay
    taps_x, taps_y = _hogel_taps(i_x, nx, mode), _hogel_taps(i_y, ny, mode)
    if mode != "bicubic":
        result = None
        for hy, wy in taps_y:
            for hx, wx in taps_x:
                value = _gather(stack, hx, hy, j_x, j_y, ax, ay, width)
                value = value if wx is None else value * (wx * wy)[:, None]
                result = value if result is None else result + value
        return result
    # the bilinear taps are the cubic's inner two per axis (offsets 0 and 1): the same hogels, read once
    linear_x, linear_y = _hogel_taps(i_x, nx, "bilinear"), _hogel_taps(i_y, ny, "bilinear")
    cubic_sum, linear_sum, high, low = 0, 0, None, None
    for ty, (hy, wy) in enumerate(taps_y):
        for tx, (hx, wx) in enumerate(taps_x):
            value = _gather(stack, hx, hy, j_x, j_y, ax, ay, width)
            cubic_sum = cubic_sum + value[:, :-1] * (wx * wy)[:, None]
            if 1 <= tx <= 2 and 1 <= ty <= 2:
                linear_sum = linear_sum + value * (linear_x[tx - 1][1] * linear_y[ty - 1][1])[:, None]
            own = value[:, -1:]
            high, low = (own, own) if high is None else (torch.maximum(high, own), torch.minimum(low, own))
    one_surface = (high - low) <= 2 * VISIBILITY_TOLERANCE
    return torch.cat([torch.where(one_surface, cubic_sum, linear_sum[:, :-1]), linear_sum[:, -1:]], dim=1)


def _gather(stack: Tensor, hx: Tensor, hy: Tensor, j_x: Tensor, j_y: Tensor, ax: int, ay: int, width: int) -> Tensor:
    """``stack (B, C, H·W)`` at the whole hogels ``(hx, hy)`` (floats) of directions ``(j_x, j_y)``:
    ``(B, C, R, K)``."""
    index = (hy.long() * ay + j_y) * width + hx.long() * ax + j_x  # (B, R, K)
    batch, channels = stack.shape[:2]
    flat = index.flatten(1)[:, None].expand(-1, channels, -1)
    return stack.gather(2, flat).view(batch, channels, *index.shape[1:])


def _hogel_taps(i: Tensor, n: int, mode: str) -> list[tuple[Tensor, Tensor | None]]:
    """``[(hogel, weight), ...]``: the hogels (as floats) that interpolate positions ``i`` (already clamped into
    ``[0, n − 1]``) of an axis of ``n`` hogels, and their weights (``None`` for the one tap of ``"nearest"``):
    translate's rules (:mod:`lftorch.kernels.taps`), the taps at :func:`~lftorch.kernels.taps.tap_offsets` from
    ``floor(i)`` clamped to the edge, linear or Keys' cubic (:func:`~lftorch.kernels.taps.cubic`) weights."""
    if mode == "nearest":
        return [(torch.floor(i + 0.5), None)]
    base = i.floor()
    part = i - base
    weights = [1 - part, part] if mode == "bilinear" else [cubic(part - o) for o in tap_offsets(mode)]
    return [((base + o).clamp(0, n - 1), w) for o, w in zip(tap_offsets(mode), weights)]


class DepthTranslation(nn.Module):
    """:func:`depth_translate` as a module: ``DepthTranslation(src, dst)(lf, disparity)``.

    Args:
        src, dst: the frames; dst at ``dst.z``.
        disparity_frame: the frame of the disparity maps (default ``src``).
        mode: ``"bilinear"``, ``"bicubic"`` or ``"nearest"``.
        return_mask: return ``(out, confidence)``.

    Shape:
        - lf: ``(B, C, Ny·Ay, Nx·Ax)``; disparity: ``(B, 1, N_y, N_x)`` or ``(1, 1, N_y, N_x)``.
        - out: ``(B, C, N'y·A'y, N'x·A'x)``; confidence ``(B, 1, N'y·A'y, N'x·A'x)``.
    """

    def __init__(self, src: Frame, dst: Frame, disparity_frame: Frame | None = None, mode: str = "bilinear",
                 return_mask: bool = False):
        super().__init__()
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES} for depth_translate, got {mode!r}")
        self.src, self.dst, self.disparity_frame = src, dst, disparity_frame
        self.mode, self.return_mask = mode, return_mask

    def forward(self, lf: Tensor, disparity: Tensor) -> Tensor | tuple[Tensor, Tensor]:
        return depth_translate(lf, self.src, self.dst, disparity, self.disparity_frame, mode=self.mode,
                               return_mask=self.return_mask)

    def extra_repr(self) -> str:
        return f"src={self.src.describe()}, dst={self.dst.describe()}, mode={self.mode!r}"

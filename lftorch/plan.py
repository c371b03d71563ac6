"""Model only what a scene requires: depth of field and frame placement (the README's section of that name).

A scene point at depth ``z`` is seen by neighbouring directions of a frame at hogels a disparity apart
(:func:`lftorch.augment.disparity`; positive in front of the frame, the HCI benchmark's disparity on its frame).
Where that is at most one hogel the frame keeps the point at full spatial resolution (:func:`depth_of_field`);
beyond, the point blurs over ``|disparity|`` hogels. Per axis, with the frame's affine map
``x = x0 + a·i + b·j``, ``t = t0 + c·i + d·j`` and ``s = z − z_frame``::

    disparity(z) = −(b + d·s) / (a + c·s)

For a parallel frame (``a = p``, ``d = Δt``, ``b = c = 0``) that is ``−Δt·s/p``: full resolution for
``|s| ≤ p/Δt``, linear in depth. For a frame converging on ``z_c`` (a camera array, ``c = p/(z_f − z_c)``) it is
``−(Δt·(z_f − z_c)/p)·(1 − (z_f − z_c)/(z − z_c))``: linear in inverse depth ``1/(z − z_c)``, so the best plane
for a depth range lies at the middle of its disparities — the middle of ``1/(z − z_c)``, not of ``z``.

Three planners:

- :func:`frame_for_depth` (and :func:`frame_for_depth_map`, :func:`frame_for_disparity`, :func:`frame_for_scene`
  without a budget): the plane and the fewest directions that keep a depth range at full detail;
- :func:`frame_for_depth_map` / :func:`frame_for_disparity` with ``directions``: the plane that loses least for
  that budget, weighted by where the image's texture is;
- :func:`frame_for_light_field`: from a dense light field alone, the plane (for a budget) or the fewest
  directions (for a PSNR target) whose round trip (:mod:`lftorch.roundtrip`) loses least, searched in disparity
  (inverse depth) from coarse to fine.

Every planned frame is the capture's frame moved with its fan of directions kept on the same points (for a
camera array: on the cameras) and its hogels on the same pixels (its size scaled with the distance from them),
with fewer directions.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from .disparity import disparity
from .frame import Frame
from .roundtrip import round_trip_psnr
from .scene import Scene

__all__ = ["plane_at_disparity", "depth_of_field", "reduced_frame", "frame_for_depth", "depth_range",
           "frame_for_depth_map", "frame_for_disparity", "frame_for_scene", "frame_for_light_field",
           "pixel_count", "shift_error", "DISPARITY_SEARCH"]

# The planes frame_for_light_field searches by default: disparities of the capture, hogels per direction step.
DISPARITY_SEARCH = (-4.0, 4.0)


def _axis_coefficients(frame: Frame, axis: int) -> tuple[float, float, float, float]:
    """``(a, b, c, d)`` of ``x = x0 + a·i + b·j``, ``t = t0 + c·i + d·j`` at the frame's own plane."""
    (a, b, _), (c, d, _), _ = frame.affine(axis).tolist()
    return a, b, c, d


def plane_at_disparity(frame: Frame, value: Tensor | float, axis: int = 0) -> Tensor | float:
    """The depth ``z`` at which the disparity (:func:`lftorch.augment.disparity`) of ``axis`` is ``value``
    (a float, or a tensor of them)."""
    a, b, c, d = _axis_coefficients(frame, axis)
    denominator = d + value * c
    if bool(torch.any(torch.as_tensor(denominator) == 0)):
        raise ValueError(f"no depth has disparity {-d / c:g} on axis {axis} of {frame.describe()} (that of infinity)")
    return frame.z - (value * a + b) / denominator


def _full_detail_offsets(a: float, b: float, c: float, d: float) -> tuple[float, float]:
    """The interval of ``s`` where ``|b + d·s| ≤ |a + c·s|`` (``|disparity| ≤ 1``) around ``s0 = −b/d``, the depth of
    zero disparity (``±inf`` where it is unbounded).

    The disparity ``−(b + d·s)/(a + c·s)`` is monotone between its pole (``s = −a/c``, the convergence plane) and
    either infinity, and 0 at ``s0``; so the depths at full detail next to ``s0`` run from the nearest boundary
    below it to the nearest above, the boundaries being where ``b + d·s = ±(a + c·s)`` (the pole lies beyond one
    of them). Centred on ``s0``, not on the frame: a calibrated frame (a plenoptic camera's, whose plane is not
    where its lenslets focus) may see its own plane with a disparity of many hogels.
    """
    if d == 0:
        raise ValueError("a frame whose directions do not change its rays' slopes has no depth of field")
    centre = -b / d
    roots = [(a - b) / (d - c) if d != c else None, -(a + b) / (d + c) if d != -c else None]
    lo = max((r for r in roots if r is not None and r < centre), default=-math.inf)
    hi = min((r for r in roots if r is not None and r > centre), default=math.inf)
    return lo, hi


def depth_of_field(frame: Frame) -> tuple[float, float]:
    """``(z_near, z_far)``: the depths that both axes keep at full spatial resolution (``|disparity| ≤ 1`` hogel),
    around the depth each axis sees with zero disparity.

    ``z ± p/Δt`` for a parallel frame; for a frame converging on ``z_c``, symmetric in ``1/(z − z_c)`` about the
    frame (and ``z_far = inf`` where neighbouring directions' points on the convergence plane are at most a hogel
    apart, ``Δt·(z_f − z_c) ≤ p``: even a point at infinity then stays within a hogel). A general (calibrated)
    frame's range need not contain its own plane. Checked against the disparity of points in the tests.

    Raises:
        ValueError: where no depth keeps both axes at full detail (their ranges do not meet).
    """
    near, far, ranges = -math.inf, math.inf, []
    for axis in (0, 1):
        lo, hi = _full_detail_offsets(*_axis_coefficients(frame, axis))
        ranges.append((frame.z + lo, frame.z + hi))
        near, far = max(near, frame.z + lo), min(far, frame.z + hi)
    if near > far:
        raise ValueError(f"no depth keeps both axes of {frame.describe()} at full detail: x has {ranges[0]}, "
                         f"y has {ranges[1]}")
    return near, far


def reduced_frame(frame: Frame, z: float, directions: int | tuple[int, int] | None = None) -> Frame:
    """The frame every planner returns: ``frame`` moved to the plane ``z``, with ``directions`` (default: its own).

    Its directions stay on the points they converge on (a camera array's cameras:
    ``Frame.moved(dz, keep="convergence")``) and its hogels on the same pixels: on a converging axis the size scales
    with the distance from the convergence plane, so the frame covers what the capture covers (one that saw less
    would lose the views' edges).

    Example:
        >>> f = Frame(hogels=64, directions=9, fov_deg=6, size=8.0, z=10.0, convergence=0.0)
        >>> g = reduced_frame(f, 8.0, 3)
        >>> g.directions, g.size
        ((3, 3), (6.4, 6.4))
    """
    for zc in frame.convergence_z:
        if zc is not None and (z - zc) * (frame.z - zc) <= 0:
            raise ValueError(f"cannot move {frame.describe()} to z = {z:g}: its rays converge at z = {zc:g}, "
                             f"between the two planes")
    moved = frame.moved(z - frame.z, keep="convergence")
    scale = [1.0 if zc is None else (z - zc) / (frame.z - zc) for zc in frame.convergence_z]
    moved = moved.replace(size=tuple(w * k for w, k in zip(frame.size, scale)))
    return moved if directions is None else moved.replace(directions=directions)


def _check_range(frame: Frame, z_near: float, z_far: float) -> None:
    if not (math.isfinite(z_near) and math.isfinite(z_far)) or z_near > z_far:
        raise ValueError(f"need finite z_near <= z_far, got {z_near}, {z_far}")
    for convergence in frame.convergence_z:
        if convergence is not None and (z_near - convergence) * (z_far - convergence) <= 0:
            raise ValueError(f"the depth range {z_near:g} … {z_far:g} reaches the plane z = {convergence:g} "
                             f"where the rays of {frame.describe()} converge")


def _middle_plane(frame: Frame, z_near: float, z_far: float) -> float:
    """The plane whose x-disparity is the mean of ``z_near``'s and ``z_far``'s.

    Disparity is affine in ``z`` on a parallel axis and in ``1/(z − z_c)`` on one converging at ``z_c`` (a ratio
    of affine functions of ``z`` with its pole at ``z_c``), so the plane is the middle in that coordinate.
    """
    convergence = frame.convergence_z[0]
    if convergence is None:
        return (z_near + z_far) / 2
    return convergence + 2 / (1 / (z_near - convergence) + 1 / (z_far - convergence))


def frame_for_depth(frame: Frame, z_near: float, z_far: float) -> Frame:
    """The frame that keeps a scene in ``[z_near, z_far]`` at full detail with the fewest directions.

    ``frame`` moved (:func:`reduced_frame`) to the plane whose disparity is the middle of the range's, with per axis
    ``max(1, ceil(A·|disparity|))`` directions, the disparity of the range's ends on the moved ``A``-direction
    frame. For a parallel frame: ``z`` at the middle of the range, ``ceil((z_far − z_near)·tan(fov/2)/pitch)``
    directions; for a convergent one the middle in ``1/(z − z_c)``.
    """
    _check_range(frame, z_near, z_far)
    planned = reduced_frame(frame, _middle_plane(frame, z_near, z_far))
    # a hair of slack so that a span that is an exact multiple of the pitch does not round up
    directions = tuple(max(1, math.ceil(a * max(abs(float(disparity(planned, z, axis))) for z in (z_near, z_far))
                                        - 1e-9)) for axis, a in enumerate(frame.directions))
    return planned.replace(directions=directions)


def depth_range(depth: Tensor, percentiles: tuple[float, float] = (1.0, 99.0)) -> tuple[float, float]:
    """A robust ``(z_near, z_far)`` of a depth map: the given percentiles of its finite values."""
    values = _finite(depth)
    lo, hi = torch.quantile(values, torch.tensor([p / 100 for p in percentiles], dtype=torch.float64)).tolist()
    return lo, hi


def _finite(values: Tensor) -> Tensor:
    values = torch.as_tensor(values, dtype=torch.float64).flatten()
    values = values[torch.isfinite(values)]
    if values.numel() == 0:
        raise ValueError("the depth map has no finite value")
    return values


# Shifts (hogels) at which shift_error tabulates an image: past the last one a shifted copy no longer overlaps the
# texture of any scene this planner is for, and the loss stays at its last value.
_SHIFTS = torch.arange(0, 8.001, 0.25, dtype=torch.float64)


def shift_error(image: Tensor, shifts: Tensor = _SHIFTS) -> Tensor:
    """``(S, H, W)``: per pixel, the squared change of ``image`` (summed over channels) when shifted by each of
    ``shifts`` hogels, averaged over a shift along x and one along y (linear interpolation, edges repeated).

    What a point of that texture loses when it is blurred over a shift: it grows as the squared gradient for small
    shifts and saturates at the texture's contrast once the shifted copy no longer overlaps it.
    """
    image = torch.as_tensor(image, dtype=torch.float64)
    image = image[None] if image.ndim == 2 else image
    if image.ndim != 3:
        raise ValueError(f"image must be (C, H, W) or (H, W), got shape {tuple(image.shape)}")

    def shifted(value: float, dim: int) -> Tensor:
        size = image.shape[dim]
        whole, part = math.floor(value), value - math.floor(value)
        take = lambda k: image.index_select(dim, (torch.arange(size) + k).clamp(0, size - 1))  # noqa: E731
        return (1 - part) * take(whole) + part * take(whole + 1)

    return torch.stack([(((shifted(v, 2) - image) ** 2).sum(0) + ((shifted(v, 1) - image) ** 2).sum(0)) / 2
                        for v in shifts.tolist()])


def _interpolate_table(table: Tensor, shifts: Tensor, at: Tensor) -> Tensor:
    """``table (S, P)`` tabulated at the evenly spaced ``shifts``, read at ``at (P,)`` (clamped to the last)."""
    step = float(shifts[1] - shifts[0])
    position = (at / step).clamp(max=len(shifts) - 1)
    below = position.floor().long().clamp(max=len(shifts) - 2)
    part = position - below
    return (1 - part) * table.gather(0, below[None])[0] + part * table.gather(0, (below + 1)[None])[0]


def _best_plane_for_budget(frame: Frame, depth: Tensor, image: Tensor, directions: tuple[int, int],
                           percentiles: tuple[float, float], candidates: int = 241, bins: int = 2048) -> Frame:
    """The frame, moved and reduced to ``directions``, whose blur of the depth map's points loses least of the
    image's texture (:func:`shift_error`), among ``candidates`` planes evenly spaced in disparity over the range.

    Pixels are pooled by their disparity into ``bins`` over twice the range (outliers into the end bins): a
    pixel's loss depends on its texture and its blur, and the blur only on its disparity.
    """
    depth = torch.as_tensor(depth, dtype=torch.float64)
    table = shift_error(image)
    if table.shape[1:] != depth.shape:
        raise ValueError(f"the image is {tuple(table.shape[1:])} pixels, the depth map {tuple(depth.shape)}")
    keep = torch.isfinite(depth)
    near, far = depth_range(depth[keep], percentiles)
    _check_range(frame, near, far)
    lo, hi = sorted(float(disparity(frame, z)) for z in (near, far))
    edge, width = lo - (hi - lo) / 2, 2 * (hi - lo) / bins
    if width == 0:  # a flat scene: its own plane
        return reduced_frame(frame, near, directions)
    index = ((disparity(frame, depth[keep]) - edge) / width).floor().long().clamp(0, bins - 1)
    pooled = torch.zeros(len(_SHIFTS), bins, dtype=torch.float64).index_add_(1, index, table[:, keep])
    centres = plane_at_disparity(frame, edge + (torch.arange(bins, dtype=torch.float64) + 0.5) * width)
    best = None
    for value in torch.linspace(lo, hi, candidates).tolist():
        reduced = reduced_frame(frame, plane_at_disparity(frame, value), directions)
        blur = torch.stack([disparity(reduced, centres, axis).abs() for axis in (0, 1)]).amax(0)
        # a direction of the capture between two kept ones sees the point's copies up to half a step away
        cost = float(_interpolate_table(pooled, _SHIFTS, blur / 2).sum())
        if best is None or cost < best[0]:
            best = (cost, reduced)
    return best[1]


def frame_for_depth_map(frame: Frame, depth: Tensor, percentiles: tuple[float, float] = (1.0, 99.0), *,
                        directions: int | tuple[int, int] | None = None, image: Tensor | None = None) -> Frame:
    """A frame for a scene given as a depth map ``(H, W)`` (absolute ``z`` per pixel of a view of it).

    Args:
        frame: the capture's frame.
        depth: the depth map; non-finite values are ignored.
        percentiles: the robust range of the depth map (:func:`depth_range`).
        directions: a budget of directions per axis. Without it: :func:`frame_for_depth` for the robust range —
            the fewest directions for full detail. With it: the plane where that many directions lose least of
            ``image``'s texture: each pixel is blurred over its ``|disparity|`` on the reduced frame, and loses what
            its neighbourhood changes under half that shift (:func:`shift_error`); the range is searched in 241
            planes evenly spaced in disparity.
        image: the view the depth map belongs to, ``(C, H, W)`` or ``(H, W)``; needed with ``directions``.
    """
    if directions is None:
        return frame_for_depth(frame, *depth_range(depth, percentiles))
    if image is None:
        raise ValueError("a budget of directions needs the image the depth map belongs to (its texture says "
                         "which depths matter)")
    budget = (directions, directions) if isinstance(directions, int) else tuple(directions)
    return _best_plane_for_budget(frame, depth, image, budget, percentiles)


def frame_for_disparity(frame: Frame, disparity: Tensor, params: dict,
                        percentiles: tuple[float, float] = (1.0, 99.0), *,
                        directions: int | tuple[int, int] | None = None, image: Tensor | None = None) -> Frame:
    """:func:`frame_for_depth_map` for an HCI benchmark disparity map (``params`` from ``parameters.cfg``).

    With ``directions``, pass the centre view as ``image`` so that the plane follows the scene's texture.
    """
    from .data import hci_disparity_to_depth

    depth = hci_disparity_to_depth(torch.as_tensor(disparity, dtype=torch.float64), params)
    return frame_for_depth_map(frame, depth, percentiles, directions=directions, image=image)


def frame_for_scene(frame: Frame, scene: Scene) -> Frame:
    """:func:`frame_for_depth` for the depth range of an analytic scene's rectangles."""
    return frame_for_depth(frame, *scene.depth_range)


def pixel_count(frame: Frame) -> int:
    """Samples of one channel of ``frame``'s light field: ``Nx·Ny·Ax·Ay``."""
    return math.prod(frame.hogels) * math.prod(frame.directions)


# ------------------------------------------------------------------------------------------ from a light field

# Coarse to fine: (candidates, step as a fraction of the searched range). The first level scans the whole range;
# each next one looks around the best so far with a finer step. Scores are of the luminance of a quarter of the
# views (the first half of the directions per axis: every offset from the kept directions occurs there) at full
# resolution — views averaged over hogels would favour the capture plane, where the round trip interpolates no hogel.
_SEARCH_LEVELS = ((9, 1 / 8), (5, 1 / 32), (3, 1 / 64), (3, 1 / 128))


def _reachable(frame: Frame, search: tuple[float, float]) -> tuple[float, float]:
    """``search`` clipped to planes on the frame's side of where its x-rays converge.

    There the disparity runs from that of infinity (``−d/c``) to ``±inf`` at the convergence point; the clip keeps
    a tenth of the way to infinity's, where the moved frame's directions would be nearly parallel.
    """
    a, _, c, d = _axis_coefficients(frame, 0)
    lo, hi = search
    if c != 0:
        infinity = -d / c
        lo, hi = (max(lo, 0.9 * infinity), hi) if infinity < 0 else (lo, min(hi, 0.9 * infinity))
    if not lo < hi:
        raise ValueError(f"no plane of the search range {search} lies on the side of {frame.describe()} where its "
                         f"rays have not yet converged (disparity of infinity {-d / c:g})")
    return lo, hi


def _search_plane(lf: Tensor, frame: Frame, directions: tuple[int, int], search: tuple[float, float],
                  border: int, mode: str) -> tuple[float, Frame]:
    """``(PSNR, frame)``: the plane, in steps of the capture's disparity, whose round trip onto ``directions``
    loses least (:data:`_SEARCH_LEVELS`), and its round-trip PSNR over all channels."""
    lo, hi = _reachable(frame, search)
    luminance = lf.mean(0, keepdim=True)
    quarter = tuple(v for a in frame.directions for v in (0, (a + 1) // 2))
    scores: dict[float, float] = {}

    def reduced(value: float) -> Frame:
        return reduced_frame(frame, plane_at_disparity(frame, value), directions)

    def score(value: float) -> float:
        if value not in scores:
            scores[value] = round_trip_psnr(luminance, frame, reduced(value), border=border, mode=mode,
                                            views=quarter)
        return scores[value]

    best = lo
    for index, (count, step) in enumerate(_SEARCH_LEVELS):
        step *= hi - lo
        first = best - step * (count - 1) / 2 if index else lo
        values = [min(hi, max(lo, first + k * step)) for k in range(count)]
        if index == 0 and lo <= 0 <= hi:
            values.append(0.0)  # the capture's own plane: planning never does worse than not planning
        best = max(values, key=score)
    planned = reduced(best)
    return round_trip_psnr(lf, frame, planned, border=border, mode=mode), planned


def frame_for_light_field(lf: Tensor, frame: Frame, directions: int | tuple[int, int] | None = None,
                          psnr: float | None = None, *, search: tuple[float, float] = DISPARITY_SEARCH,
                          border: int | None = None, mode: str = "bilinear",
                          disparity: Tensor | None = None) -> Frame:
    """The reduced frame that keeps most of a dense light field, found from the light field alone.

    The frame is ``frame`` moved to a plane with fewer directions (:func:`reduced_frame`); its loss is measured by
    the round trip onto it and back (:func:`lftorch.roundtrip.round_trip_psnr`, over all views, rays without data
    not scored). Planes are searched by the capture's disparity (linear in inverse depth), coarse to fine: 9 over
    the whole ``search`` range and the capture's own plane, then around the best with steps of 1/32, 1/64 and
    1/128 of it, each scored on the luminance of a quarter of the views; the result's PSNR is that of all channels
    and views.

    Args:
        lf: the dense light field ``(C, H, W)`` on ``frame``.
        frame: its frame.
        directions: a budget per axis: returns the best plane for it.
        psnr: a target in dB over all views: returns the fewest directions (the same count on both axes, at most
            the capture's) whose best plane reaches it. Give exactly one of ``directions`` and ``psnr``.
        search: the disparities (hogels per direction step of ``frame``) of the nearest and farthest plane tried.
        border: hogels cut from each side of every view before scoring; default a sixteenth of the views.
        mode: interpolation of the round trip.
        disparity: the scene's disparity on ``frame``'s centre view, ``(Ny, Nx)`` or ``(1, 1, Ny, Nx)`` (with
            ``psnr``): the way back is depth-guided (:func:`lftorch.depth_translation.depth_translate`), which
            follows the scene wherever the frame is, so the frame stays on the capture's plane and only the count
            of directions is searched.

    Example:
        >>> f = Frame(hogels=32, directions=4, fov_deg=10, size=8.0, z=10.0, convergence=0.0)
        >>> lf = torch.rand(1, *f.image_shape)
        >>> frame_for_light_field(lf, f, directions=2).directions
        (2, 2)
    """
    if (directions is None) == (psnr is None):
        raise ValueError("give exactly one of directions (a budget) and psnr (a target in dB)")
    if lf.ndim != 3 or tuple(lf.shape[-2:]) != frame.image_shape:
        raise ValueError(f"lf must be an integral image (C, {frame.image_shape[0]}, {frame.image_shape[1]}) of "
                         f"{frame.describe()}, got shape {tuple(lf.shape)}")
    if not search[0] < search[1]:
        raise ValueError(f"search must be (nearest, farthest) disparities with nearest < farthest, got {search}")
    border = min(frame.hogels) // 16 if border is None else border
    if disparity is not None:
        if psnr is None:
            raise ValueError("disparity= plans the fewest directions for a psnr= target (with depth the frame stays "
                             "on the capture's plane: for a budget of directions, reduced_frame(frame, frame.z, n))")
        for count in range(1, max(frame.directions) + 1):
            planned = reduced_frame(frame, frame.z, tuple(min(count, a) for a in frame.directions))
            if round_trip_psnr(lf, frame, planned, border=border, mode=mode, disparity=disparity) >= psnr:
                return planned
        return frame
    if directions is not None:
        budget = (directions, directions) if isinstance(directions, int) else tuple(directions)
        return _search_plane(lf, frame, budget, search, border, mode)[1]
    for count in range(1, max(frame.directions) + 1):
        budget = tuple(min(count, a) for a in frame.directions)
        reached, planned = _search_plane(lf, frame, budget, search, border, mode)
        if reached >= psnr:
            return planned
    return frame  # not reached: every direction at the capture's own plane gives the light field back (inf dB)

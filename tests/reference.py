"""An independent implementation of DESIGN.md §2, written from the formulas, for the tests.

It shares nothing with ``lftorch.translation`` or ``Frame.affine``: rays are built from the frame's parameters as
points the rays pass through (:func:`rays_at`), not from its matrices, and the 4D interpolation is either
``scipy.ndimage.map_coordinates`` on the full 4D array or an explicit tensor product of 1D interpolation weights.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from lftorch import Frame
from lftorch.kernels.taps import BAND_SLACK, CUBIC_A  # the one definition of the rules' constants


def rays_at(frame: Frame, axis: int, i, j, z: float | None = None):
    """``(x, t)`` of hogel ``i``, direction ``j`` (float arrays, broadcast) of one axis, with the frame at ``z``.

    Built as the frame's parameters describe it, from two families of points rather than one matrix: every ray of
    hogel ``i`` passes through a point ``P_i`` at ``z + hogel_depth``, every ray of direction ``j`` through a point
    ``Q_j`` on the convergence plane (or has one slope, on a parallel axis), and the central ray (central hogel and
    direction) crosses the frame at ``center`` with slope ``slope_center``. Spacings: hogels ``W/N`` apart on the
    frame along the central direction, directions ``2·tan(fov/2)/A`` apart in slope at the central hogel; signs
    from ``flip_hogels`` / ``flip_directions``.
    """
    z = frame.z if z is None else z
    n, a = frame.hogels[axis], frame.directions[axis]
    pitch = frame.size[axis] / n * (-1 if frame.flip_hogels[axis] else 1)
    step = 2 * math.tan(math.radians(frame.fov_deg[axis]) / 2) / a * (-1 if frame.flip_directions[axis] else 1)
    di, dj = np.asarray(i, float) - (n - 1) / 2, np.asarray(j, float) - (a - 1) / 2
    h = frame.hogel_depth[axis]
    zc = frame.convergence if not isinstance(frame.convergence, tuple) else frame.convergence[axis]
    centre_x, centre_t = frame.center[axis], frame.slope_center[axis]
    if zc is None:  # parallel: hogels pitch apart, directions one slope each
        p_i = centre_x + centre_t * h + pitch * di
        t = centre_t + step * dj
        return p_i - t * h, t
    s = zc - z
    # the central direction's rays cross the frame pitch apart and meet at Q_mid; the central hogel's rays are
    # step apart in slope and meet at P_mid
    q_mid, p_mid = centre_x + centre_t * s, centre_x + centre_t * h
    p_i = p_mid + pitch * (1 - h / s) * di  # the central-direction ray of hogel i meets z + h here
    q_j = q_mid + step * (s - h) * dj  # the central-hogel ray of direction j meets z_c here
    t = (q_j - p_i) / (s - h)
    return p_i - t * h, t


def pixel_rays(frame: Frame, axis: int, z: float | None = None):
    """``(x, t)`` of every (hogel, direction) of one axis, ``(N, A)`` arrays (:func:`rays_at` on the grid)."""
    n, a = frame.hogels[axis], frame.directions[axis]
    x, t = rays_at(frame, axis, np.arange(n)[:, None], np.arange(a)[None, :], z)
    return np.broadcast_to(x, (n, a)), np.broadcast_to(t, (n, a))


def source_index(src: Frame, dst: Frame, axis: int, dz: float):
    """Source ``(i, j)`` of each destination (hogel, direction), ``(N', A')`` arrays; ``dst`` at ``src.z + dz``.

    The source's rays are affine in ``(i, j)``; the system is solved with ``numpy.linalg.solve`` on the map
    :func:`rays_at` spans from three index points.
    """
    x_dst, t = pixel_rays(dst, axis, src.z + dz)
    x = x_dst - dz * t  # the ray where it crosses the source plane
    (x00, t00), (x10, t10), (x01, t01) = (rays_at(src, axis, i, j) for i, j in ((0, 0), (1, 0), (0, 1)))
    lin = np.array([[x10 - x00, x01 - x00], [t10 - t00, t01 - t00]], dtype=float)
    rhs = np.stack([x - x00, t - t00]).reshape(2, -1)
    i, j = np.linalg.solve(lin, rhs)
    return i.reshape(x.shape), j.reshape(x.shape)


def rays_inside(src: Frame, dst: Frame, dz: float, mode: str):
    """Rays of ``dst`` (``(H', W')`` bool) whose every ``mode`` interpolation tap in ``src`` lies inside ``src``'s
    samples (nearest: the whole band, bilinear: ``[0, n-1]``, bicubic: ``[1, n-2]``), where a crop and the whole
    it was cut from must agree. Exact ties of nearest sampling (half-way between two samples, rounded half to even:
    which of the two depends on the index offset) are left out."""
    margin = {"nearest": -0.5, "bilinear": 0.0, "bicubic": 1.0}[mode]
    inside = []
    for axis in (0, 1):
        i, j = source_index(src, dst, axis, dz)
        n, a = src.hogels[axis], src.directions[axis]
        tie = (np.abs(i % 1 - 0.5) < 1e-9) | (np.abs(j % 1 - 0.5) < 1e-9)
        tie &= mode == "nearest"
        inside.append(((i >= margin) & (i <= n - 1 - margin) & (j >= margin) & (j <= a - 1 - margin) & ~tie).ravel())
    return inside[1][:, None] & inside[0][None, :]


def _in_band(i, j, n, a, slack=BAND_SLACK):
    return (i >= -0.5 - slack) & (i <= n - 0.5 + slack) & (j >= -0.5 - slack) & (j <= a - 0.5 + slack)


def translate_map_coordinates(lf: np.ndarray, src: Frame, dst: Frame, dz: float, order: int = 1):
    """``lf (C, H, W)`` translated with ``map_coordinates`` on the 4D array ``(Ny, Ay, Nx, Ax)``.

    Returns ``(out (C, H', W'), mask (H', W'))``.
    """
    (nx, ny), (ax, ay) = src.hogels, src.directions
    (mx, my), (bx, by) = dst.hogels, dst.directions
    ix, jx = source_index(src, dst, 0, dz)
    iy, jy = source_index(src, dst, 1, dz)
    valid = _in_band(iy, jy, ny, ay)[:, :, None, None] & _in_band(ix, jx, nx, ax)[None, None]
    coords = [
        np.broadcast_to(np.clip(iy, 0, ny - 1)[:, :, None, None], valid.shape),
        np.broadcast_to(np.clip(jy, 0, ay - 1)[:, :, None, None], valid.shape),
        np.broadcast_to(np.clip(ix, 0, nx - 1)[None, None], valid.shape),
        np.broadcast_to(np.clip(jx, 0, ax - 1)[None, None], valid.shape),
    ]
    out = []
    for plane in lf.astype(np.float64):
        vol = plane.reshape(ny, ay, nx, ax)
        sampled = ndimage.map_coordinates(vol, coords, order=order, mode="nearest")
        out.append(np.where(valid, sampled, 0.0).reshape(my * by, mx * bx))
    return np.stack(out), valid.reshape(my * by, mx * bx)


def _cubic(t, a=CUBIC_A):
    """Keys' cubic convolution kernel (``a = CUBIC_A = -0.75``, as PyTorch's bicubic), written out on its own."""
    t = np.abs(t)
    return np.where(t <= 1, ((a + 2) * t - (a + 3)) * t * t + 1,
                    np.where(t < 2, ((a * t - 5 * a) * t + 8 * a) * t - 4 * a, 0.0))


def _weights_1d(u, n, mode):
    """Dense ``(len(u), n)`` interpolation weights of positions ``u`` (clamped into ``[0, n-1]``)."""
    u = np.clip(u, 0, n - 1)
    out = np.zeros((u.size, n))
    rows = np.arange(u.size)
    if mode == "nearest":
        np.add.at(out, (rows, np.rint(u).astype(int)), 1.0)
        return out
    f = np.floor(u)
    taps = range(0, 2) if mode == "bilinear" else range(-1, 3)
    for k in taps:
        idx = f + k
        w = np.maximum(0.0, 1 - np.abs(u - idx)) if mode == "bilinear" else _cubic(u - idx)
        np.add.at(out, (rows, np.clip(idx, 0, n - 1).astype(int)), w)
    return out


def axis_operator(src: Frame, dst: Frame, axis: int, dz: float, mode: str):
    """The linear map of one axis from source (hogel, direction) samples to destination ones:
    ``(N'·A', N·A)``, rows zero where the ray has no data."""
    i, j = source_index(src, dst, axis, dz)
    n, a = src.hogels[axis], src.directions[axis]
    wi = _weights_1d(i.ravel(), n, mode)
    wj = _weights_1d(j.ravel(), a, mode)
    op = (wi[:, :, None] * wj[:, None, :]).reshape(i.size, n * a)
    return op * _in_band(i, j, n, a).reshape(-1, 1)


def translate_tensor_product(lf: np.ndarray, src: Frame, dst: Frame, dz: float, mode: str):
    """``lf (C, H, W)`` translated as ``Op_y · L · Op_xᵀ``: 4D interpolation as a product of 1D weights."""
    op_x = axis_operator(src, dst, 0, dz, mode)
    op_y = axis_operator(src, dst, 1, dz, mode)
    return np.stack([op_y @ plane @ op_x.T for plane in lf.astype(np.float64)])


def random_general_frame(rng: np.random.Generator, z: float = 0.0, name: str | None = None) -> Frame:
    """A small frame with every general term drawn at random: per-axis convergence (or a parallel axis), oblique
    central ray, hogel depth, flipped hogel and direction indices."""
    pairs = lambda draw: tuple(draw() for _ in range(2))  # noqa: E731
    convergence = pairs(lambda: None if rng.random() < 0.3 else float(z + rng.choice([-1, 1]) * rng.uniform(2, 8)))
    return Frame(hogels=pairs(lambda: int(rng.integers(4, 9))), directions=pairs(lambda: int(rng.integers(3, 6))),
                 fov_deg=pairs(lambda: float(rng.uniform(20, 60))), size=pairs(lambda: float(rng.uniform(1, 3))),
                 z=z, center=pairs(lambda: float(rng.uniform(-0.3, 0.3))), convergence=convergence,
                 slope_center=pairs(lambda: float(rng.uniform(-0.2, 0.2))),
                 hogel_depth=pairs(lambda: float(rng.uniform(-0.5, 0.5))),
                 flip_hogels=pairs(lambda: bool(rng.random() < 0.5)),
                 flip_directions=pairs(lambda: bool(rng.random() < 0.5)), name=name)


# ---------------------------------------------------------------------------------------- the fused kernel's tables


def _merge_equal_lines(line, weight):
    """Per row of ``(P, n)`` taps: the distinct lines with a non-zero tap, ascending, each weight the sum of that
    line's taps in their order; padded with line 0, weight 0."""
    none = np.iinfo(np.int64).max
    key = np.where(weight != 0, line, none)
    order = np.argsort(key, axis=-1, kind="stable")
    key, weight = np.take_along_axis(key, order, -1), np.take_along_axis(weight, order, -1)
    lines, weights = np.zeros_like(line), np.zeros_like(weight)
    slot, previous, rows = np.full(len(line), -1), np.full(len(line), -1), np.arange(len(line))
    for t in range(line.shape[1]):  # column by column, so that each sum runs in the taps' order
        real = key[:, t] != none
        slot = slot + (real & (key[:, t] != previous))
        lines[rows[real], slot[real]] = key[real, t]
        weights[rows[real], slot[real]] += weight[real, t]
        previous = np.where(real, key[:, t], previous)
    return lines, weights


def _mean_of_sub_rays(line, weight, valid, k: int):
    """Taps of the ``(B, M·k, K·k)`` fine positions -> those of the ``(B, M, K)`` outputs, each the mean of its
    ``k×k`` sub-rays with data: their taps (sub-hogel, sub-direction, tap), the taps of one line merged."""
    b, (m, d), t = valid.shape[0], (s // k for s in valid.shape[1:]), line.shape[-1]
    regroup = lambda a: a.reshape(b, m, k, d, k, t).transpose(0, 1, 3, 2, 4, 5).reshape(b * m * d, k * k * t)  # noqa
    count = valid.reshape(b, m, k, d, k).sum(axis=(2, 4))
    lines, weights = _merge_equal_lines(regroup(line), regroup(weight) / np.maximum(count, 1).reshape(-1, 1))
    return lines.reshape(b, m * d, k * k * t), weights.reshape(b, m * d, k * k * t), count > 0


def fused_tables(coords_x, coords_y, hogels, directions, mode: str, gap: int, dtype=np.float32,
                 antialias: int = 1) -> dict:
    """The fused kernel's tables (``lftorch.kernels.fused.FusedTables``) built in numpy from ``axis_taps``'s taps,
    as the array formulation the C++ builder (``tables.cpp``) replaced: the reference it is compared with."""
    from lftorch.kernels.taps import axis_taps

    line_x, weight_x, valid_x = axis_taps(*(c.numpy() for c in coords_x), hogels[0], directions[0], mode)
    line_y, weight_y, valid_y = axis_taps(*(c.numpy() for c in coords_y), hogels[1], directions[1], mode)
    if antialias > 1:
        line_x, weight_x, valid_x = _mean_of_sub_rays(line_x, weight_x, valid_x, antialias)
        line_y, weight_y, valid_y = _mean_of_sub_rays(line_y, weight_y, valid_y, antialias)
    # rows: the non-zero taps of each output row as compressed rows over the batch
    used = weight_y != 0
    counts = used.sum(-1)
    ends = counts.reshape(-1).cumsum().reshape(counts.shape)
    tables = dict(row_ptr=np.concatenate([ends[:, :1] - counts[:, :1], ends], axis=1).astype(np.int32),
                  row_index=line_y[used].astype(np.int32), row_weight=weight_y[used].astype(dtype),
                  valid_x=valid_x, valid_y=valid_y)
    # columns: runs of needed columns per sample (closer than `gap` merged), taps as buffer positions
    width, batch = hogels[0] * directions[0], line_x.shape[0]
    used = weight_x != 0
    rank = used.cumsum(-1) - 1
    taps = max(1, int(rank[..., -1].max()) + 1) if used.size else 1
    b, k, t = np.nonzero(used)
    key = line_x[b, k, t] + b * width
    mark = np.zeros(batch * width, dtype=bool)
    mark[key] = True
    needed = np.flatnonzero(mark)
    starts = np.ones(needed.shape, dtype=bool)
    starts[1:] = (np.diff(needed) > gap) | (needed[1:] // width != needed[:-1] // width)
    first_of_run = np.flatnonzero(starts)
    last_of_run = np.append(first_of_run[1:] - 1, needed.size - 1)[:first_of_run.size]
    seg_first = needed[first_of_run]
    seg_length = needed[last_of_run] - seg_first + 1
    seg_ptr = np.zeros(batch + 1, dtype=np.int64)
    seg_ptr[1:] = np.bincount(seg_first // width, minlength=batch).cumsum()
    through = np.concatenate([[0], seg_length.cumsum()])
    sample_base = through[seg_ptr[:-1]]
    sample_length = through[seg_ptr[1:]] - sample_base
    seg_offset = through[:-1] - np.repeat(sample_base, np.diff(seg_ptr))
    run = np.searchsorted(seg_first, key, side="right") - 1
    position = np.repeat(sample_length.astype(np.int32).reshape(-1, 1, 1), taps, 1).repeat(line_x.shape[1], 2)
    position[b, rank[b, k, t], k] = seg_offset[run] + key - seg_first[run]
    col_weight = np.zeros((batch, taps, line_x.shape[1]), dtype=dtype)
    col_weight[b, rank[b, k, t], k] = weight_x[b, k, t]
    tables.update(seg_ptr=seg_ptr.astype(np.int32), seg_start=(seg_first % width).astype(np.int32),
                  seg_length=seg_length.astype(np.int32), buffer_length=int(sample_length.max()) if batch else 0,
                  col_index=position, col_weight=col_weight)
    return tables

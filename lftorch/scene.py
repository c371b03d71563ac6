"""Analytic scenes and their exact light fields: the ground truth for accuracy.

A :class:`Scene` is a set of textured rectangles parallel to the frame, each at its own depth ``z``, in
front of a background colour. A ray ``{(x + tx·s, y + ty·s, z + s)}`` takes the colour of the first
rectangle it meets as seen by a viewer at ``-z`` (the one with the smallest ``z`` that it crosses
inside its footprint), whichever side of the frame that rectangle is on: a light field describes lines,
so the same scene gives consistent light fields on every frame.

:func:`render` point-samples that at every pixel's ray (README: the geometry). Textures are sums of sinusoids,
band-limited by construction, so a frame's sampling — not the texture — sets the error of re-sampling.
Because a ray's hit point on a plane is separable in x and y and each sinusoid factors into x and y
terms, a rectangle's image is a small matrix product: rendering 12000×12000 rays takes seconds.
"""

from __future__ import annotations

import dataclasses
import math

import torch
from torch import Tensor

from .frame import Frame

__all__ = ["Texture", "Rectangle", "Scene", "render", "render_view", "shade", "demo_scene", "random_texture"]


@dataclasses.dataclass(frozen=True)
class Texture:
    """``colour(u, v) = base + Σ_k amplitude_k · sin(2π (fu_k·u + fv_k·v) + phase_k)`` per channel.

    Args:
        base: ``(C,)`` mean colour.
        frequencies: ``(K, 2)`` cycles per unit length along u (x) and v (y).
        phases: ``(K,)`` radians.
        amplitudes: ``(K, C)``.
    """

    base: tuple[float, ...]
    frequencies: tuple[tuple[float, float], ...] = ()
    phases: tuple[float, ...] = ()
    amplitudes: tuple[tuple[float, ...], ...] = ()

    @property
    def channels(self) -> int:
        return len(self.base)

    def _waves(self, device=None) -> tuple[Tensor, Tensor, Tensor]:
        """Frequencies ``(K, 2)``, phases ``(K,)`` and amplitudes ``(K, C)`` as float64 tensors."""
        kw = dict(dtype=torch.float64, device=device)
        return (torch.tensor(self.frequencies, **kw).reshape(-1, 2), torch.tensor(self.phases, **kw).reshape(-1),
                torch.tensor(self.amplitudes, **kw).reshape(-1, self.channels))

    def factors(self, u: Tensor, v: Tensor) -> tuple[Tensor, Tensor]:
        """``(R, S)`` with ``colour[c, v_r, u_s] = base[c] + (R[c] @ S[c])[r, s]``.

        ``R (C, |v|, 2K)`` depends on the rows' ``v`` only and ``S (C, 2K, |u|)`` on the columns' ``u``:
        ``sin(a + b) = sin b · cos a + cos b · sin a`` splits each wave into a v-term and a u-term.
        """
        freq, phase, amp = self._waves(u.device)
        a = 2 * math.pi * u[:, None] * freq[:, 0] + phase  # (|u|, K)
        b = 2 * math.pi * v[:, None] * freq[:, 1]  # (|v|, K)
        row_terms = torch.cat([torch.sin(b), torch.cos(b)], dim=1)  # (|v|, 2K)
        col_terms = torch.cat([torch.cos(a), torch.sin(a)], dim=1).T  # (2K, |u|)
        weights = torch.cat([amp, amp], dim=0).T[:, None, :]  # (C, 1, 2K)
        return row_terms[None] * weights, col_terms.expand(self.channels, -1, -1)

    def __call__(self, u: Tensor, v: Tensor) -> Tensor:
        """The colour at points ``(u, v)`` of any one shape: ``(C, *shape)``, float64 (a direct reference)."""
        freq, phase, amp = self._waves(u.device)
        waves = torch.sin(2 * math.pi * (u[..., None] * freq[:, 0] + v[..., None] * freq[:, 1]) + phase)
        return torch.tensor(self.base, dtype=torch.float64).reshape(-1, *([1] * u.ndim)) + torch.movedim(
            waves @ amp, -1, 0)


def random_texture(seed: int, max_frequency: float, waves: int = 8, channels: int = 3,
                   contrast: float = 0.35) -> Texture:
    """A reproducible random texture: ``waves`` sinusoids of up to ``max_frequency`` cycles per unit."""
    gen = torch.Generator().manual_seed(seed)
    base = 0.25 + 0.5 * torch.rand(channels, generator=gen, dtype=torch.float64)
    radius = max_frequency * torch.rand(waves, generator=gen, dtype=torch.float64).sqrt()
    angle = math.pi * torch.rand(waves, generator=gen, dtype=torch.float64)
    freq = torch.stack([radius * torch.cos(angle), radius * torch.sin(angle)], dim=1)
    phase = 2 * math.pi * torch.rand(waves, generator=gen, dtype=torch.float64)
    amp = torch.rand(waves, channels, generator=gen, dtype=torch.float64)
    amp = amp / amp.sum(0, keepdim=True) * contrast * torch.minimum(base, 1 - base) / 0.75
    return Texture(tuple(base.tolist()), tuple(map(tuple, freq.tolist())), tuple(phase.tolist()),
                   tuple(map(tuple, amp.tolist())))


@dataclasses.dataclass(frozen=True)
class Rectangle:
    """A textured rectangle parallel to the frame, at depth ``z``, centred at ``center = (x, y)``.

    ``size`` may be ``inf`` for a plane that fills the view. Texture coordinates are scene ``(x, y)``
    relative to the centre.
    """

    z: float
    center: tuple[float, float]
    size: tuple[float, float]
    texture: Texture


@dataclasses.dataclass(frozen=True)
class Scene:
    """Rectangles in front of a ``background`` colour ``(C,)`` (rays that meet nothing)."""

    rectangles: tuple[Rectangle, ...]
    background: tuple[float, ...] = (0.0, 0.0, 0.0)

    @property
    def channels(self) -> int:
        return len(self.background)

    @property
    def depth_range(self) -> tuple[float, float]:
        """``(z_near, z_far)`` of the rectangles."""
        zs = [r.z for r in self.rectangles]
        return (min(zs), max(zs))


def _frame_rays(frame: Frame, axis: int) -> tuple[Tensor, Tensor]:
    """Each pixel's ray of one axis, hogel-major ``(N·A,)``: its position on the frame's plane and its slope."""
    m = frame.affine(axis)
    n, a = frame.hogels[axis], frame.directions[axis]
    i = torch.arange(n, dtype=torch.float64).repeat_interleave(a)
    j = torch.arange(a, dtype=torch.float64).repeat(n)
    return m[0, 0] * i + m[0, 1] * j + m[0, 2], m[1, 0] * i + m[1, 1] * j + m[1, 2]


def shade(scene: Scene, rays_x: tuple[Tensor, Tensor], rays_y: tuple[Tensor, Tensor], z: float, *,
          ahead_only: bool = False, rows_per_chunk: int = 1024, progress: bool = False) -> Tensor:
    """The colour of every ray ``(x + tx·s, y + ty·s, z + s)`` formed from the per-axis rays.

    Args:
        rays_x: ``(x, tx)``, float64 ``(W,)``: positions at ``z`` and slopes of the columns' rays.
        rays_y: ``(y, ty)``, float64 ``(H,)``: the same for the rows.
        z: the plane the positions are given on.
        ahead_only: see only what lies beyond ``z`` (an eye at ``z``); otherwise the whole line counts.
        rows_per_chunk: rows shaded at once (bounds the memory to a few of those rows in float64).
        progress: show a progress bar over the chunks.

    Returns:
        ``(C, H, W)`` float32.
    """
    (x, tx), (y, ty) = rays_x, rays_y
    height, width = y.shape[0], x.shape[0]
    out = torch.empty(scene.channels, height, width, dtype=torch.float32)
    order = sorted((r for r in scene.rectangles if r.z > z or not ahead_only), key=lambda r: r.z)  # nearest first
    hits_x = [x + tx * (r.z - z) for r in order]
    hits_y = [y + ty * (r.z - z) for r in order]
    background = torch.tensor(scene.background, dtype=torch.float64)[:, None, None]
    starts = range(0, height, rows_per_chunk)
    if progress:
        from tqdm.auto import tqdm

        starts = tqdm(starts, desc="render", unit="chunk")
    for start in starts:
        stop = min(start + rows_per_chunk, height)
        colour = background.expand(-1, stop - start, width).clone()
        covered = torch.zeros(stop - start, width, dtype=torch.bool)
        for rect, hx, hy in zip(order, hits_x, hits_y):
            u = hx - rect.center[0]
            v = hy[start:stop] - rect.center[1]
            inside = (v.abs() <= rect.size[1] / 2)[:, None] & (u.abs() <= rect.size[0] / 2)[None, :]
            fresh = inside & ~covered
            if not bool(fresh.any()):
                continue
            row_factor, col_factor = rect.texture.factors(u, v)
            value = torch.tensor(rect.texture.base, dtype=torch.float64)[:, None, None] + row_factor @ col_factor
            colour = torch.where(fresh, value, colour)
            covered |= inside
        out[:, start:stop] = colour
    return out


def render(scene: Scene, frame: Frame, *, rows_per_chunk: int = 1024, progress: bool = False) -> Tensor:
    """The exact light field of ``scene`` on ``frame``, point-sampled at every pixel's ray.

    Returns:
        ``(C, Ny·Ay, Nx·Ax)`` float32, the integral image.
    """
    return shade(scene, _frame_rays(frame, 0), _frame_rays(frame, 1), frame.z, rows_per_chunk=rows_per_chunk,
                 progress=progress)


def render_view(scene: Scene, eye: tuple[float, float, float], fov_deg: float, size: tuple[int, int]) -> Tensor:
    """What a pinhole camera at ``eye`` looking along +z sees of ``scene``: ``(C, H, W)`` float32.

    Pixel ``(r, c)`` of a ``size = (W, H)`` image has slopes ``((c+0.5)/W·2−1)·tan(h/2)`` and
    ``((r+0.5)/H·2−1)·tan(h/2)·H/W`` (``h = fov_deg``, horizontal), the display simulator's convention
    (:func:`lftorch.view.render`); only what lies beyond the eye is seen.
    """
    from .view import pinhole_slopes

    sx, sy = pinhole_slopes(fov_deg, size)
    ex, ey, ez = (float(v) for v in eye)
    return shade(scene, (torch.full_like(sx, ex), sx), (torch.full_like(sy, ey), sy), ez, ahead_only=True)


def demo_scene(channels: int = 3) -> Scene:
    """The built-in scene of ``lftorch demo``: four textured cards between z = 0.4 and z = 2.5 in front
    of a textured wall at z = 4, sized for the seed's frames (Table 5.1, frame at z = 0 and 1)."""
    cards = [
        Rectangle(0.4, (-1.3, -0.9), (2.2, 1.6), random_texture(1, 1.2, channels=channels)),
        Rectangle(1.0, (0.9, 0.4), (2.6, 2.0), random_texture(2, 1.6, channels=channels)),
        Rectangle(1.7, (-0.6, 1.1), (3.0, 1.8), random_texture(3, 1.0, channels=channels)),
        Rectangle(2.5, (1.5, -1.4), (2.4, 2.4), random_texture(4, 0.8, channels=channels)),
    ]
    wall = Rectangle(4.0, (0.0, 0.0), (math.inf, math.inf), random_texture(5, 0.6, channels=channels))
    return Scene(tuple(cards) + (wall,), background=(0.0,) * channels)

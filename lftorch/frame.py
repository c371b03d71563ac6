"""The frame: where a light field's rays are sampled (shared/DESIGN.md §2).

A :class:`Frame` is an immutable value. Per axis (x with columns, y with rows) it holds the hogel count
``N``, direction count ``A``, field of view, physical width ``W`` and centre ``c``; the frame sits at
``z`` on the plane normal and may converge on the point ``(c, convergence)``. Every per-axis pair is
written ``(x, y)``, as in the JSON file.

For one axis, hogel ``i`` and direction ``j`` carry the ray ``{(x(i) + t·s, z + s)}`` with::

    x(i)    = c + ((i + 0.5) / N - 0.5) * W
    t(i, j) = ((j + 0.5) / A * 2 - 1) * tan(fov / 2) + κ * (x(i) - c),   κ = -1 / (convergence - z)

so an axis is the affine map ``(i, j, 1) -> (x, t)`` returned by :meth:`Frame.affine`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from numbers import Integral, Real
from typing import Any, Mapping

import torch

__all__ = ["Frame", "FrameError"]

AXES = ("x", "y")
# Sane bounds, so that a typo (1e300 hogels) fails in validation rather than in an allocator: 2^24 per axis is
# 16 million hogels or directions; beyond 1e15 length units float64 geometry has no digits left for a pitch.
MAX_COUNT = 2**24
MAX_MAGNITUDE = 1e15


class FrameError(ValueError):
    """A frame parameter or frame file is invalid; the message names the key, the value and the file."""


def _pair(key: str, value: Any, kind: type) -> tuple:
    """``value`` as an ``(x, y)`` pair of ``kind``; a single number stands for both axes."""
    items = tuple(value) if isinstance(value, (list, tuple)) else (value, value)
    if len(items) != 2:
        raise FrameError(f"key {key!r}: expected a number or [x, y], got {value!r}")
    return tuple(_scalar(key, item, kind) for item in items)


def _scalar(key: str, value: Any, kind: type):
    """``value`` as a finite ``kind`` (int or float); ``True``/``False`` and strings are refused."""
    if kind is int and isinstance(value, float) and value.is_integer():
        value = int(value)
    accepted = Integral if kind is int else Real
    if isinstance(value, bool) or not isinstance(value, accepted):
        what = "an integer" if kind is int else "a number"
        raise FrameError(f"key {key!r}: expected {what}, got {value!r}")
    value = kind(value)
    if not math.isfinite(value):
        raise FrameError(f"key {key!r}: expected a finite number, got {value!r}")
    bound = MAX_COUNT if kind is int else MAX_MAGNITUDE
    if abs(value) > bound:
        raise FrameError(f"key {key!r}: {value:g} is beyond the supported "
                         + (f"{bound} per axis" if kind is int else f"{bound:g} in magnitude"))
    return value


@dataclasses.dataclass(frozen=True)
class Frame:
    """The sampling of a light field on a plane at ``z`` (shared/DESIGN.md §2).

    Args:
        hogels: hogel count ``(Nx, Ny)``; a single int for both axes.
        directions: direction count per hogel ``(Ax, Ay)``.
        fov_deg: full field of view of a hogel in degrees ``(x, y)``, in (0, 180).
        size: physical width and height of the frame ``(Wx, Wy)``, in the user's length unit.
        z: position of the plane on its normal (towards the scene).
        center: centre ``(cx, cy)`` of the frame.
        convergence: absolute z of the point every hogel's central ray passes through; ``None``
            for parallel hogels (a display, a lenslet light field). Must differ from ``z``.
        name: an optional label, used in messages.

    An integral image of this frame has shape ``(C, Ny*Ay, Nx*Ax)`` (:attr:`image_shape`).

    Example:
        >>> f = Frame(hogels=200, directions=60, fov_deg=60, size=10)
        >>> f.image_shape
        (12000, 12000)
        >>> f.replace(z=1.0, hogels=(100, 100)).z
        1.0
    """

    hogels: tuple[int, int]
    directions: tuple[int, int]
    fov_deg: tuple[float, float]
    size: tuple[float, float]
    z: float = 0.0
    center: tuple[float, float] = (0.0, 0.0)
    convergence: float | None = None
    name: str | None = None

    def __post_init__(self):
        put = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 - frozen dataclass
        put("hogels", _pair("hogels", self.hogels, int))
        put("directions", _pair("directions", self.directions, int))
        put("fov_deg", _pair("fov_deg", self.fov_deg, float))
        put("size", _pair("size", self.size, float))
        put("center", _pair("center", self.center, float))
        put("z", _scalar("z", self.z, float))
        for key in ("hogels", "directions"):
            if min(getattr(self, key)) < 1:
                raise FrameError(f"key {key!r}: counts must be >= 1, got {list(getattr(self, key))}")
        if min(self.size) <= 0:
            raise FrameError(f"key 'size': must be > 0, got {list(self.size)}")
        if not all(0 < f < 180 for f in self.fov_deg):
            raise FrameError(f"key 'fov_deg': must lie in (0, 180), got {list(self.fov_deg)}")
        if self.convergence is not None:
            put("convergence", _scalar("convergence", self.convergence, float))
            if self.convergence == self.z:
                raise FrameError(
                    f"key 'convergence': must differ from z = {self.z}, got {self.convergence}"
                )
        if self.name is not None and not isinstance(self.name, str):
            raise FrameError(f"key 'name': expected a string, got {self.name!r}")

    # ----------------------------------------------------------------------------------- JSON

    _REQUIRED = ("hogels", "directions", "fov_deg", "size")
    _OPTIONAL = ("z", "center", "convergence", "name", "focal_length")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, source: str | None = None) -> "Frame":
        """A frame from its JSON object. ``source`` (a file name) is quoted in errors.

        ``focal_length`` is the seed paper's name for the frame's position; ``z`` wins where both are given.
        """
        where = f"{source}: " if source else ""
        if not isinstance(data, Mapping):
            raise FrameError(f"{where}a frame is a JSON object, got {type(data).__name__}")
        unknown = sorted(set(data) - set(cls._REQUIRED) - set(cls._OPTIONAL))
        if unknown:
            allowed = ", ".join(cls._REQUIRED + cls._OPTIONAL)
            raise FrameError(f"{where}unknown key(s) {unknown}; allowed keys: {allowed}")
        missing = [k for k in cls._REQUIRED if k not in data]
        if missing:
            raise FrameError(f"{where}missing key(s) {missing}")
        nulls = [k for k, v in data.items() if v is None]
        if nulls:
            raise FrameError(f"{where}key(s) {nulls}: null is not a value; leave an optional key out for its default")
        fields = {k: v for k, v in data.items() if k != "focal_length"}
        if "z" not in fields and "focal_length" in data:
            fields["z"] = data["focal_length"]
        try:
            return cls(**fields)
        except FrameError as exc:
            if "z" not in data and "focal_length" in data:
                exc = FrameError(str(exc).replace("key 'z'", "key 'focal_length'"))
            raise FrameError(f"{where}{exc}") from None

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of this frame (lists per axis, ``convergence``/``name`` only when set)."""
        out: dict[str, Any] = {
            "hogels": list(self.hogels),
            "directions": list(self.directions),
            "fov_deg": list(self.fov_deg),
            "size": list(self.size),
            "z": self.z,
            "center": list(self.center),
        }
        if self.convergence is not None:
            out["convergence"] = self.convergence
        if self.name is not None:
            out["name"] = self.name
        return out

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Frame":
        """Read a frame JSON file; errors name the file."""
        path = os.fspath(path)
        try:
            with open(path, encoding="utf-8") as fh:
                data = json.load(fh)
        except OSError as exc:
            raise FrameError(f"{path}: cannot read frame file: {exc.strerror or exc}") from exc
        except json.JSONDecodeError as exc:
            raise FrameError(f"{path}: not valid JSON: {exc}") from exc
        return cls.from_dict(data, source=path)

    def save(self, path: str | os.PathLike) -> None:
        """Write the frame as JSON, atomically (a temporary file renamed over ``path``)."""
        from .io import atomic_path

        lines = [f"  {json.dumps(key)}: {json.dumps(value)}" for key, value in self.to_dict().items()]
        with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as fh:
            fh.write("{\n" + ",\n".join(lines) + "\n}\n")

    def replace(self, **changes: Any) -> "Frame":
        """A copy with ``changes`` applied (validated like the constructor)."""
        return dataclasses.replace(self, **changes)

    # ---------------------------------------------------------------------------- geometry

    @property
    def image_shape(self) -> tuple[int, int]:
        """``(H, W) = (Ny*Ay, Nx*Ax)`` of this frame's integral image."""
        return (self.hogels[1] * self.directions[1], self.hogels[0] * self.directions[0])

    @property
    def hogel_pitch(self) -> tuple[float, float]:
        """Distance between neighbouring hogels ``W / N`` per axis ``(x, y)``."""
        return tuple(w / n for w, n in zip(self.size, self.hogels))

    @property
    def slope_range(self) -> tuple[float, float]:
        """``tan(fov / 2)`` per axis: the largest slope of a parallel hogel's rays."""
        return tuple(math.tan(math.radians(f) / 2) for f in self.fov_deg)

    @property
    def angular_step(self) -> tuple[float, float]:
        """Slope step between neighbouring directions ``2·tan(fov/2) / A`` per axis."""
        return tuple(2 * t / a for t, a in zip(self.slope_range, self.directions))

    @property
    def convergence_slope(self) -> float:
        """``κ``: how a hogel's central slope grows with its offset from the centre (0 if parallel)."""
        return 0.0 if self.convergence is None else -1.0 / (self.convergence - self.z)

    def affine(self, axis: int, z: torch.Tensor | float | None = None) -> torch.Tensor:
        """The homogeneous map ``(i, j, 1) -> (x, t, 1)`` of ``axis`` (0 = x, 1 = y), as float64.

        Args:
            axis: 0 for x (columns), 1 for y (rows).
            z: where the frame sits, overriding :attr:`z`: a float, or a tensor ``(B,)`` for a batch of
                positions (the convergence point stays where it is, so a convergent frame's slopes change
                with ``z``). Differentiable in ``z``.

        Returns:
            ``(3, 3)`` tensor, or ``(B, 3, 3)`` when ``z`` is a tensor with a batch dimension.
        """
        z = torch.as_tensor(self.z if z is None else z, dtype=torch.float64)
        n, w, c = self.hogels[axis], self.size[axis], self.center[axis]
        pitch, step = w / n, self.angular_step[axis]
        x0 = c + (0.5 / n - 0.5) * w  # position of hogel 0
        kappa = torch.zeros_like(z) if self.convergence is None else -1.0 / (self.convergence - z)
        t0 = step / 2 - self.slope_range[axis] + kappa * (x0 - c)  # slope of hogel 0, direction 0
        zero, one = torch.zeros_like(z), torch.ones_like(z)
        rows = [[one * pitch, zero, one * x0], [kappa * pitch, one * step, t0], [zero, zero, one]]
        return torch.stack([torch.stack(row, dim=-1) for row in rows], dim=-2)

    def inverse_affine(self, axis: int) -> torch.Tensor:
        """The inverse of :meth:`affine` at :attr:`z`: ``(x, t, 1) -> (i, j, 1)``, ``(3, 3)`` float64.

        Written out (``i = (x - x0) / p``, ``j = (t - t0 - κ·(x - x0)) / Δt``) rather than left to
        ``torch.linalg.inv``, so that it is exact and exports to ONNX as plain arithmetic.
        """
        (pitch, _, x0), (kp, step, t0), _ = self.affine(axis).tolist()
        kappa = kp / pitch
        return torch.tensor([[1 / pitch, 0.0, -x0 / pitch], [-kappa / step, 1 / step, (kappa * x0 - t0) / step],
                             [0.0, 0.0, 1.0]], dtype=torch.float64)

    @property
    def full_resolution_depth(self) -> tuple[float, float]:
        """``p / Δt`` per axis: how far from the frame a scene point keeps full spatial detail (§6)."""
        return tuple(p / s for p, s in zip(self.hogel_pitch, self.angular_step))

    @property
    def depth_of_field(self) -> tuple[float, float]:
        """``(z_near, z_far)`` within which both axes keep full spatial resolution (DESIGN.md §6)."""
        reach = min(self.full_resolution_depth)
        return (self.z - reach, self.z + reach)

    def describe(self) -> str:
        """One line for messages: name, counts and position."""
        label = f"{self.name!r} " if self.name else ""
        (nx, ny), (ax, ay) = self.hogels, self.directions
        return f"frame {label}(hogels {nx}×{ny}, directions {ax}×{ay}, z={self.z:g})"

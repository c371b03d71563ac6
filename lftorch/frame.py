"""The frame: where a light field's rays are sampled (README: the geometry).

A :class:`Frame` is an immutable value. Per axis (x with columns, y with rows), hogel ``i ∈ [0, N)`` and
direction ``j ∈ [0, A)`` carry the ray ``{(x + t·s, z + s)}`` of the general affine map::

    x = x0 + a·i + b·j
    t = t0 + c·i + d·j                      (Frame.affine: (i, j, 1) -> (x, t, 1))

The frame stores that map by count-independent parameters, so that ``replace(hogels=…)`` re-samples the same
field of rays more finely or coarsely. With ``i_m = (N-1)/2``, ``j_m = (A-1)/2``::

    a = ±W/N                  size W; "flip_hogels" makes it negative
    d = ±2·tan(fov/2)/A       fov_deg: the slope range of a hogel's fan; "flip_directions" makes it negative
    b = -d·h                  hogel_depth h: each hogel's rays meet at z + h (0: on the frame)
    c = -a/(z_c - z)          convergence z_c: each direction's rays meet at z_c (None: parallel, c = 0)
    x(i_m, j_m) = center      the central ray crosses the frame at ``center``
    t(i_m, j_m) = slope_center  … with this slope (0 for a frame aimed along its normal)

Today's frames are ``b = 0``, ``c = κ·p``, ``d = Δt > 0``, ``slope_center = 0``: the README's geometry exactly. A crop
(:meth:`Frame.crop`), a calibrated camera (:meth:`Frame.from_affine`, ``lftorch.lftoolbox``) or a frame moved
with its cameras kept (:meth:`Frame.moved`) is the general form. Every per-axis pair is written ``(x, y)``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
from numbers import Integral, Real
from typing import Any, Mapping, Sequence

import torch

__all__ = ["Frame", "FrameError", "crop_light_field"]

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


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """A JSON object's members; a key given twice is an error (``json`` would silently keep the last)."""
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"key {key!r} is given twice")
        out[key] = value
    return out


def _check_images(images: Any, where: str) -> None:
    """A :class:`FrameError` unless ``images`` is ``{file name: {"size": int >= 0, "sha256": 64 hex digits}}``."""
    def entry_ok(entry: Any) -> bool:
        return (isinstance(entry, Mapping) and set(entry) == {"size", "sha256"} and isinstance(entry["size"], int)
                and not isinstance(entry["size"], bool) and entry["size"] >= 0 and isinstance(entry["sha256"], str)
                and len(entry["sha256"]) == 64 and all(c in "0123456789abcdef" for c in entry["sha256"]))

    if not (isinstance(images, Mapping) and all(isinstance(k, str) and entry_ok(v) for k, v in images.items())):
        raise FrameError(f"{where}key 'images': expected {{file name: {{\"size\": bytes, \"sha256\": hex}}}} (what "
                         f"lftorch writes beside the frame of its images), got {json.dumps(images, default=repr)[:80]}")


def read_json(path: str | os.PathLike, what: str) -> Any:
    """The JSON value in ``path``; a :class:`FrameError` naming the file (and ``what`` it is) if it cannot be read.

    A UTF-8 byte-order mark (editors on Windows write one) is allowed; a key given twice in one object, a file
    that is not UTF-8 text (an image given as a frame) and nesting too deep to read are errors naming the file.
    """
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8-sig") as fh:
            return json.load(fh, object_pairs_hook=_unique_keys)
    except OSError as exc:
        raise FrameError(f"{path}: cannot read {what}: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise FrameError(f"{path}: cannot read {what}: not UTF-8 text (byte {exc.start}: "
                         f"{exc.object[exc.start:exc.start + 1]!r}); is it a JSON file?") from None
    except RecursionError:
        raise FrameError(f"{path}: cannot read {what}: nested too deeply") from None
    except ValueError as exc:  # json.JSONDecodeError, or a key given twice
        raise FrameError(f"{path}: not valid JSON: {exc}") from exc


def _flags(key: str, value: Any) -> tuple[bool, bool]:
    """``value`` as an ``(x, y)`` pair of booleans; a single boolean stands for both axes."""
    items = tuple(value) if isinstance(value, (list, tuple)) else (value, value)
    if len(items) != 2 or not all(isinstance(item, bool) for item in items):
        raise FrameError(f"key {key!r}: expected true/false or [x, y] of them, got {value!r}")
    return items


def _convergence(value: Any) -> float | tuple[float | None, float | None] | None:
    """``convergence`` as stored: ``None``, one float for both axes, or a per-axis pair (``None`` = parallel)."""
    if value is None:
        return None
    if not isinstance(value, (list, tuple)):
        return _scalar("convergence", value, float)
    if len(value) != 2:
        raise FrameError(f"key 'convergence': expected a number, null or [x, y] of them, got {value!r}")
    x, y = (None if v is None else _scalar("convergence", v, float) for v in value)
    return x if x == y else (x, y)


def _scaled_fov(fov_deg: float, factor: float) -> float:
    """The field of view whose slope range is ``factor`` times that of ``fov_deg`` (degrees); exact for 1."""
    return fov_deg if factor == 1 else 2 * math.degrees(math.atan(math.tan(math.radians(fov_deg) / 2) * factor))


def _row(axis_map: Any, axis: str) -> tuple[float, float, float, float, float, float]:
    """``(a, b, x0, c, d, t0)`` from a ``(2, 3)`` or ``(3, 3)`` per-axis map ``[[a, b, x0], [c, d, t0](, [0, 0, 1])]``."""
    rows = axis_map.tolist() if hasattr(axis_map, "tolist") else axis_map
    try:
        (a, b, x0), (c, d, t0) = rows[:2]
        values = tuple(float(v) for v in (a, b, x0, c, d, t0))
    except (TypeError, ValueError):
        raise FrameError(f"affine map of axis {axis}: expected [[a, b, x0], [c, d, t0]], got {axis_map!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise FrameError(f"affine map of axis {axis}: expected finite numbers, got {rows!r}")
    return values


def _inverse_map(a: float, b: float, x0: float, c: float, d: float, t0: float) -> tuple[float, ...]:
    """``(ia, ib, i0, ja, jb, j0)``: the inverse ``i = i0 + ia·x + ib·t``, ``j = j0 + ja·x + jb·t`` of
    ``x = x0 + a·i + b·j``, ``t = t0 + c·i + d·j``; ``ZeroDivisionError`` where ``a·d - b·c`` is 0."""
    det = a * d - b * c
    ia, ib, ja, jb = d / det, -b / det, -c / det, a / det
    return ia, ib, -(ia * x0 + ib * t0), ja, jb, -(ja * x0 + jb * t0)


@dataclasses.dataclass(frozen=True)
class Frame:
    """The sampling of a light field on a plane at ``z`` (README: the geometry; the general map in the module doc).

    Args:
        hogels: hogel count ``(Nx, Ny)``; a single int for both axes.
        directions: direction count per hogel ``(Ax, Ay)``.
        fov_deg: full field of view of a hogel in degrees ``(x, y)``, in (0, 180): its directions span
            ``2·tan(fov/2)`` in slope, about ``slope_center``.
        size: physical width and height of the frame ``(Wx, Wy)``, in the user's length unit: ``N`` hogels ``W/N`` apart.
        z: position of the plane on its normal (towards the scene).
        center: where the central ray (central hogel, central direction) crosses the frame ``(cx, cy)``.
        convergence: absolute z where, for each direction, the rays of all hogels meet; ``None`` for parallel
            hogels (a display, a lenslet light field). One number, or ``[zx, zy]`` per axis (``None`` for a
            parallel axis). Must differ from ``z``. Where ``slope_center`` is 0, the central direction's rays
            meet at ``(center, convergence)`` (README: the geometry).
        name: an optional label, used in messages.
        slope_center: slope of the central ray ``(tx, ty)`` (0: aimed along the normal). A crop of a convergent
            frame keeps pointing at its cameras, so its central ray is oblique.
        hogel_depth: signed distance from the frame to where each hogel's rays meet ``(hx, hy)``; 0 (hogels on the
            frame) for every frame but calibrated plenoptic ones (the ``b = -d·h`` term).
        flip_hogels: per axis, whether hogel index grows towards ``-x`` (``a < 0``).
        flip_directions: per axis, whether direction index grows towards smaller slopes (``d < 0``).

    An integral image of this frame has shape ``(C, Ny*Ay, Nx*Ax)`` (:attr:`image_shape`). Moving the frame with
    ``replace(z=…)`` (or :meth:`moved` with ``keep="fov"``) keeps the absolute ``convergence`` and every other
    parameter; :meth:`moved` with ``keep="convergence"`` keeps the points the directions converge on.

    Example:
        >>> f = Frame(hogels=200, directions=60, fov_deg=60, size=10)
        >>> f.image_shape
        (12000, 12000)
        >>> f.replace(z=1.0, hogels=(100, 100)).z
        1.0
        >>> f.crop(hogels=(10, 20, 0, 200)).hogels
        (10, 200)
    """

    hogels: tuple[int, int]
    directions: tuple[int, int]
    fov_deg: tuple[float, float]
    size: tuple[float, float]
    z: float = 0.0
    center: tuple[float, float] = (0.0, 0.0)
    convergence: float | tuple[float | None, float | None] | None = None
    name: str | None = None
    slope_center: tuple[float, float] = (0.0, 0.0)
    hogel_depth: tuple[float, float] = (0.0, 0.0)
    flip_hogels: tuple[bool, bool] = (False, False)
    flip_directions: tuple[bool, bool] = (False, False)

    def __post_init__(self):
        put = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 - frozen dataclass
        put("hogels", _pair("hogels", self.hogels, int))
        put("directions", _pair("directions", self.directions, int))
        put("fov_deg", _pair("fov_deg", self.fov_deg, float))
        put("size", _pair("size", self.size, float))
        put("center", _pair("center", self.center, float))
        put("z", _scalar("z", self.z, float))
        put("slope_center", _pair("slope_center", self.slope_center, float))
        put("hogel_depth", _pair("hogel_depth", self.hogel_depth, float))
        put("flip_hogels", _flags("flip_hogels", self.flip_hogels))
        put("flip_directions", _flags("flip_directions", self.flip_directions))
        for key in ("hogels", "directions"):
            if min(getattr(self, key)) < 1:
                raise FrameError(f"key {key!r}: counts must be >= 1, got {list(getattr(self, key))}")
        if min(self.size) <= 0:
            raise FrameError(f"key 'size': must be > 0, got {list(self.size)}")
        if not all(0 < f < 180 for f in self.fov_deg):
            raise FrameError(f"key 'fov_deg': must lie in (0, 180), got {list(self.fov_deg)}")
        put("convergence", _convergence(self.convergence))
        for axis, zc in enumerate(self._convergence_pair):
            if zc is not None and zc == self.z:
                raise FrameError(f"key 'convergence': must differ from z = {self.z}, got {self.convergence}")
            if zc is not None and self.hogel_depth[axis] == zc - self.z:
                raise FrameError(f"key 'hogel_depth': hogels and directions cannot meet on one plane "
                                 f"(axis {AXES[axis]}: hogel_depth = convergence - z = {zc - self.z})")
        if self.name is not None and not isinstance(self.name, str):
            raise FrameError(f"key 'name': expected a string, got {self.name!r}")
        self._check_distinct_samples()

    def _check_distinct_samples(self) -> None:
        """Refuse a frame whose samples float64 cannot tell apart: a ray ``(x, t)`` rounded to float64 must map back
        to its sample ``(i, j)`` within 1/1000 of an index. Magnitudes each valid on their own can break this
        together — a subnormal size or fov (no pitch or step left), a convergence plane 1e-300 from the frame
        (slopes beyond any ray), a centre of 1e15 for a pitch of 1.7 (positions rounded to 0.125) — and translate
        would then return wrong samples without a word."""
        for axis in (0, 1):
            a, b, x0, c, d, t0 = self._axis_map(axis, self.z)
            try:
                ia, ib, i0, ja, jb, j0 = _inverse_map(a, b, x0, c, d, t0)
            except ZeroDivisionError:
                off = math.inf
            else:
                corners = [(i, j) for i in (0, self.hogels[axis] - 1) for j in (0, self.directions[axis] - 1)]
                rays = [(x0 + a * i + b * j, t0 + c * i + d * j) for i, j in corners]
                # how far a sample can be off: the round trip, plus what rounding x and t to float64 moves it
                x_ulp, t_ulp = (max(abs(r[k]) for r in rays) * sys.float_info.epsilon for k in (0, 1))
                errors = [max(abs(i0 + ia * x + ib * t - i), abs(j0 + ja * x + jb * t - j))
                          for (i, j), (x, t) in zip(corners, rays)]
                errors.append(max(abs(ia) * x_ulp + abs(ib) * t_ulp, abs(ja) * x_ulp + abs(jb) * t_ulp))
                off = max(errors) if all(math.isfinite(e) for e in errors) else math.inf
            if off > 1e-3:
                raise FrameError(
                    f"the {self.describe()} is numerically degenerate along {AXES[axis]}: float64 cannot tell its "
                    f"samples apart (a sample may land {off:g} indices off); is a size, fov_deg or distance to the "
                    f"convergence plane too small, or a centre or slope too large for its pitch?")

    @property
    def _convergence_pair(self) -> tuple[float | None, float | None]:
        zc = self.convergence
        return zc if isinstance(zc, tuple) else (zc, zc)

    # ----------------------------------------------------------------------------------- JSON

    _REQUIRED = ("hogels", "directions", "fov_deg", "size")
    _OPTIONAL = ("z", "center", "convergence", "name", "focal_length",
                 "slope_center", "hogel_depth", "flip_hogels", "flip_directions")
    # the general form's keys and their defaults: written by to_dict only where they differ
    _GENERAL = {"slope_center": (0.0, 0.0), "hogel_depth": (0.0, 0.0), "flip_hogels": (False, False),
                "flip_directions": (False, False)}

    # not the frame's: what lftorch.io.write_light_field records of the images written beside the frame file
    _IMAGES = "images"

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, source: str | None = None) -> "Frame":
        """A frame from its JSON object. ``source`` (a file name) is quoted in errors.

        ``focal_length`` is the seed paper's name for the frame's position; ``z`` wins where both are given.
        ``images`` (written by :func:`lftorch.io.write_light_field`: each image's file name -> its ``size`` and
        ``sha256``, which :func:`lftorch.io.read_light_field` checks) is not part of the frame; it is checked for
        its form here and otherwise left out.
        """
        where = f"{source}: " if source else ""
        if not isinstance(data, Mapping):
            raise FrameError(f"{where}a frame is a JSON object, got {type(data).__name__}")
        unknown = sorted(set(data) - set(cls._REQUIRED) - set(cls._OPTIONAL) - {cls._IMAGES})
        if unknown:
            allowed = ", ".join(cls._REQUIRED + cls._OPTIONAL + (cls._IMAGES,))
            raise FrameError(f"{where}unknown key(s) {unknown}; allowed keys: {allowed}")
        if cls._IMAGES in data:
            _check_images(data[cls._IMAGES], where)
            data = {k: v for k, v in data.items() if k != cls._IMAGES}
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
        """The JSON object of this frame (lists per axis; ``convergence``, ``name`` and the general form's keys
        only when set)."""
        out: dict[str, Any] = {
            "hogels": list(self.hogels),
            "directions": list(self.directions),
            "fov_deg": list(self.fov_deg),
            "size": list(self.size),
            "z": self.z,
            "center": list(self.center),
        }
        if self.convergence is not None:
            out["convergence"] = list(self.convergence) if isinstance(self.convergence, tuple) else self.convergence
        if self.name is not None:
            out["name"] = self.name
        for key, default in self._GENERAL.items():
            if getattr(self, key) != default:
                out[key] = list(getattr(self, key))
        return out

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Frame":
        """Read a frame JSON file; errors name the file."""
        path = os.fspath(path)
        return cls.from_dict(read_json(path, "frame file"), source=path)

    def save(self, path: str | os.PathLike, *, images: Mapping[str, Mapping[str, Any]] | None = None) -> None:
        """Write the frame as JSON, atomically (a temporary file renamed over ``path``).

        Args:
            images: the images this frame file travels with, by file name: ``{"size": bytes, "sha256": hex}`` each
                (:func:`lftorch.io.write_light_field` passes them; a reader tells a pair cut short by them).
        """
        from .atomic import atomic_path

        entries = {**self.to_dict(), **({self._IMAGES: images} if images else {})}
        lines = [f"  {json.dumps(key)}: {json.dumps(value)}" for key, value in entries.items()]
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
        """Distance between neighbouring hogels ``W / N`` per axis ``(x, y)`` (``|a|``)."""
        return tuple(w / n for w, n in zip(self.size, self.hogels))

    @property
    def slope_range(self) -> tuple[float, float]:
        """``tan(fov / 2)`` per axis: half the slope range of a hogel's directions."""
        return tuple(math.tan(math.radians(f) / 2) for f in self.fov_deg)

    @property
    def angular_step(self) -> tuple[float, float]:
        """Slope step between neighbouring directions ``2·tan(fov/2) / A`` per axis (``|d|``)."""
        return tuple(2 * t / a for t, a in zip(self.slope_range, self.directions))

    @property
    def convergence_z(self) -> tuple[float | None, float | None]:
        """Per axis, the absolute z where, for each direction index, the rays of all hogels meet (``z - a/c``);
        ``None`` for a parallel axis."""
        return self._convergence_pair

    def affine(self, axis: int, z: torch.Tensor | float | None = None) -> torch.Tensor:
        """The homogeneous map ``(i, j, 1) -> (x, t, 1)`` of ``axis`` (0 = x, 1 = y), as float64.

        Args:
            axis: 0 for x (columns), 1 for y (rows).
            z: where the frame sits, overriding :attr:`z`: a float, or a tensor ``(B,)`` for a batch of
                positions — the frame moved as ``replace(z=…)`` moves it (``keep="fov"``): positions, the
                central hogel's slopes and the convergence plane stay, so a convergent frame's slopes change
                with ``z``. Differentiable in ``z``.

        Returns:
            ``(3, 3)`` tensor ``[[a, b, x0], [c, d, t0], [0, 0, 1]]``, or ``(B, 3, 3)`` when ``z`` is a tensor
            with a batch dimension.
        """
        z = torch.as_tensor(self.z if z is None else z, dtype=torch.float64)
        a, b, x0, c, d, t0 = self._axis_map(axis, z)
        zero, one = torch.zeros_like(z), torch.ones_like(z)
        rows = [[one * a, one * b, one * x0], [c, one * d, t0], [zero, zero, one]]
        return torch.stack([torch.stack(row, dim=-1) for row in rows], dim=-2)

    def _axis_map(self, axis: int, z: torch.Tensor | float) -> tuple:
        """``(a, b, x0, c, d, t0)`` of :meth:`affine` with the frame at ``z``: floats, except ``c`` and ``t0`` where
        ``z`` is a tensor (the same float64 arithmetic either way)."""
        n, count = self.hogels[axis], self.directions[axis]
        i_mid, j_mid = (n - 1) / 2, (count - 1) / 2
        a = (-1.0 if self.flip_hogels[axis] else 1.0) * self.size[axis] / n
        d = (-1.0 if self.flip_directions[axis] else 1.0) * self.angular_step[axis]
        b = -d * self.hogel_depth[axis]
        zc = self._convergence_pair[axis]
        if zc is None:
            c = torch.zeros_like(z) if isinstance(z, torch.Tensor) else 0.0
        else:
            c = -a / (zc - z)
        x0 = self.center[axis] - a * i_mid - b * j_mid
        t0 = self.slope_center[axis] - c * i_mid - d * j_mid
        return a, b, x0, c, d, t0

    def inverse_affine(self, axis: int) -> torch.Tensor:
        """The inverse of :meth:`affine` at :attr:`z`: ``(x, t, 1) -> (i, j, 1)``, ``(3, 3)`` float64.

        The 2×2 inverse written out (``[[d, -b], [-c, a]] / (a·d - b·c)``) rather than left to
        ``torch.linalg.inv``, so that it is exact and exports to ONNX as plain arithmetic.
        """
        ia, ib, i0, ja, jb, j0 = _inverse_map(*self._axis_map(axis, self.z))
        return torch.tensor([[ia, ib, i0], [ja, jb, j0], [0.0, 0.0, 1.0]], dtype=torch.float64)

    @classmethod
    def from_affine(cls, affine_x: Any, affine_y: Any, *, hogels: Sequence[int], directions: Sequence[int],
                    z: float = 0.0, name: str | None = None) -> "Frame":
        """The frame whose :meth:`affine` maps are ``affine_x`` and ``affine_y`` at ``z``.

        Args:
            affine_x, affine_y: per axis ``[[a, b, x0], [c, d, t0]]`` (a ``(2, 3)`` or ``(3, 3)`` array-like): the
                position ``x = x0 + a·i + b·j`` and slope ``t = t0 + c·i + d·j`` of hogel ``i``, direction ``j``.
            hogels, directions: counts ``(Nx, Ny)``, ``(Ax, Ay)``.
            z: where the frame sits.

        Example:
            >>> f = Frame(hogels=(7, 5), directions=3, fov_deg=40, size=2.0, convergence=3.0)
            >>> g = Frame.from_affine(f.affine(0), f.affine(1), hogels=f.hogels, directions=f.directions)
            >>> bool(torch.allclose(g.affine(1), f.affine(1)))
            True
        """
        hogels, directions = _pair("hogels", hogels, int), _pair("directions", directions, int)
        params: dict[str, list] = {k: [] for k in ("size", "fov_deg", "center", "slope_center", "hogel_depth",
                                                  "convergence", "flip_hogels", "flip_directions")}
        for axis, axis_map in enumerate((affine_x, affine_y)):
            a, b, x0, c, d, t0 = _row(axis_map, AXES[axis])
            if a == 0 or d == 0 or a * d - b * c == 0:
                raise FrameError(f"affine map of axis {AXES[axis]}: degenerate (a = {a}, d = {d}, a·d - b·c = "
                                 f"{a * d - b * c}): hogels or directions would not be distinct rays")
            n, count = hogels[axis], directions[axis]
            i_mid, j_mid = (n - 1) / 2, (count - 1) / 2
            params["size"].append(abs(a) * n)
            params["fov_deg"].append(2 * math.degrees(math.atan(abs(d) * count / 2)))
            params["center"].append(x0 + a * i_mid + b * j_mid)
            params["slope_center"].append(t0 + c * i_mid + d * j_mid)
            params["hogel_depth"].append(-b / d)
            params["convergence"].append(None if c == 0 else z - a / c)
            params["flip_hogels"].append(a < 0)
            params["flip_directions"].append(d < 0)
        return cls(hogels=hogels, directions=directions, z=z, name=name, **params)

    # LFToolbox (D. G. Dansereau's Light Field Toolbox) intrinsics: a 5×5 H maps 1-based [i, j, k, l, 1] to rays
    # [s, t, u, v, 1] in metres on the plane z = 0; lenslets k, l are hogels, pixels i, j directions. Per axis,
    # H's (position row, slope row, direction column, hogel column); lftorch.lftoolbox has the files.
    _LFTOOLBOX_ENTRIES = ((0, 2, 0, 2), (1, 3, 1, 3))
    LFTOOLBOX_UNITS = {"m": 1.0, "mm": 1000.0}  # the frame's length unit, per metre (H is in metres)

    @classmethod
    def from_lftoolbox(cls, h: Any, hogels: Sequence[int], directions: Sequence[int], *, z: float | None = None,
                       units: str = "m", name: str | None = None) -> "Frame":
        """The frame of LFToolbox intrinsics ``H`` (5×5, 1-based ``[i, j, k, l, 1] -> [s, t, u, v, 1]``, metres,
        separable), lenslets ``hogels = (Nk, Nl)``, pixels per lenslet ``directions = (Ni, Nj)``.

        Args:
            h: the intrinsic matrix.
            hogels, directions: the counts.
            z: the plane the frame is put on, in ``units`` (the rays are the same on every plane). By default
                ``z = 0`` (H's own plane) where H is a frame there, and otherwise the plane where each hogel's rays
                meet (``b + z·d = 0``, the same on both axes): a camera array's natural H (``s, t`` on the cameras'
                plane, ``H[0, 2] = H[1, 3] = 0``) lands on the plane its cameras converge on, its focal plane.
            units: the frame's length unit, ``"m"`` (LFToolbox's) or ``"mm"`` (HCI's): positions scale, slopes do not.
            name: the frame's label.

        See :mod:`lftorch.lftoolbox` for the conventions and the files.
        """
        h = cls._lftoolbox_h(h) * cls._lftoolbox_scale(units)
        if z is None:
            z = cls._lftoolbox_plane(h)
        maps = []
        for pos, slope, dcol, hcol in cls._LFTOOLBOX_ENTRIES:
            a, b, c, d = h[pos][hcol], h[pos][dcol], h[slope][hcol], h[slope][dcol]
            x0, t0 = h[pos][4] + a + b, h[slope][4] + c + d  # 1-based (j + 1, k + 1): one step of each absorbed
            maps.append([[a + z * c, b + z * d, x0 + z * t0], [c, d, t0]])  # positions on the plane z: x + z·t
        try:
            return cls.from_affine(*maps, hogels=hogels, directions=directions, z=z, name=name)
        except FrameError as exc:
            raise FrameError(f"LFToolbox intrinsics on the plane z = {z:g}: {exc}") from None

    @classmethod
    def _lftoolbox_plane(cls, h) -> float:
        """``z = 0`` where the positions on it change with the hogel, else the one plane where each hogel's rays meet.

        On a camera array's own plane a hogel (pixel) index moves no position, up to rounding (``|a| ≤ 1e-9·|b|``,
        ``b`` the step between cameras): there the frame would be degenerate or, from a rounded H, nonsense."""
        if all(abs(h[pos][hcol]) > 1e-9 * abs(h[pos][dcol]) for pos, _, dcol, hcol in cls._LFTOOLBOX_ENTRIES):
            return 0.0
        planes = [-h[pos][dcol] / h[slope][dcol] for pos, slope, dcol, _ in cls._LFTOOLBOX_ENTRIES
                  if h[slope][dcol] != 0]
        if len(planes) == 2 and math.isclose(planes[0], planes[1], rel_tol=1e-9, abs_tol=1e-12):
            return planes[0]
        meet = ", ".join(f"{axis}: z = {p:g}" for axis, p in zip(AXES, planes)) if len(planes) == 2 else \
            "no slope step between directions on an axis"
        raise FrameError(f"LFToolbox intrinsics: on z = 0 the positions do not change with the hogel (H[0, 2] = "
                         f"{h[0][2]:g}, H[1, 3] = {h[1][3]:g}: a camera array's own plane), and no one plane holds "
                         f"each hogel's rays ({meet}): pass z=")

    @classmethod
    def _lftoolbox_scale(cls, units: str) -> list[list[float]]:
        """Per-entry factors from H's metres to ``units``: the position rows scale, slopes are unitless."""
        if units not in cls.LFTOOLBOX_UNITS:
            raise FrameError(f"LFToolbox: units must be one of {tuple(cls.LFTOOLBOX_UNITS)}, got {units!r}")
        f = cls.LFTOOLBOX_UNITS[units]
        return [[f] * 5, [f] * 5, [1.0] * 5, [1.0] * 5, [1.0] * 5]

    @staticmethod
    def _lftoolbox_h(h: Any):
        """``H`` as a float64 ``(5, 5)`` numpy array; refuses non-finite values, a last row other than
        ``[0, 0, 0, 0, 1]`` and cross terms between the axes, naming the entry."""
        import numpy as np

        try:
            h = np.asarray(h, dtype=np.float64)
        except (TypeError, ValueError):
            raise FrameError(f"LFToolbox intrinsics: expected a 5×5 matrix of numbers, got {h!r}") from None
        if h.shape != (5, 5):
            raise FrameError(f"LFToolbox intrinsics: expected a 5×5 matrix, got shape {h.shape}")
        if not np.isfinite(h).all():
            raise FrameError("LFToolbox intrinsics: H has non-finite entries")
        if not np.array_equal(h[4], [0, 0, 0, 0, 1]):
            raise FrameError(f"LFToolbox intrinsics: the last row of H must be [0, 0, 0, 0, 1], got {h[4].tolist()}")
        for row in range(4):
            for col in range(4):
                if h[row, col] != 0 and (row % 2) != (col % 2):  # s, u from i, k; t, v from j, l
                    raise FrameError(
                        f"LFToolbox intrinsics: H[{row}, {col}] = {h[row, col]:g} couples {'stuv'[row]} with index "
                        f"{'ijkl'[col]} (the other axis): only separable intrinsics are a frame")
        return h

    def to_lftoolbox(self, units: str = "m"):
        """LFToolbox's 5×5 intrinsic matrix ``H`` of this frame: 1-based ``[i, j, k, l, 1] -> [s, t, u, v, 1]``,
        positions on the plane ``z = 0`` in metres, from a frame whose lengths are in ``units`` (``"m"``, ``"mm"``);
        a float64 numpy array."""
        import numpy as np

        h = np.eye(5)
        for axis, (pos, slope, dcol, hcol) in enumerate(self._LFTOOLBOX_ENTRIES):
            (a, b, x0), (c, d, t0), _ = self.affine(axis).tolist()
            a, b, x0 = a - self.z * c, b - self.z * d, x0 - self.z * t0  # positions on z = 0
            h[pos, hcol], h[pos, dcol], h[pos, 4] = a, b, x0 - a - b
            h[slope, hcol], h[slope, dcol], h[slope, 4] = c, d, t0 - c - d
        return h / np.asarray(self._lftoolbox_scale(units))

    def crop(self, hogels: Sequence[int] | None = None, directions: Sequence[int] | None = None) -> "Frame":
        """The exact frame of a window of this frame's samples.

        Args:
            hogels: ``(x0, x1, y0, y1)``, half-open ranges of hogel indices to keep (``None``: all).
            directions: ``(x0, x1, y0, y1)``, half-open ranges of direction indices to keep (``None``: all).

        The cropped frame's sample ``(i, j)`` is this frame's ``(i + x0, j + x0_dir)``, ray for ray: for a hogel
        crop, the frame of ``lf[..., y0·Ay:y1·Ay, x0·Ax:x1·Ax]`` (:func:`crop_light_field` crops both).

        Example:
            >>> f = Frame(hogels=(8, 6), directions=3, fov_deg=30, size=(4.0, 3.0), convergence=-5.0)
            >>> g = f.crop(hogels=(2, 6, 0, 6))
            >>> g.hogels, round(g.center[0], 9), round(g.convergence_z[0], 9)
            ((4, 6), 0.0, -5.0)
        """
        lo, counts = {}, {}
        for key, window in (("hogels", hogels), ("directions", directions)):
            total = getattr(self, key)
            window = (0, total[0], 0, total[1]) if window is None else tuple(window)
            if len(window) != 4 or not all(isinstance(v, Integral) and not isinstance(v, bool) for v in window):
                raise FrameError(f"crop: {key} must be four integers (x0, x1, y0, y1), got {window!r}")
            for axis in (0, 1):
                start, stop = window[2 * axis], window[2 * axis + 1]
                if not 0 <= start < stop <= total[axis]:
                    raise FrameError(f"crop: {key} range [{start}, {stop}) along {AXES[axis]} is empty or outside "
                                     f"[0, {total[axis]}) of the {self.describe()}")
            lo[key] = (window[0], window[2])
            counts[key] = (window[1] - window[0], window[3] - window[2])
        # Same pitch, angular step, convergence and hogel depth; the window's central sample gives the new centre
        # and central slope. Parameters the crop keeps stay exact (a convergence of 0 stays 0).
        center, slope_center = [], []
        for axis in (0, 1):
            (a, b, x0), (c, d, t0), _ = self.affine(axis).tolist()
            i_mid = lo["hogels"][axis] + (counts["hogels"][axis] - 1) / 2
            j_mid = lo["directions"][axis] + (counts["directions"][axis] - 1) / 2
            center.append(x0 + a * i_mid + b * j_mid)
            slope_center.append(t0 + c * i_mid + d * j_mid)
        return self.replace(
            hogels=counts["hogels"], directions=counts["directions"], center=center, slope_center=slope_center,
            size=[w * n / total for w, n, total in zip(self.size, counts["hogels"], self.hogels)],
            fov_deg=[_scaled_fov(f, a / total) for f, a, total in zip(self.fov_deg, counts["directions"],
                                                                       self.directions)])

    def moved(self, dz: float, keep: str = "fov") -> "Frame":
        """This frame moved by ``dz`` along its normal, keeping its hogels' positions (the ``x`` row of the map).

        Args:
            dz: how far to move (``z + dz``).
            keep: ``"fov"``: each hogel keeps its field of view, and the hogels re-aim at the convergence plane,
                which stays where it is (``replace(z=z + dz)``). ``"convergence"``: every ray keeps the point where
                it crosses the convergence plane (the slopes scale by ``(z_c - z)/(z_c - z - dz)``): a camera
                array's directions stay on its cameras. The two agree on a parallel axis.

        Example:
            >>> f = Frame(hogels=9, directions=5, fov_deg=20, size=3.0, z=10.0, convergence=0.0)
            >>> round(f.moved(5.0, keep="convergence").fov_deg[0], 6) < f.fov_deg[0]
            True
        """
        dz = _scalar("dz", dz, float)
        if keep == "fov":
            return self.replace(z=self.z + dz)
        if keep != "convergence":
            raise ValueError(f"keep must be 'fov' or 'convergence', got {keep!r}")
        if any(zc is not None and zc == self.z + dz for zc in self._convergence_pair):
            raise FrameError(f"moved: the {self.describe()} moved by {dz} would sit on its convergence plane")
        # the whole slope row scales (positions stay): the slope step d, the central slope, and b / d
        scale = [1.0 if zc is None else (zc - self.z) / (zc - self.z - dz) for zc in self._convergence_pair]
        too_close = (f"moved: the {self.describe()} moved by {dz!r} would sit too close to its convergence plane "
                     f"(z = {self.convergence_z}) for its slopes to be represented")
        try:
            moved = self.replace(
                z=self.z + dz, fov_deg=[_scaled_fov(f, abs(k)) for f, k in zip(self.fov_deg, scale)],
                slope_center=[t * k for t, k in zip(self.slope_center, scale)],
                hogel_depth=[h / k for h, k in zip(self.hogel_depth, scale)],
                flip_directions=[flip != (k < 0) for flip, k in zip(self.flip_directions, scale)])
        except FrameError as exc:  # the slopes grow as 1/distance to the plane: a fov of 180 degrees, or overflow
            raise FrameError(f"{too_close} ({exc})") from None
        # The slope step goes through tan(fov/2), which loses digits as the fov nears 180 degrees: where the rays
        # would miss their points on the convergence plane by 1/1000 of a hogel, the move is refused.
        for axis, (zc, k) in enumerate(zip(self._convergence_pair, scale)):
            if zc is not None:
                a, _, _, _, d, _ = self._axis_map(axis, self.z)
                miss = (abs(moved._axis_map(axis, moved.z)[4] - d * k) * (self.directions[axis] - 1) / 2
                        * abs(zc - moved.z) / abs(a))
                if not miss <= 1e-3:
                    raise FrameError(f"{too_close} (its rays would miss their points on it by {miss:g} hogels)")
        return moved

    @property
    def full_resolution_depth(self) -> tuple[float, float]:
        """``p / Δt`` per axis: how far from a *parallel* frame a scene point keeps full spatial detail (§6);
        :attr:`depth_of_field` holds for every frame."""
        return tuple(p / s for p, s in zip(self.hogel_pitch, self.angular_step))

    @property
    def depth_of_field(self) -> tuple[float, float]:
        """``(z_near, z_far)`` within which both axes keep full spatial resolution: ``z ± p/Δt`` for a parallel
        frame, symmetric in inverse depth for a convergent one (:func:`lftorch.plan.depth_of_field`)."""
        from .plan import depth_of_field

        return depth_of_field(self)

    def describe(self) -> str:
        """One line for messages: name, counts and position."""
        label = f"{self.name!r} " if self.name else ""
        (nx, ny), (ax, ay) = self.hogels, self.directions
        return f"frame {label}(hogels {nx}×{ny}, directions {ax}×{ay}, z={self.z:g})"


def crop_light_field(lf: torch.Tensor, frame: Frame, hogels: Sequence[int] | None = None,
                     directions: Sequence[int] | None = None) -> tuple[torch.Tensor, Frame]:
    """Crop an integral image and its frame together: ``(lf_cropped, frame.crop(hogels, directions))``.

    Args:
        lf: integral image of ``frame``, ``(..., Ny·Ay, Nx·Ax)``.
        frame: its frame.
        hogels, directions: as :meth:`Frame.crop`.

    Shape:
        ``(..., Ny·Ay, Nx·Ax) -> (..., N'y·A'y, N'x·A'x)`` (a copy where directions are cropped, a view otherwise).

    Example:
        >>> f = Frame(hogels=(8, 6), directions=3, fov_deg=30, size=(4.0, 3.0))
        >>> lf, g = crop_light_field(torch.zeros(3, 18, 24), f, hogels=(2, 6, 1, 5), directions=(0, 3, 1, 2))
        >>> tuple(lf.shape), g.image_shape
        ((3, 4, 12), (4, 12))
    """
    if tuple(lf.shape[-2:]) != frame.image_shape:
        raise ValueError(f"lf has shape {tuple(lf.shape)}, not an integral image of the {frame.describe()} "
                         f"(..., {frame.image_shape[0]}, {frame.image_shape[1]})")
    cropped = frame.crop(hogels, directions)
    (nx, ny), (ax, ay) = frame.hogels, frame.directions
    hx0, hx1, hy0, hy1 = (0, nx, 0, ny) if hogels is None else hogels
    dx0, dx1, dy0, dy1 = (0, ax, 0, ay) if directions is None else directions
    if directions is None:  # whole hogels: one rectangle of the integral image
        return lf[..., hy0 * ay:hy1 * ay, hx0 * ax:hx1 * ax], cropped
    lead = lf.shape[:-2]
    samples = lf.reshape(*lead, ny, ay, nx, ax)[..., hy0:hy1, dy0:dy1, hx0:hx1, dx0:dx1]
    return samples.reshape(*lead, *cropped.image_shape), cropped

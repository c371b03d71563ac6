"""``lftorch demo``: the seed paper's Table 5.1 experiment on a built-in scene, with its ground truth.

Render the built-in scene at the seed's original frame, translate that light field onto the seed's
translated frame (Δz = 1), render the ground truth there, and report MSE/PSNR per interpolation mode
as the seed's §5 does, writing the images and a difference image.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from . import io, metrics
from .frame import Frame
from .scene import Scene, demo_scene, render
from .translation import MODES, translate

__all__ = ["SEED_ORIGINAL", "SEED_TRANSLATED", "seed_frames", "run_demo", "DemoResult", "run_planning_demo",
           "deep_scene", "PlanningResult"]

# The seed's Table 5.1; it measures the frame's position as a focal length, so 1 -> 2 is Δz = 1.
SEED_ORIGINAL = Frame(hogels=200, directions=60, fov_deg=60, size=10, z=0.0, name="seed-original")
SEED_TRANSLATED = Frame(hogels=100, directions=30, fov_deg=30, size=6, z=1.0, name="seed-translated")
SEED_PSNR_DB = 34.23  # the seed paper's figure for this change of frame (its own scene, rendered in Maya)


def seed_frames(scale: float = 1.0) -> tuple[Frame, Frame]:
    """Table 5.1's frames with hogel and direction counts scaled by ``scale`` (sizes and fov kept)."""
    def scaled(frame: Frame) -> Frame:
        counts = lambda pair: tuple(max(1, round(v * scale)) for v in pair)  # noqa: E731
        return frame.replace(hogels=counts(frame.hogels), directions=counts(frame.directions))

    return scaled(SEED_ORIGINAL), scaled(SEED_TRANSLATED)


@dataclass
class DemoResult:
    mode: str
    ms: float
    mse: float
    psnr_db: float


def _describe_scene(scene: Scene) -> str:
    near, far = scene.depth_range
    return f"{len(scene.rectangles)} textured rectangles, z from {near:g} to {far:g}"


def run_demo(out_dir: str | os.PathLike | None = "demo-out", *, full: bool = False, scale: float = 0.5,
             write_mode: str = "bilinear", progress: bool = True, planning: bool = True,
             echo=print) -> list[DemoResult]:
    """Run the demo; ``full`` is Table 5.1 at full size (12000×12000 in, 3000×3000 out).

    Writes ``original.png``, ``translated.png``, ``ground_truth.png`` and ``difference.png`` (×10) to
    ``out_dir`` (each with its frame as ``NAME.json``) unless it is ``None``; returns the figures per mode.
    With ``planning``, then runs :func:`run_planning_demo` (the frame planned for a deep scene).
    """
    scale = 1.0 if full else scale
    src, dst = seed_frames(scale)
    scene = demo_scene()
    echo(f"lftorch demo: the seed's Table 5.1 change of frame at scale {scale:g}; scene: {_describe_scene(scene)}")
    for label, frame in (("original", src), ("translated", dst)):
        h, w = frame.image_shape
        echo(f"  {label:<10} {frame.describe()}, fov {frame.fov_deg[0]:g}°, size {frame.size[0]:g} -> {w}×{h} RGB")
    lf = render(scene, src, progress=progress)
    truth = render(scene, dst, progress=progress)
    echo(f"\n  {'mode':<9} {'ms':>9} {'MSE':>11} {'PSNR (dB)':>10}")
    results, written = [], None
    batch = lf.unsqueeze(0)
    tiny_src, tiny_dst = seed_frames(0.05)  # warm-up, so that no mode's time includes torch's start-up
    for mode in MODES:
        translate(torch.zeros(1, 3, *tiny_src.image_shape), tiny_src, tiny_dst, mode=mode)
    for mode in MODES:
        start = time.perf_counter()
        out = translate(batch, src, dst, mode=mode)[0]
        ms = (time.perf_counter() - start) * 1e3
        results.append(DemoResult(mode, ms, metrics.mse(out, truth), metrics.psnr(out, truth)))
        echo(f"  {mode:<9} {ms:9.1f} {results[-1].mse:11.3e} {results[-1].psnr_db:10.2f}")
        if mode == write_mode:
            written = out
    echo(f"  seed paper (its own Maya scene, full size): PSNR {SEED_PSNR_DB} dB")
    if out_dir is not None:
        out_dir = Path(out_dir)
        # Pictures to look at: clipped to what a PNG holds (bicubic overshoot, the difference's gain).
        io.write_light_field(out_dir / "original.png", lf, src, clip=True)
        io.write_light_field(out_dir / "translated.png", written, dst, clip=True)
        io.write_light_field(out_dir / "ground_truth.png", truth, dst, clip=True)
        io.write_image(out_dir / "difference.png", metrics.difference_image(written, truth, gain=10.0), clip=True)
        echo(f"\n  wrote {out_dir}/original.png, translated.png ({write_mode}), ground_truth.png, "
             f"difference.png (|translated - truth| × 10)")
    if planning:
        run_planning_demo(out_dir, echo=echo)
    return results


# ----------------------------------------------------------------------------- model only what the scene requires


def deep_scene(channels: int = 3) -> Scene:
    """Three cards at z = 4 … 5.3 before a wall at z = 6: a scene far from a capture plane at z = 0."""
    from .scene import Rectangle, random_texture

    cards = [
        Rectangle(4.0, (-1.2, -0.8), (2.4, 2.0), random_texture(11, 1.5, channels=channels)),
        Rectangle(4.6, (1.1, 0.6), (2.6, 2.2), random_texture(12, 1.2, channels=channels)),
        Rectangle(5.3, (-0.3, 1.5), (3.0, 1.6), random_texture(13, 1.0, channels=channels)),
    ]
    wall = Rectangle(6.0, (0.0, 0.0), (math.inf, math.inf), random_texture(14, 0.8, channels=channels))
    return Scene(tuple(cards) + (wall,), background=(0.0,) * channels)


@dataclass
class PlanningResult:
    case: str
    frame: Frame
    pixels: int
    psnr_db: list[float]  # one per eye


EYES = ((0.0, 0.0, -20.0), (1.5, 0.0, -20.0), (0.0, -1.5, -20.0), (-1.2, 1.2, -20.0))
VIEW_FOV_DEG, VIEW_SIZE = 16.0, (100, 100)


def run_planning_demo(out_dir: str | os.PathLike | None = "demo-out", *, scale: float = 1.0,
                      echo=print) -> list[PlanningResult]:
    """A scene at z = 4 … 6 captured densely at z = 0, then kept with ``frame_for_scene``'s few directions at
    the planned plane, or with the same budget left at z = 0; perspective views of each against the truth."""
    from . import view
    from .plan import frame_for_scene, pixel_count
    from .scene import render_view

    scene = deep_scene()
    hogels = max(2, round(100 * scale))
    capture = Frame(hogels=hogels, directions=48, fov_deg=40, size=10, z=0.0, name="dense capture")
    planned = frame_for_scene(capture, scene).replace(name="planned")
    budget = capture.replace(directions=planned.directions, name="same budget at z = 0")
    dense = render(scene, capture)
    cases = [("dense capture", capture, dense),
             ("planned frame", planned, translate(dense, capture, planned)),
             ("same budget at capture plane", budget, translate(dense, capture, budget))]
    size = tuple(max(2, round(s * scale)) for s in VIEW_SIZE)
    truths = [render_view(scene, eye, VIEW_FOV_DEG, size) for eye in EYES]
    near, far = scene.depth_range
    echo(f"\nmodel only what the scene requires: scene from z = {near:g} to {far:g}, captured at z = 0 with "
         f"{capture.directions[0]}×{capture.directions[1]} directions; planned frame z = {planned.z:g}, "
         f"{planned.directions[0]}×{planned.directions[1]} directions")
    echo(f"  {'case':<30} {'pixels':>12} {'saved':>7}   PSNR of {len(EYES)} views (dB)")
    results, shown = [], []
    for case, frame, lf in cases:
        views = [view.render(lf, frame, eye, VIEW_FOV_DEG, size) for eye in EYES]
        scores = [metrics.psnr(v, t) for v, t in zip(views, truths)]
        results.append(PlanningResult(case, frame, pixel_count(frame), scores))
        shown.append(views[1])
        saved = pixel_count(capture) / pixel_count(frame)
        echo(f"  {case:<30} {pixel_count(frame):>12,} {saved:>6.1f}×   "
             + "  ".join(f"{s:5.2f}" for s in scores) + f"   mean {sum(scores) / len(scores):.2f}")
    if out_dir is not None:
        picture = torch.cat([truths[1], *shown, metrics.difference_image(shown[1], truths[1], 4.0),
                             metrics.difference_image(shown[2], truths[1], 4.0)], dim=2)
        io.write_image(Path(out_dir) / "planning_views.png", picture, clip=True)
        echo(f"  wrote {out_dir}/planning_views.png: view from {EYES[1]}: truth, dense, planned, same budget at "
             f"z = 0, |planned − truth|×4, |budget − truth|×4")
    return results

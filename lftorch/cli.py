"""The ``lftorch`` command line.

Every error is one line naming the cause and the user's path (no traceback, exit status 2); Ctrl-C and SIGTERM
stop with a one-line summary (exit status 130), leaving no temporary file behind.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import signal
import sys
import warnings

from .translation import MODES


def _translate(args: argparse.Namespace) -> int:
    from . import io
    from .frame import Frame
    from .translation import NoSourceRayWarning, translate

    src_file = args.src or io.frame_path(args.input)
    guard = io.InputGuard([("the input", args.input), ("the input's frame", src_file),
                           ("the input's frame", io.frame_path(args.input)), ("the destination frame", args.dst)])
    guard.claim("the output", args.output)
    guard.claim("the output's frame", io.frame_path(args.output))
    if args.mask:
        guard.claim("the mask", args.mask)
    for target in filter(None, (args.output, args.mask)):
        _check_output(target, args.lossy)
    io.check_target(io.frame_path(args.output))
    src = Frame.load(args.src) if args.src else None
    dst = Frame.load(args.dst)
    io.check_shared_frame(args.output, dst)
    lf, src = io.read_light_field(args.input, frame=src)
    fmt = args.format or io.output_format(args.output, like=io.image_format(args.input))
    channels = io.channel_names(args.input)
    with warnings.catch_warnings():
        warnings.simplefilter("error", NoSourceRayWarning)
        try:
            out, mask = translate(lf, src, dst, mode=args.mode, return_mask=True)
        except NoSourceRayWarning as exc:
            raise ValueError(f"{args.input}: {exc}; nothing written") from None
    with contextlib.ExitStack() as renamed_last:  # the mask, where asked, is renamed after the output and its frame:
        if args.mask:                             # a failure of any of the three leaves all three as they were
            io.write_image(renamed_last.enter_context(io.atomic_path(args.mask)), mask, lossy=args.lossy)
        io.write_light_field(args.output, out, dst, format=fmt, clip=args.clip, lossy=args.lossy, channels=channels)
    print(f"{args.input} ({src.describe()}) -> {args.output} ({dst.describe()}, {fmt}), mode {args.mode}, "
          f"{float(mask.mean()) * 100:.1f}% of rays with data")
    return 0


def _check_output(target: str, lossy: bool, *, image: bool = True) -> None:
    """Before any work: ``target``'s folder can be written, ``target`` is not a folder or a read-only file, and (an
    ``image``) OpenImageIO writes its file type, one that keeps the values unless ``lossy``; errors name it. The
    temporary files that killed runs left in that folder are removed."""
    from . import io

    io.check_writable(os.path.dirname(target) or ".")
    io.check_target(target)
    io.remove_stale_temporaries(os.path.dirname(target) or ".")
    if image:
        try:
            io.file_extension(os.path.splitext(target)[1])
        except ValueError as exc:
            raise ValueError(f"{target}: {exc}") from None
        io.check_lossless(target, lossy)


def _translate_folder(args: argparse.Namespace) -> int:
    from .folder import FolderInterrupted, translate_folder
    from .frame import Frame

    try:
        report = translate_folder(args.input, args.output, Frame.load(args.dst), mode=args.mode, batch=args.batch,
                                  workers=args.workers, ext=args.ext, format=args.format, clip=args.clip,
                                  lossy=args.lossy, progress=not args.no_progress, wait=args.wait)
    except FolderInterrupted as stop:
        raise _Stopped(f"{stop.report.summary()}; run the same command again to resume") from None
    print(report.summary())
    if report.left_out:
        print(f"  left out {len(report.left_out)} image(s) with a record beside them (outputs of an earlier run), "
              f"e.g. {report.left_out[0]}", file=sys.stderr)
    for link in report.not_followed:
        print(f"  not followed (a folder link back to a folder above it): {link}", file=sys.stderr)
    for path, error in report.failed.items():
        print(f"  failed: {error}" if path in error else f"  failed: {path}: {error}", file=sys.stderr)
    return 1 if report.failed else 0


def _read_any_light_field(path: str, frame: str | None = None):
    """``(lf, frame)`` from an integral image (its frame ``frame`` or NAME.json beside it) or a folder of views."""
    import os

    from . import io
    from .data import read_views
    from .frame import Frame

    if os.path.isdir(path):
        if frame:
            raise ValueError(f"{path}: a folder of views has its own frame; --frame is for an image file")
        return read_views(path)
    return io.read_light_field(path, Frame.load(frame) if frame else None)


def _plan(args: argparse.Namespace) -> int:
    if args.psnr is not None and not (math.isfinite(args.psnr) and args.psnr > 0):
        raise ValueError(f"--psnr: a target in dB must be a finite number > 0, got {args.psnr}")
    _guard_planned(args)
    if args.input is None:
        return _plan_depth_range(args)
    if args.near is not None or args.far is not None:
        raise ValueError("give a light field (with --directions or --psnr) or --frame with --near/--far, not both")
    return _plan_light_field(args)


def _guard_planned(args: argparse.Namespace) -> None:
    """Refuse, before any work, a ``-o`` that would replace what ``plan`` reads: its frame, its light field, the
    light field's frame, or a file of its folder."""
    from . import io

    if not args.output:
        return
    inputs = [("the input frame", args.frame)] if args.frame else []
    if args.input is not None:
        inputs += _input_files(args.input)
    io.InputGuard(inputs).claim("the planned frame", args.output)
    _check_output(args.output, False, image=False)
    framed = io.images_framed_by(args.output)
    if framed:  # refused before the planning, whatever frame it finds (check_shared_frame would after it)
        raise ValueError(f"{args.output}: is the frame of {framed[0]}; writing the planned frame there would change "
                         f"that image's frame. Choose another output name")


def _input_files(path: str) -> list[tuple[str, object]]:
    """What reading the light field ``path`` reads: an image and its frame, or every file of a folder of views."""
    from pathlib import Path

    from . import io

    source = Path(path)
    if source.is_dir():
        return [("a file of the input folder", p) for p in source.iterdir() if p.is_file()]
    return [("the input", source), ("the input's frame", io.frame_path(source))]


def _plan_depth_range(args: argparse.Namespace) -> int:
    from .frame import Frame
    from .plan import frame_for_depth, pixel_count

    if args.frame is None or args.near is None or args.far is None:
        raise ValueError("without a light field, plan needs --frame, --near and --far")
    frame = Frame.load(args.frame)
    planned = frame_for_depth(frame, args.near, args.far)
    before, after = pixel_count(frame), pixel_count(planned)
    print(f"{frame.describe()} -> {planned.describe()}")
    print(f"scene depth {args.near:g} … {args.far:g}: frame at z = {planned.z:g}, directions "
          f"{planned.directions[0]}×{planned.directions[1]} (was {frame.directions[0]}×{frame.directions[1]})")
    print(f"pixels per channel: {before:,} -> {after:,} ({before / after:.1f}× fewer)" if after <= before else
          f"pixels per channel: {before:,} -> {after:,} ({after / before:.1f}× more: the frame was too sparse "
          f"for this depth range)")
    _write_planned(args, planned)
    return 0


def _plan_light_field(args: argparse.Namespace) -> int:
    from .augment import disparity
    from .plan import frame_for_light_field, pixel_count
    from .roundtrip import round_trip_psnr

    if (args.directions is None) == (args.psnr is None):
        raise ValueError("plan a light field for a budget (--directions N) or a target (--psnr DB), one of them")
    lf, frame = _read_any_light_field(args.input, args.frame)
    if args.directions is not None and args.directions > min(frame.directions):
        raise ValueError(f"--directions {args.directions}: the capture {args.input} has {frame.directions[0]}×"
                         f"{frame.directions[1]} directions; a budget is at most {min(frame.directions)}")
    border = min(frame.hogels) // 16 if args.border is None else args.border
    if 2 * border >= min(frame.hogels):
        raise ValueError(f"--border {border}: cutting {border} hogels from each side leaves nothing of the "
                         f"{frame.hogels[0]}×{frame.hogels[1]} hogels of {args.input}")
    _status(f"planning {args.input}: round trips onto reduced frames and back, searched coarse to fine ...")
    planned = frame_for_light_field(lf, frame, directions=args.directions, psnr=args.psnr,
                                    search=tuple(args.search), border=border, mode=args.mode)
    score = lambda f: round_trip_psnr(lf, frame, f, border=border, mode=args.mode)  # noqa: E731
    rows = [("capture plane, same directions", frame.replace(directions=planned.directions))]
    if args.psnr is not None:  # the fewest directions that reach the target without moving the frame
        budgets = [frame.replace(directions=tuple(min(a, n) for n in frame.directions))
                   for a in range(1, max(frame.directions) + 1)]
        reached = next((f for f in _progress(budgets, "capture plane budgets", args) if score(f) >= args.psnr), None)
        rows.append(("capture plane, fewest for target", reached or frame))  # the capture itself, if none
    rows.append(("planned from the light field", planned))
    (ax, ay), total = frame.directions, pixel_count(frame)
    print(f"{args.input}: {frame.describe()}, {total:,} pixels per channel; round trip onto each frame and back, "
          f"PSNR over all {ax * ay} views ({border} px border cut)")
    print(f"  {'frame':<33} {'z':>10} {'disparity':>9} {'directions':>10} {'pixels':>12} {'saved':>7} {'PSNR (dB)':>9}")
    for label, reduced in _progress(rows, "scoring the rows", args):
        print(f"  {label:<33} {reduced.z:>10.5g} {round(float(disparity(frame, reduced.z)), 2) + 0.0:>9.2f} "
              f"{reduced.directions[0]:>7}×{reduced.directions[1]:<2} {pixel_count(reduced):>12,} "
              f"{total / pixel_count(reduced):>6.1f}× {score(reduced):>9.2f}")
    _write_planned(args, planned)
    return 0


def _write_planned(args: argparse.Namespace, planned) -> None:
    from . import io

    if args.output:
        io.write_frame(args.output, planned)
        print(f"wrote {args.output}")


def _status(line: str) -> None:
    """One line on stderr before a long step that has no steps to count."""
    print(line, file=sys.stderr, flush=True)


def _progress(items, label: str, args: argparse.Namespace):
    """``items`` with a progress bar on stderr (none with --no-progress)."""
    if getattr(args, "no_progress", False):
        return items
    from tqdm.auto import tqdm

    return tqdm(items, desc=label, leave=False)


def _show(args: argparse.Namespace) -> int:
    from pathlib import Path

    import torch

    from . import io
    from .view import sweep

    inputs = [entry for path in args.inputs for entry in _input_files(path)]
    guard = io.InputGuard(inputs + ([("the disparity map", Path(args.disparity))] if args.disparity else []))
    guard.claim("the output", args.output)
    target = "animation" if Path(args.output).suffix.lower() == ".gif" else "sheet"
    _check_output(args.output, args.lossy, image=target == "sheet")
    lfs = [_read_any_light_field(path) for path in _progress(args.inputs, "reading", args)]
    if args.disparity:
        lfs = _with_depth_guided(lfs, args.disparity, args.mode)
    first = lfs[0][1]
    size = None if args.width is None else (args.width, max(1, round(args.width * first.size[1] / first.size[0])))
    views = sweep(lfs, args.views, size=size, mode=args.mode, progress=not args.no_progress)  # (eyes, lfs, C, H, W)
    eyes, count, channels, height, width = views.shape
    gap = torch.ones(eyes, count, channels, height, 4)  # a white line between light fields (and eyes)
    rows = torch.cat([views, gap], dim=-1).permute(0, 2, 3, 1, 4).reshape(eyes, channels, height, -1)[..., :-4]
    if target == "animation":
        frames = torch.cat([rows, rows.flip(0)[1:-1]]) if len(rows) > 2 else rows  # there and back
        io.write_animation(args.output, frames, fps=args.fps)
        what = f"an animation of {len(frames)} frames"
    else:
        sheet = torch.cat([rows, torch.ones(eyes, channels, 4, rows.shape[-1])], dim=-2).permute(1, 0, 2, 3)
        io.write_image(args.output, sheet.reshape(channels, -1, rows.shape[-1])[:, :-4], lossy=args.lossy)
        what = f"a sheet of {len(rows)} rows (eyes, left to right = {', '.join(args.inputs)})"
    print(f"wrote {args.output}: {what}; {args.views} eyes across the viewing zone of {first.describe()}")
    return 0


def _with_depth_guided(lfs: list, path: str, mode: str) -> list:
    """``lfs`` with each light field after the first followed by its depth-guided way back onto the first one's
    frame (:func:`lftorch.depth_translate`), ``path`` the scene's disparity on the first one's centre view."""
    from .data import read_pfm
    from .depth_translation import depth_translate

    disparity = read_pfm(path)
    frame = lfs[0][1]
    if disparity.ndim != 2 or tuple(disparity.shape) != frame.hogels[::-1]:
        raise ValueError(f"{path}: a disparity map of {tuple(disparity.shape)} pixels; the centre view of "
                         f"{frame.describe()} has {frame.hogels[1]}×{frame.hogels[0]} (rows × columns)")
    shown = [lfs[0]]
    for lf, kept in lfs[1:]:
        shown += [(lf, kept), (depth_translate(lf, kept, frame, disparity, frame, mode=mode), frame)]
    return shown


def _bench(args: argparse.Namespace) -> int:
    from . import io
    from .bench import output_names, run_bench

    io.check_writable(args.out)
    for name in output_names(args.quick):  # a folder or read-only file of one of its names, refused before the run
        io.check_target(os.path.join(args.out, name))
    run_bench(args.out, quick=args.quick, progress=not args.no_progress)
    return 0


def _demo(args: argparse.Namespace) -> int:
    from . import io
    from .demo import run_demo

    io.check_writable(args.out)
    run_demo(args.out, full=args.full, scale=args.scale, write_mode=args.mode, progress=not args.no_progress)
    return 0


# ------------------------------------------------------------------------------------------- parser helpers


class _Parser(argparse.ArgumentParser):
    """argparse that takes ``-1e6`` and ``-.5`` as numbers, not as options (its own test knows only ``-1``, ``-1.5``)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


def _count(minimum: int):
    """An argparse type: an integer >= ``minimum``."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        return value
    return parse


def _number(text: str, accept, rule: str) -> float:
    """``text`` as a float that ``accept`` takes, else an argparse error saying ``rule``."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not accept(value):  # NaN fails every rule: each asks for a comparison to hold
        raise argparse.ArgumentTypeError(f"must {rule}, got {text}")
    return value


def _fraction(text: str) -> float:
    """An argparse type: a number in (0, 1]."""
    return _number(text, lambda v: 0 < v <= 1, "lie in (0, 1]")


def _positive(text: str) -> float:
    """An argparse type: a finite number > 0."""
    return _number(text, lambda v: math.isfinite(v) and v > 0, "be a finite number > 0")


def _finite(text: str) -> float:
    """An argparse type: a finite number."""
    return _number(text, math.isfinite, "be a finite number")


def _extension(text: str) -> str:
    """An argparse type: ``exr`` or ``.exr`` -> ``.exr``."""
    from . import io

    try:
        return io.file_extension(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _add_mode(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--mode", choices=MODES, default="bilinear", help="interpolation (default: %(default)s)")


def _add_no_progress(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def _add_precision(parser: argparse.ArgumentParser) -> None:
    from .io import PIXEL_FORMATS

    parser.add_argument("--format", choices=PIXEL_FORMATS,
                        help="output pixel format (default: the input's, where the output file type stores it; "
                             "else the nearest that holds it, e.g. float EXR -> 16-bit PNG)")
    parser.add_argument("--clip", action="store_true",
                        help="clip values the output format cannot hold (NaN, inf, outside [0, 1] for integer "
                             "formats, e.g. bicubic overshoot) instead of refusing to write them")
    parser.add_argument("--lossy", action="store_true",
                        help="allow output file types that change the values written (JPEG, WebP, GIF, Radiance "
                             "HDR), which are refused otherwise")


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = _Parser(
        prog="lftorch", description="Light-field frame translation: re-sample a light field onto a moved frame.")
    parser.add_argument("--version", action="version", version=f"lftorch {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("translate", help="translate an integral image onto another frame",
                       description="Translate an integral image IN (any OpenImageIO format) from its frame onto "
                                   "the frame --dst; writes OUT and its frame as OUT's NAME.json, verified and "
                                   "atomically. Never writes over IN, its frame or --dst.")
    p.add_argument("input", metavar="IN", help="integral image; its frame is IN's NAME.json unless --src is given")
    p.add_argument("--src", metavar="A.json", help="frame of IN (default: NAME.json beside IN)")
    p.add_argument("--dst", metavar="B.json", required=True, help="frame to translate onto")
    p.add_argument("-o", "--output", metavar="OUT", required=True, help="output image (format from the extension)")
    _add_mode(p)
    p.add_argument("--mask", metavar="MASK_OUT", help="also write the validity mask (1 where a ray had data)")
    _add_precision(p)
    p.set_defaults(run=_translate)

    p = sub.add_parser("translate-folder", help="translate every integral image of a folder onto one frame",
                       description="Translate every integral image under IN_DIR (with NAME.json or a folder "
                                   "frame.json) onto --dst, writing OUT_DIR/<same relative path>, its frame and a "
                                   "record of what made it (NAME.ext.lftorch.json); OUT_DIR/.lftorch-lock (-mutex) "
                                   "keep a second run out while one writes and go when it ends (a killed run's "
                                   "are taken over). Resumable: outputs made with the same settings from "
                                   "the same sources (by content) are skipped, anything else is redone. A bad file is reported "
                                   "and skipped; the exit status is 1 if any failed. Under torchrun each rank "
                                   "takes its shard (RANK, WORLD_SIZE), e.g. torchrun --nproc-per-node 2 -m "
                                   "lftorch translate-folder IN OUT --dst B.json.")
    p.add_argument("input", metavar="IN_DIR", help="folder of integral images, searched recursively (outputs of "
                                                   "earlier runs, with a record beside them, are left out)")
    p.add_argument("output", metavar="OUT_DIR", help="output folder (not IN_DIR; inside it, it is never read)")
    p.add_argument("--dst", metavar="FRAME.json", required=True, help="frame to translate onto")
    _add_mode(p)
    p.add_argument("--workers", type=_count(0), default=2, help="DataLoader worker processes (default: %(default)s)")
    p.add_argument("--batch", type=_count(1), default=4, help="light fields per batch (default: %(default)s)")
    p.add_argument("--ext", type=_extension, help="output file type, e.g. exr or .exr (default: the input's)")
    _add_precision(p)
    p.add_argument("--wait", action="store_true",
                   help="if another run is writing OUT_DIR, wait for it to finish (default: stop with an error)")
    _add_no_progress(p)
    p.set_defaults(run=_translate_folder)

    p = sub.add_parser("plan", help="the frame that keeps a scene with the fewest directions (depth of field: README, "
                                     "'Model only what the scene requires')",
                       description="With a light field LF (an integral image with its frame, an HCI folder or a "
                                   "folder of views): find the plane where a budget of directions (--directions) "
                                   "loses least, or the fewest directions that reach a PSNR (--psnr), by the round "
                                   "trip onto the reduced frame and back, and print it against the capture plane. "
                                   "With --frame, --near and --far: place the frame for that depth range with the "
                                   "fewest directions that keep it at full detail, and print the saving.")
    p.add_argument("input", metavar="LF", nargs="?", help="the dense light field: image file or folder of views")
    p.add_argument("--frame", metavar="A.json", help="the capture's frame (default for an image: NAME.json)")
    p.add_argument("--directions", type=_count(1), help="budget of directions per axis (at most the capture's)")
    p.add_argument("--psnr", type=float, help="target round-trip PSNR in dB over all views (finite, > 0)")
    p.add_argument("--search", type=_finite, nargs=2, default=(-4.0, 4.0), metavar=("NEAR", "FAR"),
                   help="disparities of the nearest and farthest plane tried, hogels per direction step of the "
                        "capture (default: %(default)s)")
    p.add_argument("--border", type=_count(0), help="hogels cut from each side of every view before scoring, >= 0 "
                                                    "(default: a sixteenth of the views)")
    p.add_argument("--near", type=_finite, help="nearest scene depth (absolute z), with --frame and no LF")
    p.add_argument("--far", type=_finite, help="farthest scene depth (absolute z), with --frame and no LF")
    _add_mode(p)
    p.add_argument("-o", "--output", metavar="B.json", help="write the planned frame (never over an input, or over "
                                                          "the frame of an image beside it)")
    _add_no_progress(p)
    p.set_defaults(run=_plan)

    p = sub.add_parser("show", help="the display simulator: views of light fields swept across the viewing zone",
                       description="Render perspective views of each light field LF (an integral image with "
                                   "NAME.json beside it, an HCI folder or a folder of views) from eyes swept along "
                                   "x across the first one's viewing zone (for a camera array: its cameras), side "
                                   "by side, and write them as an animated GIF (OUT.gif) or a contact sheet "
                                   "(any other image type: one row per eye).")
    p.add_argument("inputs", metavar="LF", nargs="+", help="light fields, shown left to right")
    p.add_argument("-o", "--output", metavar="OUT", required=True, help="sweep.gif, or an image for a sheet")
    p.add_argument("--views", type=_count(1), default=9, help="eyes across the viewing zone (default: %(default)s)")
    p.add_argument("--width", type=_count(1), help="width of each view in pixels (default: the first frame's hogels)")
    p.add_argument("--fps", type=_positive, default=8.0, help="frames per second of a GIF (default: %(default)s)")
    p.add_argument("--disparity", metavar="D.pfm",
                   help="the scene's disparity on the first LF's centre view (a PFM file, HCI's ground truth as it "
                        "is): each LF after the first is also shown brought back onto the first one's frame along "
                        "the scene's surface (lftorch.depth_translate)")
    _add_mode(p)
    p.add_argument("--lossy", action="store_true", help="allow a sheet in a file type that changes the values "
                                                      "written (JPEG, WebP), refused otherwise")
    _add_no_progress(p)
    p.set_defaults(run=_show)

    p = sub.add_parser("bench", help="measure speed, accuracy and memory side by side with peers",
                       description="Time, PSNR/MSE against the analytic ground truth, and peak memory of lftorch's "
                                   "modes and dtypes, onnxruntime, scipy.ndimage.map_coordinates and the seed's "
                                   "forward mapping, on the Table 5.1 change of frame and a training batch; and "
                                   "bilinear against the machine's floor (the needed source rows' 64-byte cache lines at the "
                                   "measured read bandwidth plus the output at the measured write bandwidth, or a "
                                   "read probe of exactly the needed values, whichever is longer; every figure names "
                                   "the CPU, its vector path and the load); the augmentation pipeline against plain "
                                   "numpy (samples/s); and, in the full run, the fused kernel against a compiled "
                                   "pure-torch separable gather in every mode. Writes DIR/tradeoff.csv, "
                                   "DIR/tradeoff.png, DIR/floor.csv, DIR/augment.csv and (full run) "
                                   "DIR/compiled_gather.csv.")
    p.add_argument("--quick", action="store_true", help="Table 5.1 at half scale (under two minutes on 2 cores)")
    p.add_argument("--out", default="bench-out", metavar="DIR", help="where to write (default: %(default)s)")
    _add_no_progress(p)
    p.set_defaults(run=_bench)

    p = sub.add_parser("demo", help="the seed's Table 5.1 experiment on a built-in scene (no downloads)",
                       description="Render a built-in scene at the seed's original frame, translate it onto the "
                                   "seed's translated frame, compare with the ground truth rendered there "
                                   "(MSE, PSNR per mode) and write, into DIR (replacing files of these names), "
                                   "original.png, translated.png (--mode) and ground_truth.png, each with its frame "
                                   "as NAME.json, difference.png (x10) and planning_views.png: 8-bit pictures to look "
                                   "at, values clipped to [0, 1].")
    p.add_argument("--out", default="demo-out", metavar="DIR", help="where to write images (default: %(default)s)")
    p.add_argument("--full", action="store_true",
                   help="Table 5.1 at full size: 12000×12000 RGB in, 3000×3000 out (about 6 GB of memory)")
    p.add_argument("--scale", type=_fraction, default=0.5,
                   help="scale of hogel and direction counts without --full, in (0, 1] (default: %(default)s)")
    p.add_argument("--mode", choices=MODES, default="bilinear", help="mode whose output is written")
    _add_no_progress(p)
    p.set_defaults(run=_demo)
    return parser


# ------------------------------------------------------------------------------------------- running


class _Stopped(Exception):
    """Ctrl-C or SIGTERM, with the one line to print."""


def _terminate(signum, _frame):
    raise KeyboardInterrupt  # unwinds like Ctrl-C: temporary files are removed on the way out


def main(argv: list[str] | None = None) -> int:
    from .frame import FrameError

    for stream in (sys.stdout, sys.stderr):  # a file name that is not UTF-8 is printed escaped, never a crash
        if hasattr(stream, "reconfigure"):
            stream.reconfigure(errors="backslashreplace")
    args = build_parser().parse_args(argv)
    previous = signal.signal(signal.SIGTERM, _terminate) if _main_thread() else None
    try:
        return args.run(args)
    except (OSError, ValueError, FrameError, MemoryError) as exc:
        print(f"lftorch {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except (_Stopped, KeyboardInterrupt) as exc:
        detail = f": {exc}" if isinstance(exc, _Stopped) else ""
        print(f"lftorch {args.command}: interrupted{detail}", file=sys.stderr)
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


if __name__ == "__main__":
    sys.exit(main())

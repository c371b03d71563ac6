"""The ``lftorch`` command line."""

from __future__ import annotations

import argparse
import sys

from .translation import MODES


def _translate(args: argparse.Namespace) -> int:
    from . import io
    from .frame import Frame
    from .translation import translate

    src = Frame.load(args.src) if args.src else None
    lf, src = io.read_light_field(args.input, frame=src)
    dst = Frame.load(args.dst)
    out, mask = translate(lf, src, dst, mode=args.mode, return_mask=True)
    io.write_light_field(args.output, out, dst)
    if args.mask:
        io.write_image(args.mask, mask)
    print(f"{args.input} ({src.describe()}) -> {args.output} ({dst.describe()}), mode {args.mode}, "
          f"{float(mask.mean()) * 100:.1f}% of rays with data")
    return 0


def _translate_folder(args: argparse.Namespace) -> int:
    from .folder import translate_folder
    from .frame import Frame

    report = translate_folder(args.input, args.output, Frame.load(args.dst), mode=args.mode, batch=args.batch,
                              workers=args.workers, ext=args.ext, progress=not args.no_progress)
    print(f"translated {len(report.translated)}, skipped {len(report.skipped)} (already done), "
          f"failed {len(report.failed)}")
    for path, error in report.failed.items():
        print(f"  failed: {error}" if path in error else f"  failed: {path}: {error}", file=sys.stderr)
    return 1 if report.failed else 0


def _plan(args: argparse.Namespace) -> int:
    from .frame import Frame
    from .plan import frame_for_depth, pixel_count

    frame = Frame.load(args.frame)
    planned = frame_for_depth(frame, args.near, args.far)
    before, after = pixel_count(frame), pixel_count(planned)
    print(f"{frame.describe()} -> {planned.describe()}")
    print(f"scene depth {args.near:g} … {args.far:g}: frame at z = {planned.z:g}, directions "
          f"{planned.directions[0]}×{planned.directions[1]} (was {frame.directions[0]}×{frame.directions[1]})")
    print(f"pixels per channel: {before:,} -> {after:,} ({before / after:.1f}× fewer)" if after <= before else
          f"pixels per channel: {before:,} -> {after:,} ({after / before:.1f}× more: the frame was too sparse "
          f"for this depth range)")
    if args.output:
        planned.save(args.output)
        print(f"wrote {args.output}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    from .bench import run_bench

    run_bench(args.out, quick=args.quick, progress=not args.no_progress)
    return 0


def _demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    run_demo(args.out, full=args.full, scale=args.scale, write_mode=args.mode, progress=not args.no_progress)
    return 0


def _add_mode(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--mode", choices=MODES, default="bilinear", help="interpolation (default: %(default)s)")


def _add_no_progress(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lftorch", description="Light-field frame translation: re-sample a light field onto a moved frame.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("translate", help="translate an integral image onto another frame",
                       description="Translate an integral image IN (any OpenImageIO format) from its frame onto "
                                   "the frame --dst; writes OUT and its frame as OUT's NAME.json.")
    p.add_argument("input", metavar="IN", help="integral image; its frame is IN's NAME.json unless --src is given")
    p.add_argument("--src", metavar="A.json", help="frame of IN (default: NAME.json beside IN)")
    p.add_argument("--dst", metavar="B.json", required=True, help="frame to translate onto")
    p.add_argument("-o", "--output", metavar="OUT", required=True, help="output image (format from the extension)")
    _add_mode(p)
    p.add_argument("--mask", metavar="MASK_OUT", help="also write the validity mask (1 where a ray had data)")
    p.set_defaults(run=_translate)

    p = sub.add_parser("translate-folder", help="translate every integral image of a folder onto one frame",
                       description="Translate every integral image under IN_DIR (with NAME.json or a folder "
                                   "frame.json) onto --dst, writing OUT_DIR/<same relative path> and its frame. "
                                   "Resumable: complete outputs are skipped. A bad file is reported and skipped; "
                                   "the exit status is 1 if any failed. Under torchrun each rank takes its shard "
                                   "(RANK, WORLD_SIZE), e.g. torchrun --nproc-per-node 2 -m lftorch "
                                   "translate-folder IN OUT --dst B.json.")
    p.add_argument("input", metavar="IN_DIR")
    p.add_argument("output", metavar="OUT_DIR")
    p.add_argument("--dst", metavar="FRAME.json", required=True, help="frame to translate onto")
    _add_mode(p)
    p.add_argument("--workers", type=int, default=2, help="DataLoader worker processes (default: %(default)s)")
    p.add_argument("--batch", type=int, default=4, help="light fields per batch (default: %(default)s)")
    p.add_argument("--ext", help="output file type, e.g. .exr (default: the input's)")
    _add_no_progress(p)
    p.set_defaults(run=_translate_folder)

    p = sub.add_parser("plan", help="the frame that keeps a depth range at full detail with fewest directions",
                       description="Place the frame at the middle of the scene's depth range and give it the "
                                   "fewest directions that keep full spatial resolution there (DESIGN.md §6); "
                                   "print the saving.")
    p.add_argument("--frame", metavar="A.json", required=True, help="the capture's frame (hogels, size, fov kept)")
    p.add_argument("--near", type=float, required=True, help="nearest scene depth (absolute z)")
    p.add_argument("--far", type=float, required=True, help="farthest scene depth (absolute z)")
    p.add_argument("-o", "--output", metavar="B.json", help="write the planned frame")
    p.set_defaults(run=_plan)

    p = sub.add_parser("bench", help="measure speed, accuracy and memory side by side with peers",
                       description="Time, PSNR/MSE against the analytic ground truth, and peak memory of lftorch's "
                                   "modes and dtypes, onnxruntime, scipy.ndimage.map_coordinates and the seed's "
                                   "forward mapping, on the Table 5.1 change of frame and a training batch. Writes "
                                   "DIR/tradeoff.csv and DIR/tradeoff.png.")
    p.add_argument("--quick", action="store_true", help="Table 5.1 at half scale (under two minutes on 2 cores)")
    p.add_argument("--out", default="bench-out", metavar="DIR", help="where to write (default: %(default)s)")
    _add_no_progress(p)
    p.set_defaults(run=_bench)

    p = sub.add_parser("demo", help="the seed's Table 5.1 experiment on a built-in scene (no downloads)",
                       description="Render a built-in scene at the seed's original frame, translate it onto the "
                                   "seed's translated frame, compare with the ground truth rendered there "
                                   "(MSE, PSNR per mode) and write the images.")
    p.add_argument("--out", default="demo-out", metavar="DIR", help="where to write images (default: %(default)s)")
    p.add_argument("--full", action="store_true",
                   help="Table 5.1 at full size: 12000×12000 RGB in, 3000×3000 out (about 6 GB of memory)")
    p.add_argument("--scale", type=float, default=0.5,
                   help="scale of hogel and direction counts without --full (default: %(default)s)")
    p.add_argument("--mode", choices=MODES, default="bilinear", help="mode whose output is written")
    _add_no_progress(p)
    p.set_defaults(run=_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except (OSError, ValueError) as exc:
        print(f"lftorch {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

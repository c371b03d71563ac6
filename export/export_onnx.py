#!/usr/bin/env python
"""Export a frame translation (src -> dst) to ONNX, check the graph, and compare runtimes with torch.

    python export/export_onnx.py --src configs/demo-original.json --dst configs/demo-translated.json -o model.onnx
    python export/export_onnx.py ... --check onnxruntime,reference,openvino,tract --time
    python export/export_onnx.py ... --dz-range 0.5,1.5      # bilinear reads only the rows that range needs
    python export/export_onnx.py ... --precision float16

Inputs ``lf`` (float32 (B, C, H, W), dynamic batch; float16 with --precision float16) and ``dz`` (float32
(B,), one per sample: another count is an error); output ``out`` (and ``mask`` with --mask). Each runtime named
in --check that is installed runs the graph on random input (another batch size than the exported one, Δz per
sample, within --dz-range) against torch; "reference" is the ONNX specification's own evaluator (onnx.reference:
seconds on gather graphs, slow on GridSample), "openvino" compiles through lftorch.export.compile_openvino
(float32), "tract" is the Rust engine (PyPI tract), which needs every shape but the batch known at load.
--time also times torch and each runtime on that input, side by side (interleaved rounds, minimum).
Exits non-zero if the graph fails a check or a runtime disagrees with torch.
"""

import argparse
import sys

import torch

from lftorch import Frame, FrameTranslation
from lftorch.atomic import InputGuard
from lftorch.cli import _count  # an argparse integer >= a minimum, as the command line's
from lftorch.export import (DEFAULT_OPSET, PRECISIONS, RUNTIMES, available_runtimes, check_against_torch, export_onnx,
                            parity_tolerance, runtime_session, time_side_by_side)
from lftorch.export_graph import FORMULATIONS
from lftorch.translation import MODES


def _runtimes(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in RUNTIMES]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"unknown runtime(s) {unknown or [text]}; choose from {','.join(RUNTIMES)}")
    return names


def _dz_range(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--dz-range takes LO,HI (two numbers), got {text!r}") from None
    return lo, hi


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--src", required=True, metavar="SRC.json", help="frame of the input light fields")
    parser.add_argument("--dst", required=True, metavar="DST.json", help="frame of the output")
    parser.add_argument("-o", "--output", required=True, metavar="MODEL.onnx")
    parser.add_argument("--mode", choices=MODES, default="bilinear")
    parser.add_argument("--opset", type=int, default=DEFAULT_OPSET, help="ONNX opset, >= 16 (default: %(default)s)")
    parser.add_argument("--formulation", choices=FORMULATIONS, help="how bilinear/bicubic sample (default: "
                        "gather for bicubic, grid_sample for bilinear; see lftorch.export_graph)")
    parser.add_argument("--mask", action="store_true", help="also output the validity mask")
    parser.add_argument("--precision", choices=PRECISIONS, default="float32",
                        help="float16: lf, out and the taps in float16 (gather; agrees to 2e-3)")
    parser.add_argument("--dz-range", type=_dz_range, metavar="LO,HI",
                        help="the Δz the model will get: bilinear then reads only the source rows that range needs "
                             "(GridSample; a Δz outside it gives NaN); default: every row, any Δz")
    parser.add_argument("--channels", type=_count(1), default=3, help="channels of the check's random input")
    parser.add_argument("--batch", type=_count(1), default=3, help="batch of the check's random input (default: 3)")
    parser.add_argument("--check", type=_runtimes, default=["onnxruntime"], metavar="R1,R2",
                        help=f"runtimes to check against torch, of {','.join(RUNTIMES)} (default: onnxruntime)")
    parser.add_argument("--time", action="store_true", help="time torch and each checked runtime side by side")
    parser.add_argument("--rounds", type=_count(1), default=5,
                        help="rounds of --time (default: 5; reference runs once)")
    parser.add_argument("--tolerance", type=float, help="max |runtime - torch| allowed (default: 1e-5, more for "
                        "frames wider than 20 samples: float32 grid rounding, see lftorch.export.parity_tolerance)")
    args = parser.parse_args(argv)

    try:  # a bad frame file, an unwritable model: one line naming the file, never a traceback
        src, dst = Frame.load(args.src), Frame.load(args.dst)
        # the one guard of every writer: never over what it reads
        InputGuard([("the source frame", args.src), ("the destination frame", args.dst)]).claim("the model",
                                                                                              args.output)
        print(f"exporting {src.describe()} -> {dst.describe()}, {args.mode} (torch.onnx.export: seconds) ...",
              file=sys.stderr, flush=True)
        report = export_onnx(src, dst, args.output, mode=args.mode, opset=args.opset, mask=args.mask,
                             channels=args.channels, formulation=args.formulation, precision=args.precision,
                             dz_range=args.dz_range)
    except (ValueError, OSError) as exc:
        print(f"export_onnx: FAILED: {exc}", file=sys.stderr)
        return 1
    tolerance = parity_tolerance(src, args.precision) if args.tolerance is None else args.tolerance
    installed = available_runtimes()
    sampling = (f"GridSample mode {report.grid_sample_modes[0]!r}" if report.grid_sample_modes
                else "Gather by index" if args.mode == "nearest" else "Gather of weighted taps by index")
    print(f"wrote {args.output}: opset {report.opset}, {sampling}, "
          f"{len(report.op_types)} op types ({', '.join(report.op_types)}), "
          f"largest constant {report.largest_constant_bytes} bytes")
    failed, runtimes_unchecked = False, []
    for runtime in args.check:
        if runtime not in installed:
            print(f"{runtime}: not installed, not checked")
            continue
        try:
            diff = check_against_torch(args.output, src, dst, mode=args.mode, batch=args.batch,
                                       channels=args.channels, tolerance=tolerance, runtime=runtime)
        except AssertionError as exc:
            print(f"export_onnx: FAILED: {exc}", file=sys.stderr)
            failed = True
            continue
        except ValueError as exc:  # the runtime cannot run this model (the reference evaluator below opset 20)
            print(f"{runtime}: not checked: {exc}")
            runtimes_unchecked.append(runtime)
            continue
        print(f"{runtime} vs torch (batch {args.batch}, Δz per sample): max |difference| = {diff:.3g} "
              f"<= {tolerance:.3g}")
    if args.time and not failed:
        _print_times(args, src, dst, [r for r in args.check if r in installed and r not in runtimes_unchecked])
    return 1 if failed else 0


def _print_times(args, src: Frame, dst: Frame, runtimes: list[str]) -> None:
    gen = torch.Generator().manual_seed(1)
    lf = torch.rand(args.batch, args.channels, *src.image_shape, generator=gen)
    lo, hi = args.dz_range or (dst.z - src.z - 0.25, dst.z - src.z + 0.25)
    dz = (lo + (hi - lo) * torch.rand(args.batch, generator=gen)).float()
    feed = {"lf": (lf.half() if args.precision == "float16" else lf).numpy(), "dz": dz.numpy()}
    op = FrameTranslation(src, dst, mode=args.mode, return_mask=args.mask)
    threads = torch.get_num_threads()
    runs = {"torch": lambda: op(lf, dz=dz)}
    runs.update({r: (lambda run: lambda: run(feed))(runtime_session(args.output, r, threads=threads))
                 for r in runtimes if r != "reference"})
    times = time_side_by_side(runs, args.rounds)
    if "reference" in runtimes:  # orders of magnitude slower: one run, after the others
        reference = runtime_session(args.output, "reference")
        times.update(time_side_by_side({"reference": lambda: reference(feed)}, 1, warm_up=False))
    print(f"time, batch {args.batch}, {threads} threads (minimum of {args.rounds} interleaved rounds):")
    for name, ms in times.items():
        print(f"  {name:<12} {ms:10.1f} ms  {ms / times['torch']:6.2f}x torch")


if __name__ == "__main__":
    sys.exit(main())

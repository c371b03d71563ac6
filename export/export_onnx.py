#!/usr/bin/env python
"""Export FrameTranslation(src, dst) to ONNX, check the graph, and compare onnxruntime with torch.

    python export/export_onnx.py --src configs/demo-original.json --dst configs/demo-translated.json -o model.onnx

Inputs ``lf`` (float32 (B, C, H, W), dynamic batch) and ``dz`` (float32 (B,)); output ``out`` (and ``mask``
with --mask). Exits non-zero if the graph fails a check or onnxruntime disagrees with torch.
"""

import argparse
import sys

from lftorch import Frame
from lftorch.export import DEFAULT_OPSET, check_against_torch, export_onnx, parity_tolerance
from lftorch.translate import MODES


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--src", required=True, metavar="SRC.json", help="frame of the input light fields")
    parser.add_argument("--dst", required=True, metavar="DST.json", help="frame of the output")
    parser.add_argument("-o", "--output", required=True, metavar="MODEL.onnx")
    parser.add_argument("--mode", choices=MODES, default="bilinear")
    parser.add_argument("--opset", type=int, default=DEFAULT_OPSET, help="ONNX opset, >= 16 (default: %(default)s)")
    parser.add_argument("--mask", action="store_true", help="also output the validity mask")
    parser.add_argument("--channels", type=int, default=3, help="channels of the check's random input")
    parser.add_argument("--tolerance", type=float, help="max |ORT - torch| allowed (default: 1e-5, more for frames "
                        "wider than 20 samples: float32 grid rounding, see lftorch.export.parity_tolerance)")
    args = parser.parse_args(argv)

    src, dst = Frame.load(args.src), Frame.load(args.dst)
    tolerance = parity_tolerance(src) if args.tolerance is None else args.tolerance
    try:
        report = export_onnx(src, dst, args.output, mode=args.mode, opset=args.opset, mask=args.mask,
                             channels=args.channels)
        print(f"wrote {args.output}: opset {report.opset}, GridSample mode {report.grid_sample_modes[0]!r}, "
              f"{len(report.op_types)} op types ({', '.join(report.op_types)}), "
              f"largest constant {report.largest_constant_bytes} bytes")
        diff = check_against_torch(args.output, src, dst, mode=args.mode, channels=args.channels,
                                   tolerance=tolerance)
    except (ValueError, AssertionError) as exc:
        print(f"export_onnx: FAILED: {exc}", file=sys.stderr)
        return 1
    print(f"onnxruntime vs torch (batch 3, Δz per sample): max |difference| = {diff:.3g} <= {tolerance:.3g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python
"""Translate an integral image with an exported model, as a deployment would: onnxruntime, numpy and
OpenImageIO only — no torch.

    python export/export_onnx.py --src configs/demo-original.json --dst configs/demo-translated.json -o model.onnx
    python examples/onnx_inference.py model.onnx demo-out/original.png translated.exr [--dz 1.0]

The model carries its frames in its metadata; Δz defaults to dst.z − src.z and must be finite (the graph
itself returns 0, with mask 0, for every ray of a sample whose Δz is not) and inside the model's
lftorch.dz_range where it has one (exported with dz_range=). A float16 model gets float16 input.
examples/openvino_inference.py does the same with OpenVINO, examples/onnx_inference.mjs in JavaScript. The output
goes through lftorch's own guarded writer (``lftorch.imagefile``, numpy and OpenImageIO only): never over the input
or the model, verified before it replaces anything, in the input's precision and channel names; values its format
cannot hold are refused unless --clip.
"""

import argparse
import json
import math
import os
import sys

import numpy as np

from lftorch.atomic import InputGuard, check_target, check_writable
from lftorch.imagefile import (PIXEL_FORMATS, channel_names, check_lossless, file_extension, image_format,
                               output_format, read_pixels, write_pixels)


def read_image(path: str) -> np.ndarray:
    """(C, H, W) float32, integer files scaled to [0, 1]; lftorch's reader, so that a PFM comes top row first and
    a fourth channel is kept as stored (OpenImageIO's defaults flip the one and premultiply the other)."""
    try:
        pixels = read_pixels(path)
    except OSError as exc:
        sys.exit(str(exc))
    return np.ascontiguousarray(pixels.transpose(2, 0, 1), dtype=np.float32)


def check_output(args: argparse.Namespace) -> str:
    """Before any work: the output is not the input or the model, can be written, keeps the values; returns its
    pixel format (``--format``, else the input's precision where the file type holds it). Exits with the reason."""
    try:
        InputGuard([("the input", args.input), ("the model", args.model)]).claim("the output", args.output)
        file_extension(os.path.splitext(args.output)[1])
        check_lossless(args.output)
        check_target(args.output)
        check_writable(os.path.dirname(args.output) or ".")
        return args.format or output_format(args.output, like=image_format(args.input))
    except (OSError, ValueError) as exc:
        sys.exit(str(exc))


def write_image(args: argparse.Namespace, image: np.ndarray, fmt: str) -> None:
    """(C, H, W) float -> ``args.output`` in ``fmt``, with the input's channel names, verified and atomically."""
    try:
        write_pixels(args.output, image.transpose(1, 2, 0), format=fmt, clip=args.clip,
                     channels=channel_names(args.input))
    except (OSError, ValueError) as exc:
        sys.exit(str(exc))


def arguments(doc: str) -> argparse.ArgumentParser:
    """The command line both inference examples take."""
    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model")
    parser.add_argument("input", help="integral image of the model's source frame")
    parser.add_argument("output", help="image to write (never the input or the model)")
    parser.add_argument("--format", choices=PIXEL_FORMATS, help="output pixel format (default: the input's)")
    parser.add_argument("--clip", action="store_true", help="clip values the output format cannot hold")
    parser.add_argument("--dz", type=float, help="Δz, finite (default: the model's dst.z - src.z)")
    return parser


def model_input(args: argparse.Namespace, metadata: dict[str, str]) -> dict[str, np.ndarray]:
    """The model's inputs for ``args`` — ``lf`` (1, C, H, W) and ``dz`` (1,) — after checking them against the
    frames in the model's ``metadata``; exits with the reason where they do not fit."""
    if "lftorch.src" not in metadata:
        sys.exit(f"{args.model}: no lftorch.src in the model's metadata: not exported by lftorch")
    src, dst = json.loads(metadata["lftorch.src"]), json.loads(metadata["lftorch.dst"])
    dz = dst["z"] - src["z"] if args.dz is None else args.dz
    if not math.isfinite(dz):
        sys.exit(f"--dz must be finite, got {dz} (the graph would return 0 for every ray)")
    if "lftorch.dz_range" in metadata:  # a graph that reads only the source rows of its Δz range
        lo, hi = json.loads(metadata["lftorch.dz_range"])
        if not lo <= dz <= hi:
            sys.exit(f"--dz {dz} is outside the model's dz_range [{lo:g}, {hi:g}]: it reads only the rows that range "
                     f"needs (its output would be NaN)")
    lf = read_image(args.input)
    expected = (src["hogels"][1] * src["directions"][1], src["hogels"][0] * src["directions"][0])
    if lf.shape[1:] != expected:
        sys.exit(f"{args.input}: image is {lf.shape[1]}×{lf.shape[2]}, the model's source frame needs "
                 f"{expected[0]}×{expected[1]}")
    dtype = np.float16 if metadata.get("lftorch.precision") == "float16" else np.float32
    return checked_feed({"lf": lf[None].astype(dtype), "dz": np.array([dz], dtype=np.float32)})


def checked_feed(feed: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``feed`` after checking that it has one Δz per light field (the graph checks it too, but OpenVINO run with
    one thread returns a stale or empty result from a failed check instead of an error)."""
    if feed["dz"].shape != feed["lf"].shape[:1]:
        sys.exit(f"dz has shape {feed['dz'].shape} for a batch of {feed['lf'].shape[0]} light fields (one Δz each)")
    return feed


def main() -> None:
    import onnxruntime as ort

    args = arguments(__doc__).parse_args()
    fmt = check_output(args)
    session = ort.InferenceSession(args.model, providers=["CPUExecutionProvider"])
    feed = model_input(args, session.get_modelmeta().custom_metadata_map)
    out = session.run(["out"], feed)[0][0]
    write_image(args, out, fmt)
    print(f"{args.input} -> {args.output}: {out.shape[2]}×{out.shape[1]}, Δz = {feed['dz'][0]:g}")


if __name__ == "__main__":
    main()

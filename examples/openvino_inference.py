#!/usr/bin/env python
"""Translate an integral image with an exported model in OpenVINO: openvino, numpy and OpenImageIO only —
no torch; the output goes through lftorch's guarded writer as in examples/onnx_inference.py (``pip install lftorch[openvino]``, or ``pip install openvino`` where lftorch is not installed).

    python export/export_onnx.py --src configs/demo-original.json --dst configs/demo-translated.json -o model.onnx
    python examples/openvino_inference.py model.onnx demo-out/original.png translated.exr [--dz 1.0] [--device CPU]

The model is compiled for float32 inference, as lftorch.export.compile_openvino does: OpenVINO's CPU plugin
otherwise runs some ops (MatMul among them) in bf16 where the CPU has it. lftorch's graphs have none of
those and agree with torch under OpenVINO's defaults too, but float32 is what their checks assume. The frames come from the model's metadata, as in examples/onnx_inference.py.
"""

import openvino as ov

from onnx_inference import arguments, check_output, model_input, write_image

# lftorch.export.OPENVINO_CONFIG, repeated so that this script needs no lftorch
FLOAT32 = {"INFERENCE_PRECISION_HINT": "f32", "EXECUTION_MODE_HINT": "ACCURACY"}


def main() -> None:
    parser = arguments(__doc__)
    parser.add_argument("--device", default="CPU", help="OpenVINO device (default: %(default)s)")
    args = parser.parse_args()
    fmt = check_output(args)
    core = ov.Core()
    model = core.read_model(args.model)
    # OpenVINO keeps an ONNX model's metadata_props under rt_info["framework"]
    framework = model.get_rt_info()["framework"] if model.has_rt_info(["framework"]) else {}
    feed = model_input(args, {key: value.astype(str) for key, value in framework.items()})
    out = core.compile_model(model, args.device, FLOAT32)(feed)["out"][0]
    write_image(args, out, fmt)
    print(f"{args.input} -> {args.output}: {out.shape[2]}×{out.shape[1]}, Δz = {feed['dz'][0]:g}, "
          f"OpenVINO on {args.device}")


if __name__ == "__main__":
    main()

#!/usr/bin/env python
"""Agreement with torch and time of the exported graph in every installed runtime, side by side, in one run.

    python export/measure_runtimes.py [--modes nearest,bilinear,bicubic] [--rounds 5] [--no-reference]

Workloads: the demo frames (configs/demo-*.json, which are Table 5.1 at half scale: 3000² -> 750², batch 1)
and the benchmark's training batch (8 × 576², the same frame in and out, Δz from -0.3 to 0.3; see
lftorch.bench.workloads), on random input in [0, 1] (the hardest case for agreement: neighbouring samples
differ by up to 1). Columns: torch (FrameTranslation) ms; per runtime the max |runtime - torch| and ms
(minimum of interleaved rounds, so that the ratios hold on a shared machine); OpenVINO is compiled through
lftorch.export.compile_openvino (float32) and, for comparison, with its defaults; the ONNX reference
evaluator runs once on one channel of the demo frames (it is pure Python: minutes per call).
"""

import argparse
import os
import sys
import tempfile
import time

import numpy as np
import torch

from lftorch import Frame, FrameTranslation
from lftorch.demo import seed_frames
from lftorch.export import available_runtimes, export_onnx, runtime_session, time_side_by_side
from lftorch.translation import MODES


def workloads() -> dict:
    src, dst = seed_frames(0.5)
    training = Frame(hogels=64, directions=9, fov_deg=30, size=4.0, z=0.0, name="training")
    return {"demo frames (Table 5.1 at 0.5)": (src, dst, torch.tensor([1.0])),
            "training batch 8×576²": (training, training, torch.linspace(-0.3, 0.3, 8))}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--modes", default=",".join(MODES))
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--no-reference", action="store_true", help="skip the (slow) ONNX reference evaluator")
    args = parser.parse_args(argv)
    installed = available_runtimes()
    threads = torch.get_num_threads()
    print(f"runtimes installed: {', '.join(installed)}; {threads} threads; random input; "
          f"times: minimum of {args.rounds} interleaved rounds\n")
    print("| workload | mode | torch ms | onnxruntime: max diff, ms (×torch) | OpenVINO f32: max diff, ms (×torch) "
          "| OpenVINO defaults: max diff | ONNX reference (1 channel): max diff, s |")
    print("|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for name, (src, dst, dz) in workloads().items():
            gen = torch.Generator().manual_seed(0)
            lf = torch.rand(len(dz), 3, *src.image_shape, generator=gen)
            for mode in args.modes.split(","):
                print(f"| {name} | {mode} | " + " | ".join(_row(tmp, src, dst, lf, dz, mode, installed, threads,
                                                              args.rounds, name.startswith("demo")
                                                              and not args.no_reference)) + " |", flush=True)
    return 0


def _row(tmp, src, dst, lf, dz, mode, installed, threads, rounds, reference) -> list[str]:
    paths = {c: os.path.join(tmp, f"{mode}-{c}.onnx") for c in (3, 1)}
    export_onnx(src, dst.replace(z=src.z + float(dz[0])), paths[3], mode=mode)
    feed = {"lf": lf.numpy(), "dz": dz.float().numpy()}
    op = FrameTranslation(src, dst, mode=mode)
    want = op(lf, dz=dz.double()).numpy()
    runs = {"torch": lambda: op(lf, dz=dz)}
    sessions = {r: runtime_session(paths[3], r, threads=threads) for r in ("onnxruntime", "openvino") if r in installed}
    runs.update({r: (lambda run: lambda: run(feed))(run) for r, run in sessions.items()})
    times = time_side_by_side(runs, rounds)
    cells = [f"{times['torch']:.1f}"]
    for r in ("onnxruntime", "openvino"):
        if r in sessions:
            diff = float(np.abs(sessions[r](feed)[0] - want).max())
            cells.append(f"{diff:.2g}, {times[r]:.1f} ({times[r] / times['torch']:.2f}×)")
        else:
            cells.append("not installed")
    if "openvino" in installed:
        import openvino as ov

        defaults = ov.Core().compile_model(paths[3], "CPU")  # no configuration: bf16 where the CPU has it
        cells.append(f"{float(np.abs(defaults(feed)['out'] - want).max()):.2g}")
    else:
        cells.append("not installed")
    if reference and "reference" in installed:
        export_onnx(src, dst.replace(z=src.z + float(dz[0])), paths[1], mode=mode, channels=1)
        one = {"lf": feed["lf"][:1, :1], "dz": feed["dz"][:1]}
        run = runtime_session(paths[1], "reference")
        start = time.perf_counter()
        got = run(one)[0]
        cells.append(f"{float(np.abs(got - want[:1, :1]).max()):.2g}, {time.perf_counter() - start:.0f}")
    else:
        cells.append("not run")
    return cells


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python
"""Agreement with torch and time of the exported graphs in every installed runtime, side by side, in one run.

    python export/measure_runtimes.py [--modes nearest,bilinear,bicubic] [--rounds 5] [--threads N]
                                      [--reference none|fast|all] [--workloads demo,training]

Workloads: the demo frames (configs/demo-*.json, which are Table 5.1 at half scale: 3000² -> 750², batch 1,
Δz 1) and the benchmark's training batch (8 × 576², the same frame in and out, Δz from -0.3 to 0.3; see
lftorch.bench.workloads), on random input in [0, 1] (the hardest case for agreement: neighbouring samples
differ by up to 1). One row per mode and formulation (lftorch.export_graph; the default one marked *).
Columns: torch (FrameTranslation) ms; per runtime the max |runtime - torch| over the output and ms (minimum of
interleaved rounds, so that the ratios hold on a shared machine); OpenVINO compiled through
lftorch.export.compile_openvino (float32) and, for comparison, with its defaults (bf16 where the CPU has it).
The ONNX reference evaluator runs once per graph after all timings, timed alone: ``fast`` (default) on the
gather graphs only (the whole input, seconds); ``all`` also on the demo frames' bilinear GridSample graph, on
the first channel (its GridSample is per-pixel Python: ~30 min); the bicubic GridSample graph (over an hour
there) and GridSample on the training batch are never run there.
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
from lftorch.export import DEFAULT_FORMULATION, available_runtimes, export_onnx, runtime_session, time_side_by_side
from lftorch.export_graph import FORMULATIONS
from lftorch.translation import MODES

COLUMNS = ["workload", "mode", "formulation", "torch ms", "onnxruntime: max diff, ms (×torch)",
           "OpenVINO f32: max diff, ms (×torch)", "OpenVINO defaults: max diff",
           "ONNX reference: max diff, s"]


def workloads() -> dict:
    src, dst = seed_frames(0.5)
    training = Frame(hogels=64, directions=9, fov_deg=30, size=4.0, z=0.0, name="training")
    return {"demo": ("demo frames (Table 5.1 at 0.5)", src, dst, torch.tensor([1.0])),
            "training": ("training batch 8×576²", training, training, torch.linspace(-0.3, 0.3, 8))}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--modes", default=",".join(MODES))
    parser.add_argument("--workloads", default="demo,training")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--threads", type=int, default=torch.get_num_threads(),
                        help="threads of torch and of each runtime (default: torch's, %(default)s)")
    parser.add_argument("--reference", choices=("none", "fast", "all"), default="fast")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    installed = available_runtimes()
    print(f"runtimes installed: {', '.join(installed)}; {args.threads} threads; random input; "
          f"times: minimum of {args.rounds} interleaved rounds; * = export_onnx's default formulation\n")
    rows, references = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for key in args.workloads.split(","):
            name, src, dst, dz = workloads()[key]
            lf = torch.rand(len(dz), 3, *src.image_shape, generator=torch.Generator().manual_seed(0))
            for mode in args.modes.split(","):
                for formulation in ("gather",) if mode == "nearest" else FORMULATIONS:
                    star = "*" if DEFAULT_FORMULATION[mode] == formulation else ""
                    case = (os.path.join(tmp, key), src, dst, lf, dz, mode, formulation)
                    rows.append([name, mode, formulation + star,
                                 *_timed_cells(*case, installed, args.threads, args.rounds)])
                    print(" | ".join(rows[-1]), file=sys.stderr, flush=True)  # progress
                    wanted = args.reference == "all" or (args.reference == "fast" and formulation == "gather")
                    if "reference" not in installed:
                        rows[-1].append("not installed")
                    elif wanted and (formulation == "gather" or (key == "demo" and mode == "bilinear")):
                        references.append((rows[-1], case))
                    else:
                        rows[-1].append("not run")
        # The reference evaluator after every timing, so that its long runs leave the timed rounds alone.
        for row, case in references:
            row.append(_reference_cell(*case))
            print(" | ".join(row), file=sys.stderr, flush=True)
    print("| " + " | ".join(COLUMNS) + " |")
    print("|" + "---|" * len(COLUMNS))
    for row in rows:
        print("| " + " | ".join(row) + " |")
    return 0


def _export(tmp, src, dst, dz, mode, formulation, channels=3) -> str:
    """The graph of ``mode``/``formulation`` (traced at the first sample's Δz) in the workload's folder ``tmp``; its
    path."""
    os.makedirs(tmp, exist_ok=True)
    path = os.path.join(tmp, f"{mode}-{formulation}-{channels}.onnx")
    if not os.path.exists(path):
        export_onnx(src, dst.replace(z=src.z + float(dz[0])), path, mode=mode, formulation=formulation,
                    channels=channels)
    return path


def _timed_cells(tmp, src, dst, lf, dz, mode, formulation, installed, threads, rounds) -> list[str]:
    """torch ms; onnxruntime's and OpenVINO's (compile_openvino) agreement and ms; OpenVINO defaults' agreement."""
    path = _export(tmp, src, dst, dz, mode, formulation)
    feed = {"lf": lf.numpy(), "dz": dz.float().numpy()}
    op = FrameTranslation(src, dst, mode=mode)
    want = op(lf, dz=dz.double()).numpy()
    runs = {"torch": lambda: op(lf, dz=dz)}
    sessions = {r: runtime_session(path, r, threads=threads) for r in ("onnxruntime", "openvino") if r in installed}
    runs.update({r: (lambda run: lambda: run(feed))(run) for r, run in sessions.items()})
    times = time_side_by_side(runs, rounds)
    timed = {r: f"{float(np.abs(run(feed)[0] - want).max()):.2g}, {times[r]:.1f} ({times[r] / times['torch']:.2f}×)"
             for r, run in sessions.items()}
    cells = [f"{times['torch']:.1f}", timed.get("onnxruntime", "not installed"), timed.get("openvino", "not installed")]
    if "openvino" in installed:
        import openvino as ov

        defaults = ov.Core().compile_model(path, "CPU")  # no configuration: bf16 where the CPU has it
        cells.append(f"{float(np.abs(defaults(feed)['out'] - want).max()):.2g}")
    else:
        cells.append("not installed")
    return cells


def _reference_cell(tmp, src, dst, lf, dz, mode, formulation) -> str:
    """The reference evaluator's agreement and seconds: on the whole input, or (GridSample graphs, per-pixel Python
    there) on the first channel of the first sample."""
    if formulation == "grid_sample":
        lf, dz = lf[:1, :1], dz[:1]
    run = runtime_session(_export(tmp, src, dst, dz, mode, formulation, channels=lf.shape[1]), "reference")
    want = FrameTranslation(src, dst, mode=mode)(lf, dz=dz.double()).numpy()
    start = time.perf_counter()
    got = run({"lf": lf.numpy(), "dz": dz.float().numpy()})[0]
    seconds = time.perf_counter() - start
    return f"{float(np.abs(got - want).max()):.2g}, {seconds:.1f}" + (" (1 channel)" if lf.shape[1] == 1 else "")


if __name__ == "__main__":
    sys.exit(main())

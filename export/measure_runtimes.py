#!/usr/bin/env python
"""Agreement with torch, time and load time of the exported graphs in every installed runtime, side by side.

    taskset -c 1 python export/measure_runtimes.py [--modes nearest,bilinear,bicubic] [--rounds 5]
        [--workloads demo,training] [--graphs default,window,float16,grid_sample] [--reference none|fast]

One thread everywhere: torch (FrameTranslation, its fused kernel), onnxruntime, OpenVINO (compile_openvino:
float32; with one thread and with its default threads), tract, onnxruntime-node and onnxruntime-web's wasm build
(examples/onnx_inference.mjs, where node and examples/node_modules are installed), the ONNX reference evaluator
(``fast``: gather graphs only, run once, after everything else).
Workloads: the demo frames (configs/demo-*.json, Table 5.1 at half scale: 3000² -> 750², batch 1, Δz 1) and the
benchmark's training batch (8 × 576², the same frame in and out, Δz from -0.3 to 0.3), random input in [0, 1].
Graphs: ``default`` (export_onnx's default formulation), ``window`` (bilinear with dz_range = the workload's Δz
± 0.5: GridSample over the rows that range needs), ``float16`` (precision="float16"), ``grid_sample`` (bilinear
and bicubic GridSample over every row, for comparison).
Times: the minimum of ``--rounds`` interleaved rounds of torch and the Python runtimes; node runs its rounds in
its own process (minimum too), with torch timed again beside it, so each ratio is to torch in the same minutes.
Load: seconds from the file to a session ready to run (tract and OpenVINO optimise or compile then).
The table goes to stdout (markdown), progress to stderr; say which CPU and what load when you quote it.
"""

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from lftorch import Frame, FrameTranslation
from lftorch.demo import seed_frames
from lftorch.export import available_runtimes, default_formulation, export_onnx, runtime_session, time_side_by_side
from lftorch.translation import MODES

ROOT = Path(__file__).resolve().parents[1]
COLUMNS = ["workload", "mode", "graph", "runtime", "max diff", "ms", "× torch", "load s"]
GRAPHS = ("default", "window", "float16", "grid_sample")


def workloads() -> dict:
    src, dst = seed_frames(0.5)
    training = Frame(hogels=64, directions=9, fov_deg=30, size=4.0, z=0.0, name="training")
    return {"demo": ("demo frames (Table 5.1 at 0.5)", src, dst, torch.tensor([1.0])),
            "training": ("training batch 8×576²", training, training, torch.linspace(-0.3, 0.3, 8))}


def _options(graph: str, mode: str, dz: torch.Tensor) -> dict | None:
    """export_onnx's options for ``graph`` of ``mode``, or None where that graph is not one of the mode's."""
    if graph == "default":
        return {}
    if graph == "window":
        return {"dz_range": (float(dz.min()) - 0.5, float(dz.max()) + 0.5)} if mode == "bilinear" else None
    if graph == "float16":
        return {"precision": "float16"}
    return {"formulation": "grid_sample"} if mode != "nearest" else None


def _node_cells(path, lf, dz, want, threads, rounds, backend) -> tuple[float, float, float]:
    """(max diff, ms, load s) of examples/onnx_inference.mjs on ``lf`` with ``backend``."""
    with tempfile.TemporaryDirectory() as tmp:
        lf.numpy().astype("<f4").tofile(os.path.join(tmp, "in.f32"))
        proc = subprocess.run(["node", str(ROOT / "examples" / "onnx_inference.mjs"), str(path),
                               os.path.join(tmp, "in.f32"), os.path.join(tmp, "out.f32"), "--dz", ",".join(
                                   f"{v:.9g}" for v in dz.tolist()), "--backend", backend, "--threads", str(threads),
                               "--time", str(rounds)], capture_output=True, text=True)
        if proc.returncode:
            raise RuntimeError(proc.stderr)
        summary = json.loads(proc.stdout.strip().splitlines()[-1])
        got = np.fromfile(os.path.join(tmp, "out.f32"), "<f4").reshape(want.shape)
    return float(np.abs(got - want).max()), summary["run_ms"], summary["load_ms"] / 1e3


def measure(key, mode, graph, path, src, dst, lf, dz, runtimes, js, threads, rounds) -> list[list[str]]:
    """The rows of one graph: torch, then each runtime."""
    half = "float16" in graph
    feed = {"lf": (lf.half() if half else lf).numpy(), "dz": dz.float().numpy()}
    op = FrameTranslation(src, dst, mode=mode)
    want = op(lf, dz=dz.double()).numpy()
    sessions, loads = {}, {}
    for runtime in runtimes:
        for thread_count in (threads, None) if runtime == "openvino" else (threads,):
            name = runtime if thread_count else f"{runtime} (default threads)"
            start = time.perf_counter()
            sessions[name] = runtime_session(path, runtime, threads=thread_count)
            loads[name] = time.perf_counter() - start
    runs = {"torch": lambda: op(lf, dz=dz)}
    runs.update({name: (lambda run: lambda: run(feed))(run) for name, run in sessions.items()})
    times = time_side_by_side(runs, rounds)
    cells = {name: (float(np.abs(run(feed)[0].astype(np.float32) - want).max()), times[name], loads[name])
             for name, run in sessions.items()}
    if js and not half:
        for backend in ("node", "web"):
            cells[f"onnxruntime-{backend}"] = _node_cells(path, lf, dz, want, threads, rounds, backend)
        times["torch"] = min(times["torch"], time_side_by_side({"torch": runs["torch"]}, rounds)["torch"])
    rows = [[key, mode, graph, "torch (fused kernel)", "0", f"{times['torch']:.1f}", "1.00", "-"]]
    for name, (diff, ms, load) in cells.items():
        rows.append([key, mode, graph, name, f"{diff:.2g}", f"{ms:.1f}", f"{ms / times['torch']:.2f}", f"{load:.2f}"])
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--modes", default=",".join(MODES))
    parser.add_argument("--workloads", default="demo,training")
    parser.add_argument("--graphs", default="default,window,float16")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1, help="threads of torch and of each runtime (default: 1)")
    parser.add_argument("--reference", choices=("none", "fast"), default="fast")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    installed = available_runtimes()
    runtimes = [r for r in ("onnxruntime", "openvino", "tract") if r in installed]
    js = shutil.which("node") is not None and (ROOT / "examples" / "node_modules" / "onnxruntime-node").is_dir()
    print(f"CPU: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.2f} at the start; runtimes: {', '.join(runtimes + (['node', 'web'] if js else []))}; "
          f"{args.threads} thread(s); minimum of {args.rounds} rounds\n")
    rows, references = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for key in args.workloads.split(","):
            _, src, dst, dz = workloads()[key]
            lf = torch.rand(len(dz), 3, *src.image_shape, generator=torch.Generator().manual_seed(0))
            for mode in args.modes.split(","):
                for graph in args.graphs.split(","):
                    options = _options(graph, mode, dz)
                    if options is None:
                        continue
                    path = os.path.join(tmp, f"{key}-{mode}-{graph}.onnx")
                    traced = dst.replace(z=src.z + float(dz[0]))
                    export_onnx(src, traced, path, mode=mode, **options)
                    formulation = default_formulation(src, traced, mode, dz_range=options.get("dz_range")) \
                        if "formulation" not in options and graph != "float16" else options.get("formulation", "gather")
                    label = f"{graph} ({formulation})"
                    measured = measure(key, mode, label, path, src, dst, lf, dz, runtimes, js, args.threads,
                                       args.rounds)
                    rows += measured
                    for row in measured:  # progress
                        print(" | ".join(row), file=sys.stderr, flush=True)
                    if args.reference == "fast" and formulation == "gather" and "reference" in installed:
                        references.append((key, mode, label, path, src, dst, lf, dz))
        for key, mode, label, path, src, dst, lf, dz in references:  # after every timing: long single runs
            start = time.perf_counter()
            run = runtime_session(path, "reference")
            load = time.perf_counter() - start
            start = time.perf_counter()
            got = run({"lf": (lf.half() if "float16" in label else lf).numpy(), "dz": dz.float().numpy()})[0]
            seconds = time.perf_counter() - start
            want = FrameTranslation(src, dst, mode=mode)(lf, dz=dz.double()).numpy()
            rows.append([key, mode, label, "ONNX reference", f"{np.abs(got.astype(np.float32) - want).max():.2g}",
                         f"{seconds * 1e3:.0f}", "(once)", f"{load:.2f}"])
    print("| " + " | ".join(COLUMNS) + " |")
    print("|" + "---|" * len(COLUMNS))
    for row in rows:
        print("| " + " | ".join(row) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Depth-guided against planar frames on an HCI benchmark scene (issue 24): the figures of the README's table.

The scene folder holds the benchmark's 9×9 views (``input_CamNNN.png``), its ``parameters.cfg`` and the centre
view's ground-truth disparity ``gt_disp_lowres.pfm`` (antinous by default, from the shared captures). The capture
(512×512 hogels × 9×9 cameras) is kept with n×n directions and brought back onto all 81 views; PSNR over all views
with a 32-pixel border (lftorch.roundtrip.round_trip_psnr). Planar: the plane the light-field planner finds for
that budget. Depth-guided: the frame left on the capture plane, the way back along the ground-truth disparity
(lftorch.depth_translate); then zero, constant and noisy disparity, and the time of the way back against the planar
one of the same frames (interleaved rounds, best of N, with the load average). ``--mode`` interpolates every
translation (planar and depth-guided, the plane planned in it too).

    python examples/depth_guided.py [SCENE] [--directions 2 3 5] [--rounds 3] [--mode bilinear|bicubic|nearest]
"""

import argparse
import os
import time

import torch

import lftorch
import lftorch.kernels.depth
from lftorch.depth_translation import MODES
from lftorch.data import captures_folder, read_hci, read_pfm
from lftorch.disparity import disparity
from lftorch.plan import frame_for_light_field, pixel_count, plane_at_disparity, reduced_frame
from lftorch.roundtrip import round_trip_psnr

BORDER = 32


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scene", nargs="?", default=str(captures_folder() / "hci" / "antinous"),
                        help="an HCI scene folder with gt_disp_lowres.pfm (default: the shared antinous)")
    parser.add_argument("--directions", type=int, nargs="+", default=[2, 3, 5])
    parser.add_argument("--rounds", type=int, default=3, help="interleaved timing rounds (best of)")
    parser.add_argument("--mode", choices=MODES, default="bilinear", help="interpolation (default: %(default)s)")
    args = parser.parse_args()
    lf, frame = read_hci(args.scene)
    gt = read_pfm(os.path.join(args.scene, "gt_disp_lowres.pfm"))
    mode = args.mode
    print(f"{args.scene}: {frame.describe()}; {mode}; {torch.get_num_threads()} threads")
    print("| directions | pixels per channel | saved | planar, planned plane (disparity) | depth-guided, capture plane "
          "| gain |")
    print("|---|---|---|---|---|---|")
    planned_for = {}
    for n in args.directions:
        planned = planned_for[n] = frame_for_light_field(lf, frame, directions=n, border=BORDER, mode=mode)
        planar = round_trip_psnr(lf, frame, planned, border=BORDER, mode=mode)
        kept = reduced_frame(frame, frame.z, n)
        guided = round_trip_psnr(lf, frame, kept, border=BORDER, mode=mode, disparity=gt)
        value = float(disparity(frame, planned.z))
        print(f"| {n}×{n} | {pixel_count(kept):,} | {pixel_count(frame) / pixel_count(kept):.0f}× | "
              f"{planar:.2f} dB ({value:+.2f}) | {guided:.2f} dB | {guided - planar:+.2f} dB |", flush=True)
    kept = reduced_frame(frame, frame.z, 3)
    print("\n3×3 kept at the capture plane, the way back with other disparity maps:")
    cases = {"zero (planar at the capture plane: "
             f"{round_trip_psnr(lf, frame, kept, border=BORDER, mode=mode):.2f} dB)": torch.zeros_like(gt)}
    planned = planned_for.get(3) or frame_for_light_field(lf, frame, directions=3, border=BORDER, mode=mode)
    value = float(disparity(frame, planned.z))
    plane = reduced_frame(frame, float(plane_at_disparity(frame, value)), 3)
    cases[f"constant {value:+.2f}, the planned plane's (planar on that plane: "
          f"{round_trip_psnr(lf, frame, plane, border=BORDER, mode=mode):.2f} dB)"] = torch.full_like(gt, value)
    for sigma in (0.05, 0.1):
        noise = torch.randn(gt.shape, generator=torch.Generator().manual_seed(24))
        cases[f"ground truth + Gaussian noise σ = {sigma}"] = gt + sigma * noise
    for label, map_ in cases.items():
        print(f"  {label}: {round_trip_psnr(lf, frame, kept, border=BORDER, mode=mode, disparity=map_):.2f} dB",
              flush=True)
    small = lftorch.translate(lf, frame, kept, mode=mode)
    best = {"planar": float("inf"), "depth": float("inf")}
    for _ in range(args.rounds):  # interleaved: both see the same load
        for name, call in (("planar", lambda: lftorch.translate(small, kept, frame, mode=mode)),
                           ("depth", lambda: lftorch.depth_translate(small, kept, frame, gt, frame, mode=mode))):
            start = time.perf_counter()
            call()
            best[name] = min(best[name], time.perf_counter() - start)
    path = "C++ kernel" if lftorch.kernels.depth.available() else "torch"
    print(f"\nway back 3×3 -> 9×9: planar translate (fused kernel) {best['planar'] * 1e3:.0f} ms, depth_translate "
          f"({path}) {best['depth'] * 1e3:.0f} ms, {best['depth'] / best['planar']:.1f}×; best of {args.rounds} "
          f"interleaved rounds, load average {', '.join(f'{v:.1f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()

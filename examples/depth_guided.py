"""Depth-guided against planar frames on HCI antinous (issue 24): the figures of the README's table.

The capture (512×512 hogels × 9×9 cameras) is kept with n×n directions and brought back onto all 81 views; PSNR
over all views with a 32-pixel border (lftorch.roundtrip.round_trip_psnr). Planar: the plane the light-field
planner finds for that budget. Depth-guided: the frame left on the capture plane, the way back along HCI's
ground-truth disparity (lftorch.depth_translate); then zero, constant and noisy disparity, and the time of the way
back against the planar one of the same frames (interleaved rounds, best of N).

    python examples/depth_guided.py [--directions 2 3 5] [--rounds 3]
"""

import argparse
import time

import torch

import lftorch
from lftorch.data import read_hci, read_pfm
from lftorch.plan import frame_for_light_field, pixel_count, plane_at_disparity, reduced_frame
from lftorch.roundtrip import round_trip_psnr

SCENE = "../shared/data/hci/antinous"
BORDER = 32


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--directions", type=int, nargs="+", default=[2, 3, 5])
    parser.add_argument("--rounds", type=int, default=3, help="interleaved timing rounds (best of)")
    args = parser.parse_args()
    lf, frame = read_hci(SCENE)
    gt = read_pfm(f"{SCENE}/gt_disp_lowres.pfm")
    print(f"{frame.describe()}; {torch.get_num_threads()} threads")
    print("| directions | pixels per channel | saved | planar, planned plane (disparity) | depth-guided, capture plane "
          "| gain |")
    print("|---|---|---|---|---|---|")
    for n in args.directions:
        planned = frame_for_light_field(lf, frame, directions=n, border=BORDER)
        planar = round_trip_psnr(lf, frame, planned, border=BORDER)
        kept = reduced_frame(frame, frame.z, n)
        guided = round_trip_psnr(lf, frame, kept, border=BORDER, disparity=gt)
        value = float(lftorch.augment.disparity(frame, planned.z))
        print(f"| {n}×{n} | {pixel_count(kept):,} | {pixel_count(frame) / pixel_count(kept):.0f}× | "
              f"{planar:.2f} dB ({value:+.2f}) | {guided:.2f} dB | {guided - planar:+.2f} dB |", flush=True)
    kept = reduced_frame(frame, frame.z, 3)
    print("\n3×3 kept at the capture plane, the way back with other disparity maps:")
    cases = {"zero (planar at the capture plane: "
             f"{round_trip_psnr(lf, frame, kept, border=BORDER):.2f} dB)": torch.zeros_like(gt)}
    plane = reduced_frame(frame, float(plane_at_disparity(frame, 1.5)), 3)
    cases[f"constant +1.5 (planar on that plane: {round_trip_psnr(lf, frame, plane, border=BORDER):.2f} dB)"] = \
        torch.full_like(gt, 1.5)
    for sigma in (0.05, 0.1):
        noise = torch.randn(gt.shape, generator=torch.Generator().manual_seed(24))
        cases[f"ground truth + Gaussian noise σ = {sigma}"] = gt + sigma * noise
    for label, disparity in cases.items():
        print(f"  {label}: {round_trip_psnr(lf, frame, kept, border=BORDER, disparity=disparity):.2f} dB", flush=True)
    small = lftorch.translate(lf, frame, kept)
    best = {"planar": float("inf"), "depth": float("inf")}
    for _ in range(args.rounds):  # interleaved: both see the same load
        for name, call in (("planar", lambda: lftorch.translate(small, kept, frame)),
                           ("depth", lambda: lftorch.depth_translate(small, kept, frame, gt, frame))):
            start = time.perf_counter()
            call()
            best[name] = min(best[name], time.perf_counter() - start)
    print(f"\nway back 3×3 -> 9×9: planar translate (fused kernel) {best['planar'] * 1e3:.0f} ms, depth_translate "
          f"(torch: grid_sample + gather) {best['depth'] * 1e3:.0f} ms, {best['depth'] / best['planar']:.1f}×; "
          f"best of {args.rounds} interleaved rounds")


if __name__ == "__main__":
    main()

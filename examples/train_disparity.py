#!/usr/bin/env python
"""Train a small disparity network on a real capture with every light-field augmentation on, labels following.

Data: the HCI scene "antinous" (9×9 cameras, 512×512 pixels, ground-truth disparity), read by
:class:`lftorch.data.HCIDataset`. Each training sample goes through :class:`lftorch.augment.LightFieldAugmentation`:
EPINET's scale step (a random window of k·32 × k·32 hogels, every k-th kept, k ∈ {1, 2, 3}, disparity / k),
mirror flips, transpose, quarter turns (composed into one gather for the batch) and a random frame translation
that keeps the cameras (each camera's image shifted and zoomed, disparity corrected for each depth: the exact
label geometry; ``lftorch.augment.RandomRefocus`` is the faster pure shift). The network (a plane sweep over candidate disparities and a small CNN
on its cost volume) predicts the centre view's disparity from the grey views; the loss is the masked L1 error.

Before training it checks the labels: for ``--check`` augmented samples, every view warped onto the centre view
by the augmented disparity must match it better than with that disparity off by 0.5 either way (the
photo-consistency ratio, right labels / the better of labels ± 0.5, below 1 for every sample). It reports the
masked L1 on a fixed set of augmented samples before and after training, and scores the network on the whole,
un-augmented scene with the HCI metrics (BadPix(0.07), MSE×100, 15-pixel border) — the training scene itself, as
no other scene with ground truth is shipped, so this shows the pipeline runs end to end, not generalisation.

    python examples/train_disparity.py [--steps 30] [--batch 4] [--check 100] [--no-score] [--data $LFTORCH_DATA]
"""

import argparse
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from lftorch.augment import (LightFieldAugmentation, RandomFrameTranslation, RandomLightFieldHorizontalFlip,
                             RandomLightFieldRot90, RandomLightFieldScale, RandomLightFieldTranspose,
                             RandomLightFieldVerticalFlip, translated_disparity)
from lftorch.data import HCIDataset, captures_folder
from lftorch.layout import to_views
from lftorch.metrics import bad_pixels, disparity_mse_x100, photo_consistency

PATCH = 32  # hogels per side of a training sample
REFOCUS = 1.0  # largest disparity change of the translation, hogels per view at full resolution
BORDER = 6  # hogels of a patch the loss leaves out


def augmentation(frame, patch: int = PATCH) -> LightFieldAugmentation:
    """Scale + crop, flips, transpose, quarter turns, then a translation keeping the cameras."""
    scale = RandomLightFieldScale(frame, hogels=(patch, patch), factors=(1, 2, 3))
    small = scale.output_frame
    per_unit = float(translated_disparity(frame, torch.zeros(()), frame.moved(1.0, keep="convergence")))
    reach = REFOCUS / abs(per_unit)  # Δz (mm for HCI) moving the focus plane's disparity by REFOCUS
    return LightFieldAugmentation(
        scale, RandomLightFieldHorizontalFlip(small), RandomLightFieldVerticalFlip(small),
        RandomLightFieldTranspose(small), RandomLightFieldRot90(small),
        RandomFrameTranslation(small, dz=(-reach, reach), p=1.0, keep="convergence"))


def grey_views(lf: torch.Tensor, frame) -> torch.Tensor:
    """Integral images ``(B, 3, H, W)`` -> grey views ``(B, Ay, Ax, Ny, Nx)``."""
    return to_views(lf, frame).mean(1)


class SweepNet(nn.Module):
    """A plane sweep and a small CNN: for each candidate disparity the views are warped onto the centre view
    (a view ``j`` steps from the centre read ``d·j`` hogels away) and their variance is the matching cost; three
    3×3 convolutions refine the cost volume and a soft argmin over the candidates gives the disparity."""

    def __init__(self, candidates: torch.Tensor, width: int = 32):
        super().__init__()
        self.register_buffer("candidates", candidates.float())
        k = len(candidates)
        self.refine = nn.Sequential(nn.Conv2d(k, width, 3, padding=1), nn.ReLU(),
                                    nn.Conv2d(width, width, 3, padding=1), nn.ReLU(),
                                    nn.Conv2d(width, k, 3, padding=1))
        nn.init.zeros_(self.refine[-1].weight)  # start from the plain sweep's soft argmin
        nn.init.zeros_(self.refine[-1].bias)
        self.sharpness = nn.Parameter(torch.tensor(20.0))

    def cost(self, views: torch.Tensor) -> torch.Tensor:
        """Views ``(B, Ay, Ax, Ny, Nx)`` -> cost ``(B, K, Ny, Nx)``: the variance over views per candidate."""
        b, ay, ax, ny, nx = views.shape
        jy = torch.arange(ay, dtype=views.dtype).view(ay, 1, 1, 1) - (ay - 1) / 2
        jx = torch.arange(ax, dtype=views.dtype).view(1, ax, 1, 1) - (ax - 1) / 2
        hy = torch.arange(ny, dtype=views.dtype).view(ny, 1)
        hx = torch.arange(nx, dtype=views.dtype)
        flat = views.reshape(b * ay * ax, 1, ny, nx)
        costs = []
        for d in self.candidates:
            gx = ((hx + d * jx + 0.5) * (2 / nx) - 1).expand(ay, ax, ny, nx)
            gy = ((hy + d * jy + 0.5) * (2 / ny) - 1).expand(ay, ax, ny, nx)
            grid = torch.stack([gx, gy], -1).reshape(1, ay * ax, ny, nx, 2).expand(b, -1, -1, -1, -1)
            warped = F.grid_sample(flat, grid.reshape(-1, ny, nx, 2), padding_mode="border", align_corners=False)
            costs.append(warped.reshape(b, ay * ax, ny, nx).var(1))
        return torch.stack(costs, 1)

    def forward(self, views: torch.Tensor) -> torch.Tensor:
        cost = self.cost(views)
        cost = cost / cost.mean(1, keepdim=True).clamp(min=1e-8)  # per hogel, relative to its mean: contrast-free
        weights = torch.softmax(-self.sharpness * (cost + self.refine(cost)), dim=1)
        return (weights * self.candidates.view(1, -1, 1, 1)).sum(1, keepdim=True)


def masked_l1(prediction: torch.Tensor, batch: dict, border: int = BORDER) -> torch.Tensor:
    """Mean absolute disparity error where the augmented labels are valid, ``border`` hogels in from the edges
    (there the outer views of a patch look outside it, so no network can know the disparity)."""
    inner = (..., slice(border, -border or None), slice(border, -border or None))
    weight = batch["mask"][inner]
    return ((prediction[inner] - batch["disparity"][inner]).abs() * weight).sum() / weight.sum().clamp(min=1)


def batch_of(aug: LightFieldAugmentation, item: dict, size: int) -> dict:
    """``size`` augmented samples of one scene (the scene is expanded, not copied)."""
    expand = lambda t: t[None].expand(size, *t.shape)  # noqa: E731
    return aug(expand(item["lf"]), disparity=expand(item["disparity"]), mask=expand(item["mask"]))


def check_labels(aug: LightFieldAugmentation, item: dict, count: int, batch: int = 10) -> torch.Tensor:
    """Photo-consistency ratio of ``count`` augmented samples: the error with the augmented labels over the error
    with the labels off by 0.5 (the better of +0.5 and -0.5), scored on the hogels all three can warp. One sample
    at a time: each has its own frame (a scale factor changes its pitch)."""
    ratios = []
    for first in range(0, count, batch):
        out = batch_of(aug, item, min(batch, count - first))
        for b, frame in enumerate(out["frame"]):
            labels = out["disparity"][b:b + 1]
            maps = torch.cat([labels, labels + 0.5, labels - 0.5], 1)
            right, above, below = photo_consistency(out["lf"][b:b + 1], maps, frame, mask=out["mask"][b:b + 1],
                                                    valid=out["valid"][b:b + 1])[0]
            ratios.append(float(right / min(above, below)))
    return torch.tensor(ratios)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--batch", type=int, default=4, help="augmented samples per step")
    parser.add_argument("--check", type=int, default=100, help="augmented samples whose labels are checked")
    parser.add_argument("--data", default=str(captures_folder()),
                        help="folder holding hci/ (default: $LFTORCH_DATA or ../shared/data)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--score", action=argparse.BooleanOptionalAction, default=True,
                        help="score the trained network on the whole scene (HCI metrics; about 15 s)")
    args = parser.parse_args()
    torch.manual_seed(args.seed)
    start = time.perf_counter()

    item = HCIDataset(Path(args.data) / "hci" / "antinous")[0]
    frame = item["frame"]
    aug = augmentation(frame)

    ratios = check_labels(aug, item, args.check)
    print(f"photo-consistency ratio (augmented labels / labels off by 0.5) over {len(ratios)} augmented samples: "
          f"mean {float(ratios.mean()):.3f}, worst {float(ratios.max()):.3f}, best {float(ratios.min()):.3f} "
          f"({int((ratios < 1).sum())}/{len(ratios)} below 1)")

    net = SweepNet(torch.linspace(-4.5, 4.5, 19))
    optimiser = torch.optim.Adam([{"params": net.refine.parameters(), "lr": 3e-4},
                                  {"params": [net.sharpness], "lr": 0.3}])
    held_out = batch_of(aug, item, 16)  # a fixed set of augmented samples, to see the loss without batch noise

    def held_out_loss() -> float:
        with torch.no_grad():
            return masked_l1(net(grey_views(held_out["lf"], held_out["frame"][0])), held_out)

    before = held_out_loss()
    losses = []
    for step in range(args.steps):
        out = batch_of(aug, item, args.batch)
        prediction = net(grey_views(out["lf"], out["frame"][0]))
        loss = masked_l1(prediction, out)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        losses.append(loss.item())
        if step % 10 == 0 or step == args.steps - 1:
            print(f"step {step:4d}  masked L1 {loss.item():.4f}")
    window = max(1, min(10, len(losses) // 4))
    first, last = sum(losses[:window]) / window, sum(losses[-window:]) / window
    labels = item["disparity"][item["mask"] > 0]
    print(f"\nmasked L1, mean of the first {window} steps: {first:.4f}; of the last {window}: {last:.4f}; on 16 fixed "
          f"augmented samples: {before:.4f} before training, {held_out_loss():.4f} after (labels lie "
          f"{float((labels - labels.median()).abs().mean()):.4f} from their median on average)")

    if args.score:
        with torch.no_grad():
            prediction = net(grey_views(item["lf"][None], frame))  # the whole 512×512 scene at once
        gt = item["disparity"][None]
        print(f"on the whole training scene: BadPix(0.07) {float(bad_pixels(prediction, gt)):.1f}%, "
              f"MSE×100 {float(disparity_mse_x100(prediction, gt)):.2f}")
    print(f"took {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()

#!/usr/bin/env python
"""A short, real training loop with the frame-translation augmentation on.

Task: from a light field, estimate how far its frame was moved off the original plane, as the disparity
shift (hogels per view) that :func:`lftorch.augment.disparity_shift` gives for the applied Δz — the label
correction a depth network would make. Data: the HCI scene "antinous" (views averaged 8×8 to 64×64 hogels,
a convergent frame in mm) and rendered analytic scenes (a parallel frame), each batch mixing both; every
sample gets a random mirror flip and its own random Δz. A small CNN over the 81 views (grayscale, stacked
as channels) learns it; the loss falls from the label variance towards 0.

    python examples/train_augment.py [--steps 300] [--data $LFTORCH_DATA]
"""

import argparse
import time
from pathlib import Path

import kornia.augmentation as K
import torch
import torch.nn.functional as F
from torch import nn

from lftorch import Frame
from lftorch.augment import RandomFrameTranslation, RandomLightFieldHorizontalFlip, disparity_shift
from lftorch.data import captures_folder, read_hci
from lftorch.layout import to_integral, to_views
from lftorch.scene import Rectangle, Scene, random_texture, render

MAX_SHIFT = 0.6  # hogels per view, the range of the labels


def hci_light_field(folder: Path, factor: int = 8):
    """HCI views averaged ``factor``×``factor``: the same frame with ``factor`` times fewer, wider hogels."""
    lf, frame = read_hci(folder)
    views = to_views(lf, frame).mean(0, keepdim=True)  # grayscale (1, Ay, Ax, Ny, Nx)
    ay, ax, ny, nx = views.shape[1:]
    pooled = F.avg_pool2d(views.reshape(1, ay * ax, ny, nx), factor).reshape(1, ay, ax, ny // factor, nx // factor)
    return to_integral(pooled), frame.replace(hogels=(nx // factor, ny // factor))


def rendered_light_fields(frame: Frame, count: int, seed: int = 0):
    """``count`` random scenes of textured cards, rendered on ``frame`` (grayscale)."""
    gen = torch.Generator().manual_seed(seed)
    out = []
    for k in range(count):
        cards = []
        for c in range(4):
            z, cx, cy = (torch.rand(3, generator=gen) * torch.tensor([1.5, 2.0, 2.0]) - torch.tensor([0.5, 1.0, 1.0])).tolist()
            w, h = (0.5 + torch.rand(2, generator=gen)).tolist()
            cards.append(Rectangle(z, (cx, cy), (w, h), random_texture(100 * seed + 10 * k + c, 4.0, channels=1)))
        wall = Rectangle(1.5, (0.0, 0.0), (float("inf"),) * 2, random_texture(100 * seed + k, 3.0, channels=1))
        out.append(render(Scene(tuple(cards) + (wall,), background=(0.0,)), frame))
    return torch.stack(out)


class ShiftNet(nn.Module):
    """Views as channels -> a few strided convolutions -> global average -> the (x, y) disparity shift."""

    def __init__(self, views: int, width: int = 32):
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(views, width, 3, padding=1), nn.ReLU(),
            nn.Conv2d(width, width, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(width, width, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(width, 2, 1))

    def forward(self, lf_views):
        return self.body(lf_views).mean(dim=(2, 3))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--batch", type=int, default=8, help="light fields per batch (half HCI, half rendered)")
    parser.add_argument("--data", default=str(captures_folder()),
                        help="folder holding hci/ (default: $LFTORCH_DATA or ../shared/data)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.manual_seed(args.seed)

    hci, hci_frame = hci_light_field(Path(args.data) / "hci" / "antinous")
    synth_frame = Frame(hogels=hci_frame.hogels, directions=hci_frame.directions, fov_deg=20, size=3.0, z=0.5)
    synth = rendered_light_fields(synth_frame, 16, seed=args.seed)

    def pipeline(frame):
        # Δz range giving label shifts within ±MAX_SHIFT for points at the frame's own depth
        reach = MAX_SHIFT / float(disparity_shift(frame, 1.0, z_point=frame.z)[0].abs())
        return K.AugmentationSequential(RandomLightFieldHorizontalFlip(frame, p=0.5),
                                        RandomFrameTranslation(frame, dz=(-reach, reach), p=1.0))

    augment = {"hci": pipeline(hci_frame), "synth": pipeline(synth_frame)}
    frames = {"hci": hci_frame, "synth": synth_frame}
    net = ShiftNet(views=hci_frame.directions[0] * hci_frame.directions[1])
    optimiser = torch.optim.Adam(net.parameters(), lr=2e-3)
    half = args.batch // 2
    losses, aug_ms = [], []
    start = time.perf_counter()
    for step in range(args.steps):
        inputs, labels = [], []
        for name, pool in (("hci", hci.expand(half, -1, -1, -1)), ("synth", synth[torch.randint(len(synth), (half,))])):
            t0 = time.perf_counter()
            moved = augment[name](pool)
            aug_ms.append((time.perf_counter() - t0) * 1e3)
            dz = augment[name][-1]._params["dz"]  # the Δz each sample got
            frame = frames[name]
            labels.append(disparity_shift(frame, dz, z_point=frame.z).float())
            views = to_views(moved, frame)  # (B, 1, Ay, Ax, Ny, Nx)
            inputs.append(views.reshape(views.shape[0], -1, *views.shape[-2:]))
        prediction = net(torch.cat(inputs))
        loss = F.mse_loss(prediction, torch.cat(labels))
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        losses.append(loss.item())
        if step % 50 == 0 or step == args.steps - 1:
            print(f"step {step:4d}  loss {loss.item():.5f}")
    first, last = sum(losses[:20]) / 20, sum(losses[-20:]) / 20
    label_var = MAX_SHIFT**2 / 3  # variance of a uniform label in ±MAX_SHIFT
    print(f"\nloss, mean of the first 20 steps: {first:.5f}; of the last 20: {last:.5f} "
          f"({first / last:.1f}× lower; predicting 0 would give {label_var:.5f})")
    print(f"augmentation: {sum(aug_ms) / len(aug_ms):.1f} ms per half-batch of {half} light fields of "
          f"{tuple(hci.shape[-2:])} px; training took {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()

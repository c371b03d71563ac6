#!/usr/bin/env python
"""Load the HCI scene and the Lytro capture, translate them, and save a few views side by side.

    python examples/real_captures.py [--data DIR] [--out examples-out]

The captures are read from --data, by default $LFTORCH_DATA or ../shared/data (see the README, "Real captures").

HCI "antinous": the frame sits on the focus plane (7 m); it is refocused onto the depths of disparities
+1.5 and -1.5 px, keeping the centre camera's framing. Lytro: its frame comes from the calibration beside the
views (CalInfo.json); it is refocused onto the depths of disparities +0.5 and +0.2, each view still looking through
its own point, the field of view kept. Each output row: top-left view, centre view, bottom-right view.
"""

import argparse
from pathlib import Path

import torch

from lftorch import io, translate
from lftorch.data import captures_folder, hci_disparity_to_depth, read_hci, read_hci_parameters, read_views
from lftorch.layout import to_views
from lftorch.plan import plane_at_disparity


def strip(lf, frame):
    """Corner, centre and opposite-corner views side by side: (C, Ny, 3·Nx)."""
    views = to_views(lf, frame)
    ay, ax = frame.directions[1] - 1, frame.directions[0] - 1
    return torch.cat([views[:, 0, 0], views[:, ay // 2, ax // 2], views[:, ay, ax]], dim=2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", default=str(captures_folder()),
                        help="folder holding hci/ and lytro/ (default: $LFTORCH_DATA or ../shared/data)")
    parser.add_argument("--out", default="examples-out", help="where to write the PNGs")
    args = parser.parse_args()
    data, out = Path(args.data), Path(args.out)

    hci_dir = data / "hci" / "antinous"
    lf, frame = read_hci(hci_dir)
    params = read_hci_parameters(hci_dir / "parameters.cfg")
    rows = [strip(lf, frame)]
    for disparity in (1.5, -1.5):
        depth = float(hci_disparity_to_depth(torch.tensor(disparity), params))
        dst = frame.replace(z=depth, size=tuple(s * depth / frame.z for s in frame.size))
        rows.append(strip(translate(lf, frame, dst), dst))
    io.write_image(out / "hci_antinous.png", torch.cat(rows, dim=1))
    print(f"wrote {out / 'hci_antinous.png'}: rows = focus plane {frame.z / 1000:g} m, disparity +1.5, -1.5")

    lf, frame = read_views(data / "lytro" / "IMG_0001")  # its frame from the CalInfo.json beside the views
    rows = [strip(lf, frame)]
    zc = frame.convergence_z[0]  # where each view's rays meet
    for disparity in (0.5, 0.2):  # this camera's depths lie at disparities above -0.5 (infinity)
        depth = float(plane_at_disparity(frame, disparity))
        moved = frame.moved(depth - frame.z, keep="convergence")  # each view still looks through its own point
        # the same field of view at that depth (it grows with the distance from zc), upright: past zc the rays
        # have crossed, so the hogel order is reversed
        dst = moved.replace(size=tuple(s * abs((depth - zc) / (frame.z - zc)) for s in moved.size),
                            flip_hogels=tuple(not f for f in moved.flip_hogels))
        rows.append(strip(translate(lf, frame, dst), dst))
    io.write_image(out / "lytro_IMG_0001.png", torch.cat(rows, dim=1))
    print(f"wrote {out / 'lytro_IMG_0001.png'}: rows = as captured, refocused to disparity +0.5 and +0.2 "
          f"(z = {float(plane_at_disparity(frame, 0.5)):.3g} m, {float(plane_at_disparity(frame, 0.2)):.3g} m)")


if __name__ == "__main__":
    main()

"""Side-by-side views of the demo: translated light field, its ground truth, and their difference.

Run ``lftorch demo`` first (it writes ``demo-out/``), then::

    python examples/demo_views.py demo-out docs/demo-views.png
"""

import argparse

import torch
import torch.nn.functional as F

from lftorch import io
from lftorch.layout import to_views
from lftorch.metrics import difference_image


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("demo_dir", help="folder written by `lftorch demo`")
    parser.add_argument("output", help="PNG to write")
    parser.add_argument("--zoom", type=int, default=3, help="nearest-neighbour magnification")
    args = parser.parse_args()

    inputs = [f"{args.demo_dir}/{name}.{ext}" for name in ("translated", "ground_truth") for ext in ("png", "json")]
    io.InputGuard([("an input", path) for path in inputs]).claim("the output", args.output)  # before any work
    translated, frame = io.read_light_field(f"{args.demo_dir}/translated.png")
    truth, _ = io.read_light_field(f"{args.demo_dir}/ground_truth.png")
    ay, ax = frame.directions[1] // 2, frame.directions[0] // 2
    corner = (0, 0)
    tiles = []
    for row in (corner, (ay, ax)):  # a corner view and the centre view
        view = to_views(translated, frame)[:, row[0], row[1]]
        ref = to_views(truth, frame)[:, row[0], row[1]]
        tiles.append(torch.cat([view, ref, difference_image(view, ref, gain=10)], dim=2))
    picture = torch.cat(tiles, dim=1)
    picture = F.interpolate(picture[None], scale_factor=args.zoom, mode="nearest")[0]
    io.write_image(args.output, picture)
    print(f"wrote {args.output}: rows = corner view, centre view; columns = translated, ground truth, |diff|×10")


if __name__ == "__main__":
    main()

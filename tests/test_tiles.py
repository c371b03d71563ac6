"""Test-time tiling against BasicLFSR's LFdivide / LFintegrate (utils/utils.py), re-typed here in numpy from its
published code: ImageExtend's mirrored 3×3 canvas, padding (m, m + stride - 1) with m = (patch - stride) // 2,
unfold, and the central stride × stride block of each tile kept."""

import numpy as np
import pytest
import torch

from lftorch import Frame
from lftorch.layout import to_mosaic
from lftorch.tiles import divide, integrate, tile_counts


def _lfdivide(mosaic: np.ndarray, ang: tuple[int, int], patch: int, stride: int) -> np.ndarray:
    """BasicLFSR's LFdivide of one (Ay·h, Ax·w) mosaic -> (numU, numV, Ay·patch, Ax·patch)."""
    ay, ax = ang
    h0, w0 = mosaic.shape[0] // ay, mosaic.shape[1] // ax
    views = mosaic.reshape(ay, h0, ax, w0).transpose(0, 2, 1, 3)
    bdr = (patch - stride) // 2
    num_u, num_v = (h0 + bdr * 2 - 1) // stride, (w0 + bdr * 2 - 1) // stride
    ext = np.block([[views[..., ::-1, ::-1], views[..., ::-1, :], views[..., ::-1, ::-1]],
                    [views[..., :, ::-1], views, views[..., :, ::-1]],
                    [views[..., ::-1, ::-1], views[..., ::-1, :], views[..., ::-1, ::-1]]])
    pad = ext[..., h0 - bdr:2 * h0 + bdr + stride - 1, w0 - bdr:2 * w0 + bdr + stride - 1]
    out = np.zeros((num_u, num_v, ay * patch, ax * patch), mosaic.dtype)
    for u in range(num_u):
        for v in range(num_v):
            tile = pad[..., u * stride:u * stride + patch, v * stride:v * stride + patch]  # (ay, ax, p, p)
            out[u, v] = tile.transpose(0, 2, 1, 3).reshape(ay * patch, ax * patch)
    return out


@pytest.mark.parametrize("hogels, patch, stride", [((37, 29), 12, 8), ((32, 32), 32, 16), ((20, 17), 9, 5)])
def test_divide_is_lfdivide_and_integrate_inverts_it(hogels, patch, stride):
    frame = Frame(hogels=hogels, directions=(3, 2), fov_deg=20, size=2.0)
    lf = torch.rand(2, 3, *frame.image_shape, dtype=torch.float64)
    tiles = divide(lf, frame, patch=patch, stride=stride)
    assert tiles.shape == (2, *tile_counts(frame, stride), 3, patch * 2, patch * 3)
    tile_frame = frame.replace(hogels=(patch, patch))
    for b in range(2):
        for c in range(3):
            want = _lfdivide(to_mosaic(lf[b, c:c + 1], frame, order="direction")[0].numpy(), (2, 3), patch, stride)
            assert want.shape[:2] == tiles.shape[1:3]
            got = [[to_mosaic(tiles[b, u, v, c:c + 1], tile_frame, order="direction")[0].numpy()
                    for v in range(tiles.shape[2])] for u in range(tiles.shape[1])]
            assert np.array_equal(np.array(got), want)
    assert torch.equal(integrate(tiles, frame, patch=patch, stride=stride), lf)
    blended = integrate(tiles, frame, patch=patch, stride=stride, blend="linear")
    assert torch.allclose(blended, lf, atol=1e-12)
    assert torch.equal(integrate(divide(lf[0], frame, patch=patch, stride=stride), frame, patch=patch, stride=stride),
                       lf[0])


def test_super_resolution_tiles_integrate_at_the_scale_and_blend_averages_overlaps():
    low = Frame(hogels=(20, 14), directions=3, fov_deg=20, size=2.0)
    high = low.replace(hogels=(40, 28))
    truth = torch.rand(1, 1, *high.image_shape, dtype=torch.float64)
    tiles = divide(truth, high, patch=16, stride=8)
    assert tile_counts(low, 4) == tiles.shape[1:3]  # the input's tiling at patch 8, stride 4 has as many tiles
    # what a network adds of its own to each tile: a constant per tile
    offsets = torch.arange(tiles.shape[1] * tiles.shape[2], dtype=torch.float64).view(1, *tiles.shape[1:3], 1, 1, 1)
    offsets = offsets.expand(tiles.shape)
    cropped = integrate(offsets, high, patch=16, stride=8)
    blended = integrate(offsets, high, patch=16, stride=8, blend="linear")
    assert set(cropped.unique().tolist()) <= set(offsets.flatten().tolist())  # each hogel from one tile
    # a weighted mean: between the tiles' offsets, and not just one tile's where tiles overlap
    assert float(blended.min()) >= 0 and float(blended.max()) <= float(offsets.max())
    assert len(set(blended.flatten().tolist())) > tiles.shape[1] * tiles.shape[2]


def test_tiling_errors_name_the_argument():
    frame = Frame(hogels=(10, 10), directions=3, fov_deg=20, size=1.0)
    lf = torch.rand(1, 30, 30)
    with pytest.raises(ValueError, match="even overlap"):
        divide(lf, frame, patch=7, stride=4)
    with pytest.raises(ValueError, match="stride ≤ patch"):
        divide(lf, frame, patch=4, stride=6)
    with pytest.raises(ValueError, match="patch must be a positive integer"):
        divide(lf, frame, patch=0, stride=4)
    with pytest.raises(ValueError, match="to_views: expected"):
        divide(torch.rand(1, 30, 31), frame, patch=6, stride=4)
    tiles = divide(lf, frame, patch=6, stride=4)
    with pytest.raises(ValueError, match=r"integrate: expected tiles \(B, 3, 3, C, 18, 18\)"):
        integrate(tiles[:2], frame, patch=6, stride=4)
    with pytest.raises(ValueError, match="blend must be one of"):
        integrate(tiles, frame, patch=6, stride=4, blend="max")

"""translate's tie rule, empty batches, rays without data, and the limits checked before any work (issue #10)."""

import math
import warnings

import numpy as np
import pytest
import torch
from scipy import ndimage

from lftorch import Frame, translate
from lftorch.translation import MODES, NoSourceRayWarning

# One row of hogels with one direction each along x (pitch 1): hogel index = position.
ROW = Frame(hogels=(10, 1), directions=(1, 1), fov_deg=40, size=(10, 1))


def _nearest_reference(lf: np.ndarray, positions: list[np.ndarray]) -> np.ndarray:
    """scipy's order-0 sampling of ``lf`` at ``positions`` (one array per axis), edges clamped."""
    return ndimage.map_coordinates(lf, positions, order=0, mode="nearest")


def test_half_hogel_shift_rounds_half_up_like_scipy():
    lf = torch.arange(10.0).view(1, 1, 1, 10)
    out = translate(lf, ROW, ROW.replace(center=(0.5, 0.0)), mode="nearest")[0, 0, 0]
    positions = np.arange(10) + 0.5  # destination hogel k sits on source position k + 0.5: every one a tie
    built = np.clip(np.floor(positions + 0.5), 0, 9)
    assert out.tolist() == built.tolist() == _nearest_reference(lf[0, 0, 0].numpy(), [positions]).tolist()
    assert out.tolist() == [1, 2, 3, 4, 5, 6, 7, 8, 9, 9]


def test_direction_decimation_rounds_half_up_like_scipy():
    src = Frame(hogels=1, directions=(12, 1), fov_deg=(40, 20), size=1)
    lf = torch.arange(12.0).view(1, 1, 1, 12)
    out = translate(lf, src, src.replace(directions=(6, 1)), mode="nearest")[0, 0, 0]
    positions = 2 * np.arange(6) + 0.5  # destination direction j' covers source directions 2j', 2j'+1
    assert out.tolist() == np.floor(positions + 0.5).tolist() == [1, 3, 5, 7, 9, 11]
    assert out.tolist() == _nearest_reference(lf[0, 0, 0].numpy(), [positions]).tolist()


def test_4d_ties_on_both_axes_match_scipy_on_the_4d_array():
    """Half-hogel shift along x, 12->6 directions along y, in one call: scipy order 0 on (Ny, Ay, Nx, Ax)."""
    src = Frame(hogels=(8, 3), directions=(2, 12), fov_deg=(30, 50), size=(8.0, 3.0))
    dst = src.replace(center=(-0.5, 0.0), directions=(2, 6))
    lf = torch.rand(1, 1, *src.image_shape, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    out = translate(lf, src, dst, mode="nearest")[0, 0].numpy()
    (nx, ny), (ax, ay) = src.hogels, src.directions
    grid4 = lf[0, 0].numpy().reshape(ny, ay, nx, ax)
    iy, jy, ix, jx = np.meshgrid(np.arange(3), 2 * np.arange(6) + 0.5, np.arange(8) - 0.5, np.arange(2),
                                 indexing="ij")  # (My, Ky, Mx, Kx); ix = -0.5 is the band's edge
    ref = _nearest_reference(grid4, [iy, jy, ix, jx]).reshape(dst.image_shape[0], dst.image_shape[1])
    np.testing.assert_array_equal(out, ref)


def test_bicubic_keeps_rays_without_data_zero_next_to_inf():
    src = Frame(hogels=(6, 4), directions=(3, 3), fov_deg=40, size=(6.0, 4.0))
    dst = src.replace(center=(2.3, 0.0))  # the right part of the destination sees nothing
    lf = torch.rand(1, 1, *src.image_shape, generator=torch.Generator().manual_seed(1))
    lf[..., -1] = math.inf  # the source's right edge, which the cubic taps of rays without data read
    out, mask = translate(lf, src, dst, mode="bicubic", return_mask=True)
    assert 0 < mask.mean() < 1
    assert bool((out[mask == 0] == 0).all())  # no NaN (inf · 0), no inf
    assert bool(torch.isfinite(out[..., :3]).all())  # destination hogel 0: its cubic taps (hogels 1-4) are finite


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("antialias", [1, 2])
@pytest.mark.parametrize("batch,channels", [(0, 3), (2, 0), (0, 0)])
def test_empty_batch_or_channels_give_empty_outputs(mode, antialias, batch, channels):
    dst = ROW.replace(z=0.5, hogels=(7, 1))
    out, mask = translate(torch.rand(batch, channels, *ROW.image_shape), ROW, dst, mode=mode,
                          antialias=antialias, return_mask=True)
    assert out.shape == (batch, channels, *dst.image_shape) and mask.shape == (batch, 1, *dst.image_shape)
    if batch:  # the mask is the geometry's, whatever the channel count
        full = translate(torch.rand(batch, 1, *ROW.image_shape), ROW, dst, mode=mode, antialias=antialias,
                         return_mask=True)[1]
        assert torch.equal(mask, full)


def test_destination_seeing_no_source_ray_warns():
    lf = torch.rand(2, 1, *ROW.image_shape)
    with pytest.warns(NoSourceRayWarning, match=r"sees no ray"):
        out = translate(lf, ROW, ROW.replace(center=(50.0, 0.0)))
    assert not out.any()
    with warnings.catch_warnings():
        warnings.simplefilter("error", NoSourceRayWarning)
        translate(lf, ROW, ROW.replace(center=(3.0, 0.0)))  # partly outside: data, no warning
    fan = ROW.replace(directions=(2, 1))  # slopes ±0.18: Δz = 100 carries every ray 18 units sideways
    with pytest.warns(NoSourceRayWarning, match=r"\[100\.0\]"):  # only the blind sample is named
        translate(torch.rand(2, 1, *fan.image_shape), fan, fan, dz=torch.tensor([0.0, 100.0]))


def test_a_frame_put_on_its_own_convergence_plane_is_refused():
    src = Frame(hogels=4, directions=3, fov_deg=30, size=2, convergence=2.0)
    with pytest.raises(ValueError, match="convergence plane z = 2"):
        translate(torch.rand(1, 1, *src.image_shape), src, src, dz=2.0)


def test_impossible_sizes_fail_at_once_with_the_figure():
    huge = ROW.replace(hogels=(10**7, 10**7))
    with pytest.raises(MemoryError, match=r"about [\d.e+]+ GiB .* available"):
        translate(torch.rand(1, 3, *ROW.image_shape), ROW, huge)
    dst = ROW.replace(hogels=(100, 100))  # 1 × 3 × 100 × 100 floats: tens of kB
    with pytest.raises(MemoryError, match=r"more than the 9.31e-07 GiB memory_limit") as refused:
        translate(torch.rand(1, 3, *ROW.image_shape), ROW, dst, memory_limit=1000)
    assert str(refused.value).startswith(f"translate onto {dst.describe()} would allocate")  # named when raised
    assert translate(torch.rand(1, 3, *ROW.image_shape), ROW, dst, memory_limit=10**7).shape == (1, 3, 100, 100)
    with pytest.raises(MemoryError, match="with antialias=16"):  # the grid_sample path pools a 16²-times finer output
        translate(torch.rand(1, 3, *ROW.image_shape), ROW, ROW.replace(hogels=(400, 400)), antialias=16,
                  kernel="grid_sample")
    # the fused kernel folds the sub-rays into its taps: the same call needs no finer output
    assert translate(torch.rand(1, 3, *ROW.image_shape), ROW, ROW.replace(hogels=(400, 400)), antialias=16,
                     memory_limit=2**27).shape == (1, 3, 400, 400)


@pytest.mark.parametrize("bad", [0, 17, 1000, 2.0, True, -1])
def test_antialias_out_of_bounds_is_refused(bad):
    with pytest.raises(ValueError, match=r"antialias must be an integer >= 1 and at most 16"):
        translate(torch.rand(1, 1, *ROW.image_shape), ROW, ROW, antialias=bad)


@pytest.mark.parametrize("bad", [0, -5, "1GB", True])
def test_memory_limit_must_be_a_positive_number(bad):
    with pytest.raises(ValueError, match="memory_limit"):
        translate(torch.rand(1, 1, *ROW.image_shape), ROW, ROW, memory_limit=bad)

"""kornia augmentations: frame translation, light-field flips and transpose."""

import math

import kornia.augmentation as K
import pytest
import torch

from lftorch import Frame, translate
from lftorch.augment import (RandomFrameTranslation, RandomLightFieldHorizontalFlip, RandomLightFieldTranspose,
                             RandomLightFieldVerticalFlip, disparity, disparity_shift)
from lftorch.layout import to_integral, to_views
from lftorch.scene import Rectangle, Scene, Texture, random_texture, render

FRAME = Frame(hogels=(10, 8), directions=(5, 3), fov_deg=(40, 30), size=(2.0, 1.6))
SQUARE = Frame(hogels=8, directions=5, fov_deg=40, size=2.0, convergence=-5.0)


def _lf(frame=FRAME, batch=4, seed=0):
    return torch.rand(batch, 3, *frame.image_shape, generator=torch.Generator().manual_seed(seed))


def test_fixed_range_equals_translate():
    lf = _lf()
    aug = RandomFrameTranslation(FRAME, dz=(0.35, 0.35), p=1.0)
    out = aug(lf)
    torch.testing.assert_close(out, translate(lf, FRAME, FRAME.replace(z=0.35)), atol=0, rtol=0)
    assert torch.equal(aug._params["dz"], torch.full((4,), 0.35))


def test_p_zero_is_the_identity_and_p_selects_samples():
    lf = _lf(batch=16)
    assert torch.equal(RandomFrameTranslation(FRAME, dz=(0.2, 0.5), p=0.0)(lf), lf)
    torch.manual_seed(3)
    aug = RandomFrameTranslation(FRAME, dz=(0.2, 0.5), p=0.5)
    out = aug(lf)
    applied = aug._params["batch_prob"] > 0.5
    assert 0 < int(applied.sum()) < 16
    for b in range(16):
        if applied[b]:
            expected = translate(lf[b], FRAME, FRAME, dz=float(aug._params["dz"][b]))
            torch.testing.assert_close(out[b], expected, atol=1e-6, rtol=0)
        else:
            assert torch.equal(out[b], lf[b])


def test_same_on_batch_gives_one_dz_and_replay_reproduces():
    torch.manual_seed(0)
    aug = RandomFrameTranslation(FRAME, dz=(-1.0, 1.0), p=1.0, same_on_batch=True)
    lf = _lf()
    out = aug(lf)
    dz = aug._params["dz"]
    assert dz.shape == (4,) and bool((dz == dz[0]).all())
    assert torch.equal(aug(lf, params=aug._params), out)
    aug2 = RandomFrameTranslation(FRAME, dz=(-1.0, 1.0), p=1.0)
    aug2(lf)
    assert len(set(aug2._params["dz"].tolist())) == 4


def test_in_augmentation_sequential_with_masks_and_gradients():
    torch.manual_seed(1)
    lf = _lf().requires_grad_()
    user_mask = (torch.rand(4, 1, *FRAME.image_shape) > 0.5).float()
    aug = RandomFrameTranslation(FRAME, dz=(0.3, 0.8), p=1.0)
    seq = K.AugmentationSequential(aug, data_keys=["input", "mask", "mask"])
    out, moved_mask, valid = seq(lf, user_mask, torch.ones(4, 1, *FRAME.image_shape))
    dz = aug._params["dz"]
    expected_out, expected_valid = translate(lf, FRAME, FRAME, dz=dz, return_mask=True)
    torch.testing.assert_close(out, expected_out, atol=1e-6, rtol=0)
    assert torch.equal(valid, expected_valid) and 0.3 < float(valid.mean()) < 1.0
    assert torch.equal(moved_mask, translate(user_mask, FRAME, FRAME, dz=dz, mode="nearest"))
    assert set(moved_mask.unique().tolist()) <= {0.0, 1.0}
    out.sum().backward()
    assert lf.grad is not None and float(lf.grad.abs().sum()) > 0


def test_checks():
    with pytest.raises(ValueError, match="not an integral image of the frame"):
        RandomFrameTranslation(FRAME, p=1.0)(torch.rand(1, 3, 24, 49))
    with pytest.raises(ValueError, match="lo <= hi"):
        RandomFrameTranslation(FRAME, dz=(1.0, 0.0))
    with pytest.raises(ValueError, match="mode must be one of"):
        RandomFrameTranslation(FRAME, mode="area")
    with pytest.raises(ValueError, match="same along x and y"):
        RandomLightFieldTranspose(FRAME)


# --------------------------------------------------------------------------- disparity


def _image_hogel(frame: Frame, axis: int, x_point: float, z_point: float) -> list[float]:
    """Where a scene point appears in each direction, solved from the frame's rays (hogel index, float)."""
    m = frame.affine(axis).numpy()
    out = []
    for j in range(frame.directions[axis]):
        # x(i) + t(i, j)·(z_point - z) = x_point, both linear in i
        s = z_point - frame.z
        slope = m[0, 0] + m[1, 0] * s
        offset = m[0, 2] + (m[1, 1] * j + m[1, 2]) * s
        out.append((x_point - offset) / slope)
    return out


@pytest.mark.parametrize("frame", [FRAME, SQUARE])
@pytest.mark.parametrize("z_point", [0.7, -1.3])
def test_disparity_is_the_image_motion_between_directions(frame, z_point):
    for axis in (0, 1):
        where = _image_hogel(frame, axis, 0.1, z_point)
        steps = [b - a for a, b in zip(where, where[1:])]
        assert steps == pytest.approx([float(disparity(frame, z_point, axis))] * len(steps))


def test_disparity_shift():
    dz = torch.tensor([0.5, -0.2])
    shift = disparity_shift(FRAME, dz)
    assert shift.shape == (2, 2)
    for b in range(2):
        moved = FRAME.replace(z=float(dz[b]))
        for axis in (0, 1):
            for z_point in (0.3, 2.0):
                assert float(disparity(moved, z_point, axis) - disparity(FRAME, z_point, axis)) == pytest.approx(
                    float(shift[b, axis]))
    assert float(shift[0, 0]) == pytest.approx(0.5 * FRAME.angular_step[0] / FRAME.hogel_pitch[0])
    with pytest.raises(ValueError, match="pass z_point"):
        disparity_shift(SQUARE, dz)
    assert disparity_shift(SQUARE, dz, z_point=torch.tensor([1.0, 2.0])).shape == (2, 2)


# --------------------------------------------------------------------------- flips and transpose


def _mirror_x(scene: Scene) -> Scene:
    return Scene(tuple(Rectangle(r.z, (-r.center[0], r.center[1]), r.size, Texture(
        r.texture.base, tuple((-fu, fv) for fu, fv in r.texture.frequencies), r.texture.phases,
        r.texture.amplitudes)) for r in scene.rectangles), scene.background)


def _swap_xy(scene: Scene) -> Scene:
    return Scene(tuple(Rectangle(r.z, r.center[::-1], r.size[::-1], Texture(
        r.texture.base, tuple((fv, fu) for fu, fv in r.texture.frequencies), r.texture.phases,
        r.texture.amplitudes)) for r in scene.rectangles), scene.background)


SCENE = Scene((Rectangle(0.8, (0.3, -0.1), (0.9, 0.7), random_texture(1, 3.0)),
               Rectangle(2.0, (-0.2, 0.2), (3.0, 2.5), random_texture(2, 1.5))), background=(0.1, 0.2, 0.3))


def test_horizontal_flip_reverses_hogels_and_directions_and_mirrors_the_scene():
    lf = _lf()
    out = RandomLightFieldHorizontalFlip(FRAME, p=1.0)(lf)
    views = to_views(lf, FRAME)  # (B, C, Ay, Ax, Ny, Nx)
    assert torch.equal(out, to_integral(views.flip(3).flip(5)))
    flipped = RandomLightFieldHorizontalFlip(FRAME, p=1.0)(render(SCENE, FRAME)[None])[0]
    torch.testing.assert_close(flipped, render(_mirror_x(SCENE), FRAME), atol=1e-5, rtol=0)


def test_vertical_flip_reverses_hogels_and_directions():
    lf = _lf()
    out = RandomLightFieldVerticalFlip(FRAME, p=1.0)(lf)
    assert torch.equal(out, to_integral(to_views(lf, FRAME).flip(2).flip(4)))
    assert torch.equal(RandomLightFieldVerticalFlip(FRAME, p=0.0)(lf), lf)


def test_transpose_swaps_axes_and_the_scene():
    lf = _lf(SQUARE)
    aug = RandomLightFieldTranspose(SQUARE, p=1.0)
    out = aug(lf)
    assert torch.equal(out, to_integral(to_views(lf, SQUARE).permute(0, 1, 3, 2, 5, 4)))
    assert torch.equal(aug.inverse(out), lf)
    swapped = aug(render(SCENE, SQUARE)[None])[0]
    torch.testing.assert_close(swapped, render(_swap_xy(SCENE), SQUARE), atol=1e-5, rtol=0)


def test_flips_compose_with_translation_in_a_pipeline():
    torch.manual_seed(2)
    seq = K.AugmentationSequential(RandomLightFieldHorizontalFlip(FRAME, p=1.0),
                                   RandomFrameTranslation(FRAME, dz=(0.4, 0.4), p=1.0))
    lf = _lf()
    expected = translate(lf.flip(-1), FRAME, FRAME.replace(z=0.4))
    torch.testing.assert_close(seq(lf), expected, atol=1e-6, rtol=0)
    assert not math.isnan(float(seq(lf).sum()))

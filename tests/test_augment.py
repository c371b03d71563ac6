"""kornia augmentations: frame translation, light-field flips and transpose."""

import math

import kornia.augmentation as K
import numpy as np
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


# --------------------------------------------------------------------------- labels that follow the geometry

from pathlib import Path  # noqa: E402

from lftorch.augment import (LightFieldAugmentation, RandomLightFieldCrop, RandomLightFieldRot90,  # noqa: E402
                             RandomLightFieldScale, translated_disparity)
from lftorch.metrics import photo_consistency  # noqa: E402

PAR = Frame(hogels=12, directions=5, fov_deg=30, size=2.0)
CONV = Frame(hogels=12, directions=5, fov_deg=30, size=2.0, z=1.0, convergence=-4.0)
WALLED = Scene((Rectangle(0.6, (0.35, -0.2), (0.8, 0.9), random_texture(3, 2.0)),
                Rectangle(1.8, (-0.3, 0.25), (1.2, 1.0), random_texture(4, 1.5)),
                Rectangle(3.0, (0.0, 0.0), (math.inf, math.inf), random_texture(5, 1.0))))


def _labels(scene: Scene, frame: Frame):
    """Ray-traced centre-view disparity ``(1, Ny, Nx)`` and mask (1 where a rectangle is hit) of ``scene``."""
    rays = []
    for axis in (0, 1):
        (a, b, x0), (c, d, t0), _ = frame.affine(axis).tolist()
        i = torch.arange(frame.hogels[axis], dtype=torch.float64)
        jc = (frame.directions[axis] - 1) / 2
        rays.append((x0 + a * i + b * jc, t0 + c * i + d * jc))
    (x, tx), (y, ty) = rays
    disp = torch.zeros(frame.hogels[1], frame.hogels[0], dtype=torch.float64)
    hit = torch.zeros_like(disp, dtype=torch.bool)
    for r in sorted(scene.rectangles, key=lambda r: r.z):  # the nearest rectangle a ray meets wins
        s = r.z - frame.z
        inside = (((y + ty * s) - r.center[1]).abs() <= r.size[1] / 2)[:, None] & (
            ((x + tx * s) - r.center[0]).abs() <= r.size[0] / 2)[None, :]
        fresh = inside & ~hit
        disp[fresh] = float(disparity(frame, r.z, 0))
        hit |= inside
    return disp[None].float(), hit[None].float()


def _scene_batch(scene, frame, batch=1):
    lf = render(scene, frame)[None].expand(batch, -1, -1, -1).contiguous()
    disp, mask = _labels(scene, frame)
    return lf, disp[None].expand(batch, -1, -1, -1).contiguous(), mask[None].expand(batch, -1, -1, -1).contiguous()


def _mirror(scene: Scene, axis: int, about: float = 0.0) -> Scene:
    """The scene mirrored about the plane ``x = about`` (``axis`` 0) or ``y = about`` (``axis`` 1)."""
    def flip(pair, centre=False):
        out = list(pair)
        out[axis] = 2 * about - out[axis] if centre else -out[axis]
        return tuple(out)
    return Scene(tuple(Rectangle(r.z, flip(r.center, centre=True), r.size, Texture(
        r.texture.base, tuple(flip(f) for f in r.texture.frequencies), r.texture.phases, r.texture.amplitudes))
        for r in scene.rectangles), scene.background)


def _rotate(scene: Scene, about: float = 0.0) -> Scene:
    """The scene turned as ``torch.rot90`` turns an integral image of a frame centred on ``(c, about)``: swapped,
    then mirrored about ``y = about`` (the swapped frame's centre)."""
    return _mirror(_swap_xy(scene), 1, about)


def _assert_labels(out, scene, frame, b=0, agree=1.0):
    """``out``'s sample ``b`` is the light field and labels of ``scene`` on ``frame`` (``agree``: the fraction of
    labelled hogels that must match exactly; nearest re-sampling may pick the neighbour at an occlusion edge)."""
    disp, mask = _labels(scene, frame)
    torch.testing.assert_close(out["lf"][b], render(scene, frame), atol=2e-5, rtol=0)
    labelled = out["mask"][b] > 0
    assert bool((mask[labelled] > 0).all())
    same = (out["disparity"][b] - disp).abs() < 1e-5
    assert float(same[labelled].float().mean()) >= agree


@pytest.mark.parametrize("frame", [PAR, CONV])
def test_flips_transpose_and_rot90_move_labels_like_the_moved_scene(frame):
    lf, disp, mask = _scene_batch(WALLED, frame)
    cases = [(RandomLightFieldHorizontalFlip(frame, p=1.0), _mirror(WALLED, 0)),
             (RandomLightFieldVerticalFlip(frame, p=1.0), _mirror(WALLED, 1)),
             (RandomLightFieldTranspose(frame, p=1.0), _swap_xy(WALLED))]
    cases += [(RandomLightFieldRot90(frame, times=(k, k), p=1.0), scene) for k, scene in
              ((1, _rotate(WALLED)), (2, _rotate(_rotate(WALLED))), (3, _rotate(_rotate(_rotate(WALLED)))))]
    for op, moved_scene in cases:
        out = LightFieldAugmentation(op)(lf, disparity=disp, mask=mask)
        _assert_labels(out, moved_scene, frame)
        assert out["frame"] == [frame] and bool((out["mask"] == _labels(moved_scene, frame)[1]).all())


@pytest.mark.parametrize("frame, keep", [(PAR, "fov"), (CONV, "fov"), (CONV, "convergence")])
def test_translation_corrects_and_resamples_the_disparity(frame, keep):
    lf, disp, mask = _scene_batch(WALLED, frame, batch=3)
    dz = torch.tensor([0.3, -0.25, 0.0])
    op = RandomFrameTranslation(frame, p=1.0, keep=keep)
    aug = LightFieldAugmentation(op)
    out = aug(lf, disparity=disp, mask=mask, params=[{**op.forward_parameters(lf.shape), "dz": dz}])
    for b in range(3):
        moved = out["frame"][b]
        assert moved.z == pytest.approx(frame.z + float(dz[b]))
        expected = frame.replace(z=frame.z + float(dz[b])) if keep == "fov" else frame.moved(float(dz[b]), keep=keep)
        assert moved == (frame if dz[b] == 0 else expected)
        torch.testing.assert_close(out["lf"][b], translate(lf[b], frame, moved, dz=float(dz[b])), atol=1e-6, rtol=0)
        true_disp, true_mask = _labels(WALLED, moved)
        labelled = out["mask"][b] > 0
        assert float(labelled.float().mean()) > 0.9
        same = (out["disparity"][b] - true_disp).abs() < 1e-5
        assert float(same[labelled].float().mean()) >= (1.0 if frame is PAR else 0.95)
    assert torch.equal(out["disparity"][2], disp[2]) and torch.equal(out["lf"][2], lf[2])


def test_translated_disparity_is_the_disparity_of_the_same_depth():
    z_points = torch.tensor([-2.0, 0.5, 1.7, 40.0], dtype=torch.float64)
    for frame in (PAR, CONV, CONV.crop(hogels=(1, 9, 3, 12))):
        for dst in (frame.replace(z=frame.z + 0.4), frame.moved(-0.3, keep="convergence")):
            for axis in (0, 1):
                got = translated_disparity(frame, disparity(frame, z_points, axis), dst, axis)
                torch.testing.assert_close(got, disparity(dst, z_points, axis), atol=1e-12, rtol=1e-12)
    at_infinity = translated_disparity(CONV, disparity(CONV, torch.tensor(1e30), 0), CONV.replace(z=2.0))
    assert math.isfinite(float(at_infinity))


def test_crop_then_flip_and_rot90_give_each_sample_its_exact_frame():
    lf, disp, mask = _scene_batch(WALLED, CONV, batch=6)
    crop = RandomLightFieldCrop(CONV, hogels=(7, 7))
    torch.manual_seed(5)
    aug = LightFieldAugmentation(crop, RandomLightFieldHorizontalFlip(crop.output_frame, p=0.5),
                                 RandomLightFieldRot90(crop.output_frame, p=0.5))
    out = aug(lf, disparity=disp, mask=mask)
    crops, flips, turns = aug.params
    assert out["lf"].shape == (6, 3, 35, 35) and len({(int(x), int(y)) for x, y in zip(crops["x0"], crops["y0"])}) > 1
    assert 0 < int((flips["batch_prob"] > 0.5).sum()) < 6 and len(set(turns["k"].tolist())) > 1
    for b in range(6):
        x0, y0 = int(crops["x0"][b]), int(crops["y0"][b])
        scene, (cx, cy) = WALLED, CONV.crop(hogels=(x0, x0 + 7, y0, y0 + 7)).center
        if flips["batch_prob"][b] > 0.5:
            scene = _mirror(scene, 0, cx)
        for _ in range(int(turns["k"][b])):
            scene, (cx, cy) = _rotate(scene, cx), (cy, cx)
        assert out["frame"][b].center == pytest.approx((cx, cy))
        _assert_labels(out, scene, out["frame"][b], b)
    assert crop.output_frame.slope_center == (0.0, 0.0) and crop.output_frame.hogels == (7, 7)
    with pytest.raises(ValueError, match="oblique"):  # a kornia pipeline gets no frame back
        RandomLightFieldHorizontalFlip(CONV.crop(hogels=(0, 7, 0, 7)))


@pytest.mark.parametrize("method", ["area", "subsample"])
def test_scale_averages_or_subsamples_hogels_and_divides_the_disparity(method):
    frame = Frame(hogels=(12, 9), directions=(3, 2), fov_deg=20, size=(2.4, 1.8), z=0.5, convergence=-3.0)
    lf = torch.rand(6, 2, *frame.image_shape, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    wall = Scene((Rectangle(2.0, (0.0, 0.0), (math.inf, math.inf), random_texture(1, 1.0)),))
    disp, mask = _labels(wall, frame)
    torch.manual_seed(0)
    aug = LightFieldAugmentation(RandomLightFieldScale(frame, hogels=(4, 3), factors=(1, 2, 3), method=method))
    out = aug(lf, disparity=disp[None].expand(6, -1, -1, -1).double(), mask=mask[None].expand(6, -1, -1, -1))
    assert out["lf"].shape == (6, 2, 6, 12) and out["lf"].dtype == torch.float64
    assert set(aug.params[0]["factor"].tolist()) == {1, 2, 3}
    (ax, ay) = frame.directions
    for b in range(6):
        k, x0, y0 = (int(aug.params[0][key][b]) for key in ("factor", "x0", "y0"))
        expected = torch.zeros(2, 6, 12, dtype=torch.float64)  # the mean of k×k hogels, direction by direction
        taps = range(k) if method == "area" else range(1)  # or the first of them: EPINET's [::k]
        for hy in range(3):
            for hx in range(4):
                for v in taps:
                    for u in taps:
                        row, col = (y0 + hy * k + v) * ay, (x0 + hx * k + u) * ax
                        expected[:, hy * ay:(hy + 1) * ay, hx * ax:(hx + 1) * ax] += lf[b, :, row:row + ay,
                                                                                        col:col + ax] / len(taps)**2
        torch.testing.assert_close(out["lf"][b], expected, atol=1e-12, rtol=0)
        scaled = out["frame"][b]
        assert scaled.hogels == (4, 3) and scaled.hogel_pitch == pytest.approx((0.2 * k, 0.2 * k))
        # a wall's disparity on the scaled frame is the scaled labels, and its light field there matches
        assert torch.allclose(out["disparity"][b], disparity(scaled, 2.0, 0).expand(1, 3, 4), atol=1e-12)
        assert out["disparity"][b].dtype == torch.float64 and bool((out["mask"][b] == 1).all())
    with pytest.raises(ValueError, match="does not fit"):
        RandomLightFieldScale(frame, hogels=(5, 3), factors=(3,))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_skipped_samples_are_untouched_and_report_identity_params(dtype):
    lf, disp, mask = _scene_batch(WALLED, CONV, batch=12)
    lf, disp = lf.to(dtype), disp.to(dtype)
    torch.manual_seed(4)
    ops = (RandomLightFieldHorizontalFlip(CONV, p=0.5), RandomLightFieldRot90(CONV, p=0.5),
           RandomLightFieldTranspose(CONV, p=0.5), RandomFrameTranslation(CONV, dz=(0.1, 0.3), p=0.5))
    for op in ops:
        aug = LightFieldAugmentation(op)
        out = aug(lf, disparity=disp, mask=mask)
        applied = aug.params[0]["batch_prob"] > 0.5
        assert 0 < int(applied.sum()) < 12
        for b in range(12):
            unchanged = all(torch.equal(out[key][b], value[b]) for key, value in (("lf", lf), ("disparity", disp),
                                                                                  ("mask", mask)))
            assert unchanged != bool(applied[b])
            assert applied[b] or out["frame"][b] == CONV
        for key, identity in (("dz", 0.0), ("k", 0)):
            if key in aug.params[0]:
                assert bool((aug.params[0][key][~applied] == identity).all())
                assert bool((aug.params[0][key][applied] != identity).all())
        assert out["lf"].dtype == dtype and out["disparity"].dtype == dtype and out["mask"].dtype == mask.dtype
    # the kornia path reports the same identities: the README's label recipe then holds for every sample
    aug = RandomFrameTranslation(CONV, dz=(0.1, 0.3), p=0.5)
    aug(lf)
    assert bool((aug._params["dz"][aug._params["batch_prob"] <= 0.5] == 0).all())


def test_every_op_runs_in_kornia_sequential_and_replays():
    frame = PAR
    lf = _lf(frame, batch=4)
    ones = torch.ones(4, 1, *frame.image_shape)
    torch.manual_seed(2)
    crop = RandomLightFieldCrop(frame, hogels=(10, 10))
    seq = K.AugmentationSequential(RandomLightFieldHorizontalFlip(frame), RandomLightFieldVerticalFlip(frame),
                                   RandomLightFieldTranspose(frame), RandomLightFieldRot90(frame),
                                   RandomFrameTranslation(frame, dz=(-0.3, 0.3)), crop,
                                   RandomLightFieldScale(crop.output_frame, hogels=(5, 5), factors=(1, 2)),
                                   data_keys=["input", "mask"])
    out, valid = seq(lf, ones)
    assert out.shape == (4, 3, 25, 25) and valid.shape == (4, 1, 25, 25)
    again, valid_again = seq(lf, ones, params=seq._params)
    assert torch.equal(again, out) and torch.equal(valid_again, valid)
    # the same parameters through LightFieldAugmentation give the same light field
    labelled = LightFieldAugmentation(*seq.children())
    replay = labelled(lf, params=[p.data for p in seq._params])
    torch.testing.assert_close(replay["lf"], out, atol=1e-6, rtol=0)
    assert torch.equal(replay["valid"], valid)


from data_paths import HCI, REASON  # noqa: E402


@pytest.mark.skipif(not HCI.is_dir(), reason=REASON)
def test_augmented_hci_labels_stay_photo_consistent():
    from lftorch.data import read_hci, read_pfm

    lf, frame = read_hci(HCI)
    gt = read_pfm(HCI / "gt_disp_lowres.pfm")[None, None]
    scale = RandomLightFieldScale(frame, hogels=(64, 64), factors=(2, 3))
    small = scale.output_frame
    aug = LightFieldAugmentation(scale, RandomLightFieldHorizontalFlip(small), RandomLightFieldVerticalFlip(small),
                                 RandomLightFieldRot90(small), RandomLightFieldTranspose(small),
                                 RandomFrameTranslation(small, dz=(-400.0, 400.0), p=1.0, keep="convergence"))
    torch.manual_seed(0)
    out = aug(lf[None].expand(4, -1, -1, -1), disparity=gt.expand(4, -1, -1, -1))
    moved_by = aug.params[-1]["dz"]
    assert float(moved_by.abs().min()) > 20  # every sample's labels really moved
    assert not torch.allclose(out["disparity"].mean((1, 2, 3)), gt.mean() / aug.params[0]["factor"])
    for b, frame in enumerate(out["frame"]):  # each sample its own frame: the scale factor sets its pitch
        labels = out["disparity"][b:b + 1]
        maps = torch.cat([labels, labels + 0.5, labels - 0.5], 1)
        right, off, off_below = photo_consistency(out["lf"][b:b + 1], maps, frame, mask=out["mask"][b:b + 1],
                                                  valid=out["valid"][b:b + 1])[0]
        assert right < 0.8 * min(off, off_below), (b, right, off, off_below)


def test_a_basiclfsr_file_reads_through_lftoolbox_into_the_pipeline(tmp_path):
    import h5py

    from lftorch.lftoolbox import frame_to_lftoolbox, read_lftoolbox

    lf = render(WALLED, CONV)
    # BasicLFSR's .mat (MATLAB v7.3 = HDF5): LF(u, v, h, w, c), angular first, column-major on disk, no calibration
    views = to_views(lf, CONV)  # (C, Ay, Ax, Ny, Nx)
    with h5py.File(tmp_path / "scene.mat", "w") as fh:
        fh.create_dataset("LF", data=views.permute(1, 2, 3, 4, 0).double().numpy().T).attrs["MATLAB_class"] = "double"
    read, frame = read_lftoolbox(tmp_path / "scene.mat", h=frame_to_lftoolbox(CONV))
    assert frame.hogels == CONV.hogels and frame.directions == CONV.directions
    shear = torch.tensor([[1.0, CONV.z - frame.z, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    for axis in (0, 1):  # the same rays, parameterised on z = 0: x on CONV's plane is x + (CONV.z - 0)·t
        torch.testing.assert_close(shear @ frame.affine(axis), CONV.affine(axis), atol=1e-12, rtol=0)
    torch.testing.assert_close(read, lf, atol=1e-7, rtol=0)
    disp, mask = _labels(WALLED, frame)
    crop = RandomLightFieldCrop(frame, hogels=(8, 8))
    torch.manual_seed(1)
    aug = LightFieldAugmentation(crop, RandomLightFieldHorizontalFlip(crop.output_frame, p=1.0),
                                 RandomLightFieldRot90(crop.output_frame, times=(1, 1), p=1.0))
    out = aug(read[None].expand(2, -1, -1, -1), disparity=disp[None].expand(2, -1, -1, -1),
              mask=mask[None].expand(2, -1, -1, -1))
    for b in range(2):
        x0, y0 = int(aug.params[0]["x0"][b]), int(aug.params[0]["y0"][b])
        cx, cy = frame.crop(hogels=(x0, x0 + 8, y0, y0 + 8)).center
        _assert_labels(out, _rotate(_mirror(WALLED, 0, cx), cx), out["frame"][b], b)


@pytest.mark.slow
@pytest.mark.skipif(not HCI.is_dir(), reason=REASON)
def test_training_example_runs_and_its_labels_are_photo_consistent():
    import re
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    proc = subprocess.run([sys.executable, "examples/train_disparity.py", "--steps", "3", "--batch", "2", "--check", "2",
                           "--no-score"], cwd=root, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    ratio = re.search(r"over 2 augmented samples: mean ([\d.]+), worst ([\d.]+)", proc.stdout)
    assert ratio and float(ratio.group(2)) < 1.0, proc.stdout
    held_out = re.search(r"fixed augmented samples: ([\d.]+) before training, ([\d.]+) after", proc.stdout)
    assert held_out and all(math.isfinite(float(v)) for v in held_out.groups()), proc.stdout


def test_pipeline_checks_name_what_is_wrong():
    lf, disp, mask = _scene_batch(WALLED, CONV, batch=2)
    crop = RandomLightFieldCrop(CONV, hogels=(7, 7))
    with pytest.raises(ValueError, match=r"op 1 \(RandomLightFieldHorizontalFlip\) takes the frame .*12×12.* op 0 "
                                         r"returns the frame .*7×7"):
        LightFieldAugmentation(crop, RandomLightFieldHorizontalFlip(CONV))
    with pytest.raises(TypeError, match="neither a light-field augmentation"):
        LightFieldAugmentation(K.RandomHorizontalFlip())
    aug = LightFieldAugmentation(RandomLightFieldHorizontalFlip(CONV))
    with pytest.raises(ValueError, match=r"disparity must be \(B, 1, Ny, Nx\) = \(2, 1, 12, 12\).*\(2, 12, 12\)"):
        aug(lf, disparity=disp[:, 0])
    with pytest.raises(ValueError, match="not an integral image"):
        aug(lf[..., :-1])
    # a crop of a camera array moved keeping its fov sees its centre view from elsewhere: its labels cannot follow
    moving = LightFieldAugmentation(crop, RandomFrameTranslation(crop.output_frame, dz=(0.3, 0.3), p=1.0))
    with pytest.raises(ValueError, match="keep='convergence'"):
        moving(lf, disparity=disp)
    out = LightFieldAugmentation(crop, RandomFrameTranslation(crop.output_frame, dz=(0.3, 0.3), p=1.0,
                                                              keep="convergence"))(lf, disparity=disp)
    assert out["disparity"].shape == (2, 1, 7, 7)


# --------------------------------------------------------------------------- the batched pipeline (issue 19)

from lftorch.augment import (AngularStride, RandomAngularCrop, RandomGreyMix, RandomRefocus,  # noqa: E402
                             RandomLightFieldTranspose as _Transpose)
from lftorch.augment import functional as FN  # noqa: E402
from lftorch.augment import maps  # noqa: E402


def _random_map(batch, hogels=(12, 12), directions=(5, 5), seed=0, boxed=False, shifted=False):
    """A composed map: scale (subsample or area, k per sample) then mirrors, a transpose and quarter turns (and a
    bilinear refocus between the mirrors and the turns, ``shifted``)."""
    g = torch.Generator().manual_seed(seed)
    k = torch.randint(1, 4, (batch,), generator=g)
    size = (3, 3)
    x0 = (torch.rand(batch, generator=g) * (hogels[0] - k * size[0] + 1)).long()
    y0 = (torch.rand(batch, generator=g) * (hogels[1] - k * size[1] + 1)).long()
    index = maps.IndexMap.identity(batch, hogels, directions).then(
        FN.window_step(batch, hogels, directions, size, x0, y0, k, "area" if boxed else "subsample"))
    index = index.then(FN.d4_step(batch, size, directions, torch.rand(batch, generator=g) > 0.5,
                                  torch.rand(batch, 2, generator=g) > 0.5))
    if shifted:
        index = index.then(maps.Shift(size, directions, (torch.rand(batch, generator=g).double() * 2 - 1).numpy(),
                                      "bilinear"))
    return index.then(FN.rot90_step(batch, size, directions, torch.randint(0, 4, (batch,), generator=g))), k, x0, y0


@pytest.mark.parametrize("dtype, boxed, shifted", [
    (torch.uint8, False, False), (torch.float16, False, False), (torch.float32, False, False),
    (torch.float64, False, False), (torch.float32, True, False), (torch.float64, True, False),
    (torch.float32, False, True), (torch.float64, True, True)])
def test_gather_kernel_agrees_with_the_straightforward_path(dtype, boxed, shifted):
    """Copies of any element size, box filters and refocus taps of float32/float64 (others take the torch path by
    design), on samples the kernel makes row by row and on the transposed ones it makes column by column."""
    index = _random_map(5, boxed=boxed, shifted=shifted)[0]
    assert index.weighted == (boxed or shifted) and len({bool(s) for s in index.tables[0].axis}) == 2
    source = (torch.rand(1, 3, 60, 60) * 200).to(dtype).expand(5, -1, -1, -1)  # an expanded batch: stride 0
    fast = maps.gather(source, index)
    assert maps._library() is not None, "the C++ gather kernel was not built"
    slow = maps._gather_torch(source, *maps._offsets(source, index)[:1], source.stride(1),
                              *maps._offsets(source, index)[1:5], index.weighted)
    assert fast.dtype == dtype and fast.shape == (5, 3, 15, 15)
    tol = 1e-6 if index.weighted else 0
    torch.testing.assert_close(fast, slow, atol=tol * 200, rtol=tol)


@pytest.mark.parametrize("dtype, grad", [(torch.uint8, False), (torch.bool, False), (torch.float32, False),
                                         (torch.float32, True), (torch.bfloat16, False)])
def test_labels_are_each_sample_s_strided_window_by_numpy_or_torch_take(dtype, grad):
    """Hogel-indexed maps (labels) skip the kernel: their elements are taken by numpy's indexing (a CPU tensor of a
    numpy type, no gradient asked) or torch.take (bfloat16, a map that needs a gradient); either way each sample's
    map is its window's slice, every k-th hogel, of a map of several channels and of a batch expanded from one."""
    batch, hogels, size = 6, (20, 17), (4, 3)
    g = torch.Generator().manual_seed(3)
    k = torch.randint(1, 4, (batch,), generator=g)
    x0 = (torch.rand(batch, generator=g) * (hogels[0] - k * size[0] + 1)).long()
    y0 = (torch.rand(batch, generator=g) * (hogels[1] - k * size[1] + 1)).long()
    index = maps.IndexMap.identity(batch, hogels, (5, 5)).then(
        FN.window_step(batch, hogels, (5, 5), size, x0, y0, k, "subsample"))
    labels = (torch.rand(1, 2, hogels[1], hogels[0], generator=g) * 9).to(dtype).expand(batch, -1, -1, -1)
    labels = labels.detach().requires_grad_(grad)
    out = maps.gather(labels, index, per_direction=False)
    expected = torch.stack([labels[b, :, y0[b]:y0[b] + k[b] * size[1]:k[b], x0[b]:x0[b] + k[b] * size[0]:k[b]]
                            for b in range(batch)])
    assert out.dtype == dtype and out.is_contiguous() and out.requires_grad == grad
    assert torch.equal(out.detach(), expected.detach())


@pytest.mark.parametrize("dtype, still", [(torch.float32, False), (torch.float64, False), (torch.float32, True),
                                          (torch.uint8, False)])
def test_the_validity_image_made_with_the_data_is_the_map_s_own(dtype, still):
    """gather_valid: the data as gather makes them and the validity image as IndexMap.valid multiplies it (values,
    dtype, shape) — written in the kernel's pass for a weighted float32/float64 map, made beside it for a copy (a
    refocus by no shift: one tap of weight 1 per axis, every ray with data) and on the torch path (uint8 refocused)."""
    index = _random_map(5, shifted=True)[0]
    if still:
        shift = next(s for s in index.steps if isinstance(s, maps.Shift))
        index = maps.IndexMap(index.source_hogels, index.source_directions, index.batch, tuple(
            maps.Shift(s.hogels, s.directions, np.zeros(5), s.mode) if s is shift else s for s in index.steps))
    assert index.weighted != still
    source = (torch.rand(1, 3, 60, 60) * 200).to(dtype).expand(5, -1, -1, -1)
    data, valid = maps.gather_valid(source, index)
    want = index.valid(dtype)
    assert valid.dtype == dtype and valid.shape == want.shape == (5, 1, 15, 15) and valid.is_contiguous()
    assert torch.equal(valid, want) and (0 < float(want.double().mean()) < 1) != still  # rays without data or not
    assert torch.equal(data, maps.gather(source, index))


def test_a_source_without_channels_still_gets_its_validity_image():
    """gather_valid of a (B, 0, H, W) source: no data planes, but the validity image is the map's own (the kernel
    once returned before writing it, leaving a fresh output's pages as they were)."""
    index = _random_map(5, shifted=True)[0]
    assert index.weighted
    data, valid = maps.gather_valid(torch.rand(5, 0, 60, 60), index)
    assert data.shape == (5, 0, 15, 15) and torch.equal(valid, index.valid(torch.float32))
    assert 0 < float(valid.mean()) < 1


def test_the_gather_s_threads_map_a_fresh_output_and_agree_with_one_thread():
    """A batch of 12 MB of data and 4 MB of validity (about the bench's refocus size): mapped up front by the
    kernel's threads where fresh, each thread's planes as one thread makes them, bit for bit; the validity the map's
    own (patches wider than high: rows and columns not interchangeable)."""
    hogels, directions, size = (64, 64), (9, 9), (32, 24)
    g = torch.Generator().manual_seed(3)
    corner = torch.stack([torch.randint(0, 33, (16,), generator=g), torch.randint(0, 41, (16,), generator=g)])
    index = maps.IndexMap.identity(16, hogels, directions).then(
        FN.window_step(16, hogels, directions, size, corner[0], corner[1], torch.ones(16, dtype=torch.long),
                       "subsample")).then(
        maps.Shift(size, directions, (torch.rand(16, generator=g).double() * 2 - 1).numpy(), "bilinear"))
    source = torch.rand(1, 3, 576, 576, generator=g).expand(16, -1, -1, -1)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = maps.gather_valid(source, index)
        torch.set_num_threads(2)
        two = maps.gather_valid(source, index)
    finally:
        torch.set_num_threads(before)
    assert one[0].shape == (16, 3, 216, 288) and torch.equal(one[0], two[0])
    assert torch.equal(one[1], index.valid()) and torch.equal(two[1], index.valid())


def test_integer_data_is_box_filtered_and_refocused_in_float_and_rounded_back():
    index = _random_map(5, boxed=True, shifted=True)[0]
    source = (torch.rand(1, 3, 60, 60) * 255).to(torch.uint8).expand(5, -1, -1, -1)
    got = maps.gather(source, index)
    want = maps.gather(source.double(), index)  # (the float64 kernel; its sums may round a tie the other way)
    assert got.dtype == torch.uint8 and float((got.double() - want).abs().max()) <= 0.5 + 1e-9


@pytest.mark.parametrize("mode", ["nearest", "bilinear", "bicubic"])
@pytest.mark.parametrize("method", ["subsample", "area"])
def test_a_refocus_folded_into_the_map_equals_refocusing_the_patch(mode, method):
    """In the pipeline a refocus is read straight from the source with the crop, scale and turns (one gather); it
    equals the straightforward path — the patch cut and turned first, then :func:`functional.refocus` (one
    ``lftorch.translate`` of the patches) — values, rays without data at the border, labels and frames; and a turn
    after the refocus, composed too, equals turning the refocused patch."""
    frame = Frame(hogels=20, directions=5, fov_deg=20, size=2.0)
    g = torch.Generator().manual_seed(5)
    lf, disp = torch.rand(6, 2, 100, 100, generator=g), torch.rand(6, 1, 20, 20, generator=g)
    scale = RandomLightFieldScale(frame, hogels=(6, 6), factors=(1, 2, 3), method=method)
    small = scale.output_frame
    geometric = [scale, RandomLightFieldHorizontalFlip(small), RandomLightFieldRot90(small, p=1.0)]
    ops = [*geometric, RandomRefocus(small, shift=(-1.5, 1.5), p=0.8, mode=mode), _Transpose(small, p=0.5)]
    torch.manual_seed(6)
    aug = LightFieldAugmentation(*ops[:4])
    out = aug(lf, disparity=disp)
    patch = LightFieldAugmentation(*geometric)(lf, disparity=disp, params=aug.params[:3])
    shift = aug.params[3]["shift"]
    assert bool((shift == 0).any()) and bool((shift.abs() > 0.5).any())  # skipped samples, and wide shifts
    want = FN.refocus(patch["lf"], patch["frame"], patch["disparity"], patch["mask"], shift=shift, mode=mode)
    assert 0.5 < float(want.valid.mean()) < 1  # rays shifted in from outside the patch
    torch.testing.assert_close(out["lf"], want.lf, atol=1e-6, rtol=0)
    assert torch.equal(out["valid"], want.valid)
    torch.testing.assert_close(out["disparity"], want.disparity, atol=1e-6, rtol=0)
    assert torch.equal(out["mask"], want.mask) and out["frame"] == want.frame
    turned = LightFieldAugmentation(*ops)
    both = turned(lf, disparity=disp, params=[*aug.params, _Transpose(small, p=0.5).forward_parameters((6,))])
    flags = turned.params[4]["batch_prob"] > 0.5
    swap = lambda t: torch.where(flags[:, None, None, None], t.transpose(-2, -1), t)  # noqa: E731
    torch.testing.assert_close(both["lf"], swap(want.lf), atol=1e-6, rtol=0)
    assert torch.equal(both["valid"], swap(want.valid))


def test_a_second_refocus_refocuses_the_first_ones_result():
    """Rays the first refocus left without data stay without: the second one takes the straightforward path."""
    frame = Frame(hogels=8, directions=5, fov_deg=20, size=1.0)
    lf = torch.rand(3, 1, 40, 40, generator=torch.Generator().manual_seed(0))
    ops = [RandomRefocus(frame, shift=(-1.0, 1.0), p=1.0), RandomRefocus(frame, shift=(-1.0, 1.0), p=1.0)]
    aug = LightFieldAugmentation(*ops)
    out = aug(lf)
    first = FN.refocus(lf, frame, shift=aug.params[0]["shift"])
    second = FN.refocus(first.lf, first.frame, shift=aug.params[1]["shift"])
    valid = second.valid * ops[1]._kornia(first.valid, aug.params[1], "nearest")
    torch.testing.assert_close(out["lf"], second.lf, atol=1e-6, rtol=0)
    assert torch.equal(out["valid"], valid) and out["frame"] == second.frame


def test_a_composed_map_is_each_op_done_in_turn_with_torch():
    """The one-pass map of scale + mirrors + transpose + turns equals slicing, flipping and turning each sample
    with plain torch, op by op (the straightforward reference)."""
    frame = Frame(hogels=12, directions=5, fov_deg=20, size=2.0)
    lf = torch.rand(6, 2, 60, 60, generator=torch.Generator().manual_seed(3))
    disp = torch.rand(6, 1, 12, 12, generator=torch.Generator().manual_seed(4))
    scale = RandomLightFieldScale(frame, hogels=(3, 3), factors=(1, 2, 3))
    small = scale.output_frame
    torch.manual_seed(7)
    ops = (scale, RandomLightFieldHorizontalFlip(small), RandomLightFieldVerticalFlip(small), _Transpose(small),
           RandomLightFieldRot90(small))
    aug = LightFieldAugmentation(*ops)
    out = aug(lf, disparity=disp)
    sc, hf, vf, tr, rot = aug.params
    for b in range(6):
        k, x0, y0 = (int(sc[key][b]) for key in ("factor", "x0", "y0"))
        views = lf[b].reshape(2, 12, 5, 12, 5)[:, y0:y0 + 3 * k:k, :, x0:x0 + 3 * k:k].reshape(2, 15, 15)
        label = disp[b, :, y0:y0 + 3 * k:k, x0:x0 + 3 * k:k] / k
        for params, act in ((hf, lambda t: t.flip(-1)), (vf, lambda t: t.flip(-2)), (tr, lambda t: t.transpose(-2, -1))):
            if params["batch_prob"][b] > 0.5:
                views, label = act(views), act(label)
        n = int(rot["k"][b])
        views, label = torch.rot90(views, n, (-2, -1)), torch.rot90(label, n, (-2, -1))
        assert torch.equal(out["lf"][b], views), b
        torch.testing.assert_close(out["disparity"][b], label, atol=1e-7, rtol=0)
    assert len({int(v) for v in sc["factor"]}) > 1 and len(set(rot["k"].tolist())) > 1


@pytest.mark.parametrize("cls, kwargs", [
    (RandomFrameTranslation, {}), (RandomRefocus, {}), (RandomLightFieldHorizontalFlip, {}),
    (RandomLightFieldVerticalFlip, {}), (RandomLightFieldTranspose, {}), (RandomLightFieldRot90, {})])
@pytest.mark.parametrize("p", [1.5, -0.1, float("nan")])
def test_p_outside_zero_one_is_refused_naming_p(cls, kwargs, p):
    with pytest.raises(ValueError, match=rf"{cls.__name__}: p must be a probability in \[0, 1\]"):
        cls(PAR, p=p, **kwargs)


def test_params_of_another_batch_size_are_refused():
    lf4, disp4, mask4 = _scene_batch(WALLED, PAR, batch=4)
    ops = (RandomLightFieldScale(PAR, hogels=(6, 6), factors=(1, 2)),)
    aug = LightFieldAugmentation(*ops, RandomLightFieldHorizontalFlip(ops[0].output_frame),
                                 RandomRefocus(ops[0].output_frame, p=1.0))
    aug(lf4, disparity=disp4)
    with pytest.raises(ValueError, match=r"params\['.*'\] holds 4 values for a batch of 2"):
        aug(lf4[:2], disparity=disp4[:2], params=aug.params)
    for op in (RandomFrameTranslation(PAR, p=1.0), RandomLightFieldRot90(PAR, p=1.0), RandomRefocus(PAR, p=1.0)):
        op(lf4)
        with pytest.raises(ValueError, match="holds 4 values for a batch of 2"):
            op(lf4[:2], params=op._params)


def test_integer_labels_are_translated_to_float_never_truncated():
    lf, _, mask = _scene_batch(WALLED, PAR, batch=2)
    labels = torch.full((2, 1, 12, 12), 2, dtype=torch.int64)
    dz = torch.tensor([-0.08, 0.05], dtype=torch.float64)
    op = RandomFrameTranslation(PAR, p=1.0)
    out = LightFieldAugmentation(op)(lf, disparity=labels, mask=mask,
                                     params=[{**op.forward_parameters(lf.shape), "dz": dz}])
    expected = 2 + disparity_shift(PAR, dz)[:, 0]  # a parallel frame's shift is uniform
    assert out["disparity"].dtype == torch.float32
    assert 1.9 < float(expected[0]) < 2 and float(expected[1]) > 2  # 1.98…: an int would truncate it to 1
    inside = out["mask"] > 0
    for b in range(2):
        got = out["disparity"][b][inside[b]]
        torch.testing.assert_close(got, torch.full_like(got, float(expected[b])), atol=1e-6, rtol=0)
    scaled = LightFieldAugmentation(RandomLightFieldScale(PAR, hogels=(4, 4), factors=(3,)))(lf, disparity=labels)
    assert scaled["disparity"].dtype == torch.float32 and torch.allclose(scaled["disparity"], torch.tensor(2 / 3))


@pytest.mark.parametrize("frame", [PAR, CONV])
def test_subsample_scale_angular_crop_and_stride_give_the_labels_of_the_scene_on_each_frame(frame):
    lf, disp, mask = _scene_batch(WALLED, frame, batch=3)
    scale = RandomLightFieldScale(frame, hogels=(4, 4), factors=(1, 2, 3))
    torch.manual_seed(2)
    for ops in ((scale,), (RandomAngularCrop(frame, directions=(3, 3)),), (AngularStride(frame, stride=(2, 2)),),
                (scale, RandomAngularCrop(scale.output_frame, directions=(3, 3)))):
        aug = LightFieldAugmentation(*ops)
        out = aug(lf, disparity=disp, mask=mask)
        for b in range(3):  # every sample is the scene rendered on its own frame, and its labels the ray-traced ones
            _assert_labels(out, WALLED, out["frame"][b], b)
            assert bool((out["mask"][b] == _labels(WALLED, out["frame"][b])[1]).all())
    assert set(LightFieldAugmentation(scale)(lf).get("frame")[b].directions for b in range(3)) == {(5, 5)}


def test_area_scale_takes_each_label_from_one_hogel_of_its_block():
    lf, disp, mask = _scene_batch(WALLED, PAR, batch=6)
    torch.manual_seed(1)
    aug = LightFieldAugmentation(RandomLightFieldScale(PAR, hogels=(4, 4), factors=(2, 3), method="area"))
    out = aug(lf, disparity=disp, mask=mask)
    for b in range(6):
        k, x0, y0 = (int(aug.params[0][key][b]) for key in ("factor", "x0", "y0"))
        picked = disp[b, :, y0 + k // 2:y0 + 4 * k:k, x0 + k // 2:x0 + 4 * k:k] / k  # the block's hogel k // 2
        torch.testing.assert_close(out["disparity"][b], picked, atol=1e-7, rtol=0)
        depths = {round(float(disparity(PAR, r.z, 0)) / k, 5) for r in WALLED.rectangles}
        assert {round(v, 5) for v in out["disparity"][b].flatten().tolist()} <= depths | {0.0}  # no mix of depths
        frame = out["frame"][b]
        assert frame.hogel_pitch == pytest.approx((k * PAR.hogel_pitch[0],) * 2)


@pytest.mark.parametrize("frame", [PAR, CONV])
def test_refocus_shifts_each_view_and_adds_the_shift_to_every_disparity(frame):
    lf, disp, mask = _scene_batch(WALLED, frame, batch=3)
    shift = torch.tensor([1.0, -1.0, 0.0], dtype=torch.float64)  # whole hogels: the shifted rays are samples
    op = RandomRefocus(frame, p=1.0)
    out = LightFieldAugmentation(op)(lf, disparity=disp, mask=mask,
                                     params=[{**op.forward_parameters(lf.shape), "shift": shift}])
    for b in range(3):
        moved = out["frame"][b]
        true_disp, true_mask = _labels(WALLED, moved)
        valid = out["valid"][b] > 0
        assert 0.5 < float(valid.float().mean()) <= 1.0
        torch.testing.assert_close(out["lf"][b] * valid, render(WALLED, moved) * valid, atol=2e-5, rtol=0)
        torch.testing.assert_close(out["disparity"][b], disp[b] + shift[b].float(), atol=1e-6, rtol=0)
        labelled = true_mask > 0
        torch.testing.assert_close(out["disparity"][b][labelled], true_disp[labelled], atol=1e-5, rtol=0)
    assert torch.equal(out["lf"][2], lf[2]) and out["frame"][2] == frame


def test_photometric_ops_treat_every_view_of_a_sample_alike_and_leave_labels():
    frame = Frame(hogels=8, directions=3, fov_deg=20, size=1.0)
    image = torch.rand(4, 3, 8, 8, generator=torch.Generator().manual_seed(0))
    views = image[:, :, None, None].expand(-1, -1, 3, 3, -1, -1)  # every view the same image
    lf = to_integral(views.contiguous())
    disp = torch.rand(4, 1, 8, 8)
    torch.manual_seed(0)
    for op in (K.ColorJitter(0.3, 0.3, 0.3, 0.1, p=1.0), K.RandomGamma((0.8, 1.2), p=1.0),
               K.RandomGaussianBlur(3, (0.5, 1.5), p=1.0), RandomGreyMix()):
        aug = LightFieldAugmentation(RandomLightFieldHorizontalFlip(frame, p=0.5), op)
        out = aug(lf, disparity=disp)
        got = to_views(out["lf"], frame)
        assert bool((got == got[:, :, :1, :1]).all()), type(op).__name__  # the same parameters for all views
        assert not torch.allclose(got[:, :1, 0, 0], views[:, :1, 0, 0].flip(-1))  # and they did something
        flipped = aug.params[0]["batch_prob"] > 0.5
        assert torch.equal(out["disparity"], torch.where(flipped[:, None, None, None], disp.flip(-1), disp))
        again = aug(lf, disparity=disp, params=aug.params)
        torch.testing.assert_close(again["lf"], out["lf"], atol=1e-6, rtol=0)
    assert out["lf"].shape == (4, 1, 24, 24)  # the grey mix: one channel


def test_frames_are_computed_when_read_and_compare_as_lists():
    lf = _lf(PAR, batch=3)
    out = LightFieldAugmentation(RandomLightFieldCrop(PAR, hogels=(5, 5)))(lf)
    frames = out["frame"]
    assert isinstance(frames, FN.Frames) and not frames._done
    assert frames == list(frames) and len(frames) == 3 and frames[-1] is frames[2]
    assert frames[0].hogels == (5, 5)


def test_frame_op_records_are_made_on_the_first_read_and_only_then():
    """Frames.then takes one record per sample or a function that makes them: it is called once, on the first read
    of any frame (never if none is read), and the frames are those of the ops done one by one."""
    calls = []

    def records():
        calls.append(1)
        return [("mirror", 0), None, ("transpose",)]

    frames = FN.Frames(PAR, 3).then(records).then([None, ("mirror", 1), ("mirror", 0)])
    assert not calls
    assert frames[1] == FN._mirrored(PAR, 1) and calls == [1]
    assert frames[0] == FN._mirrored(PAR, 0) and frames[2] == FN._mirrored(FN._transposed(PAR), 0)
    assert frames == [FN._mirrored(PAR, 0), FN._mirrored(PAR, 1), FN._mirrored(FN._transposed(PAR), 0)]
    assert calls == [1]


def test_symmetry_codes_are_their_swap_and_flips_and_compose_as_done_in_turn():
    """Code c of the square's symmetries reads the swapped (transposed) image where D4_SWAP[c], then reversed along
    the axes of D4_REVERSE[c] (torch's transpose and flip of the integral image); D4_THEN[a, b] is a then b: one
    gather with it equals gathering a's result again with b's, for every pair (a sample each)."""
    from lftorch.augment import maps

    hogels, directions = (4, 4), (3, 3)
    a, b = (v.reshape(-1) for v in np.meshgrid(np.arange(8), np.arange(8), indexing="ij"))
    lf = torch.rand(64, 2, 12, 12, generator=torch.Generator().manual_seed(0))

    def turned(t, code):
        return maps.gather(t, maps.IndexMap.identity(64, hogels, directions).then(
            FN.d4_code_step(64, hogels, directions, code)))

    once = turned(lf, a)
    for s in range(64):
        want = lf[s].transpose(-2, -1) if FN.D4_SWAP[a[s]] else lf[s]
        dims = [d for d, on in zip((-1, -2), FN.D4_REVERSE[a[s]]) if on]
        assert torch.equal(once[s], want.flip(dims) if dims else want), a[s]
    assert torch.equal(turned(once, b), turned(lf, FN.D4_THEN[a, b]))


def test_angular_ops_refuse_what_would_misplace_labels():
    lf, disp, _ = _scene_batch(WALLED, PAR, batch=2)
    with pytest.raises(ValueError, match="moves the centre view"):
        LightFieldAugmentation(RandomAngularCrop(PAR, directions=(3, 3), centred=False))(lf, disparity=disp)
    assert LightFieldAugmentation(RandomAngularCrop(PAR, directions=(3, 3), centred=False))(lf)["lf"].shape == (
        2, 3, 36, 36)
    with pytest.raises(ValueError, match="cannot be centred"):
        RandomAngularCrop(PAR, directions=(4, 4))
    with pytest.raises(ValueError, match="divide A - 1"):
        AngularStride(PAR, stride=(3, 3))
    with pytest.raises(ValueError, match="method must be one of"):
        RandomLightFieldScale(PAR, hogels=(4, 4), method="bilinear")


@pytest.fixture(scope="module")
def antinous():
    from lftorch.data import read_hci, read_pfm

    lf, frame = read_hci(HCI)
    return lf, frame, read_pfm(HCI / "gt_disp_lowres.pfm")[None, None]


@pytest.mark.skipif(not HCI.is_dir(), reason=REASON)
@pytest.mark.parametrize("method, angular", [("subsample", "crop"), ("area", "stride")])
def test_new_ops_keep_hci_labels_photo_consistent(antinous, method, angular):
    """Scale (either method), angular crop or stride, refocus: every view warped onto the centre view by the
    augmented labels matches it better than by labels off by ±0.5."""
    lf, frame, gt = antinous
    scale = RandomLightFieldScale(frame, hogels=(48, 48), factors=(1, 2, 3), method=method)
    small = scale.output_frame
    views = RandomAngularCrop(small, directions=(7, 7)) if angular == "crop" else AngularStride(small, stride=(2, 2))
    fewer = views.output_frame
    aug = LightFieldAugmentation(scale, RandomLightFieldHorizontalFlip(small), RandomLightFieldRot90(small), views,
                                 RandomRefocus(fewer, shift=(-0.8, 0.8), p=1.0))
    torch.manual_seed(3)
    out = aug(lf[None].expand(4, -1, -1, -1), disparity=gt.expand(4, -1, -1, -1))
    assert float(aug.params[-1]["shift"].abs().min()) > 0 and len(set(aug.params[0]["factor"].tolist())) > 1
    for b, f in enumerate(out["frame"]):
        assert f.directions == fewer.directions
        labels = out["disparity"][b:b + 1]
        step = 2 if angular == "stride" else 1  # off by half a step of the original views
        maps_ = torch.cat([labels, labels + 0.5 * step, labels - 0.5 * step], 1)
        right, off, off_below = photo_consistency(out["lf"][b:b + 1], maps_, f, mask=out["mask"][b:b + 1],
                                                  valid=out["valid"][b:b + 1])[0]
        assert right < 0.8 * min(off, off_below), (b, right, off, off_below)


def test_the_benchmarks_numpy_peer_does_the_same_ops_as_the_pipeline():
    """``lftorch bench``'s augmentation row compares like with like: on the same draws, numpy's batch and labels
    are lftorch's (exactly without refocus; with it, inside the border that rays shift in from)."""
    import numpy as np

    from lftorch import bench_augment as BA
    from lftorch.augment import hogel_major as hogel_major_source

    frame = Frame(hogels=100, directions=9, fov_deg=2.0, size=100.0, z=10.0, convergence=0.0)
    g = torch.Generator().manual_seed(0)
    work = BA.AugmentWorkload("test", torch.rand(3, *frame.image_shape, generator=g), frame,
                              torch.rand(1, 100, 100, generator=g))
    draws = BA._draw(np.random.default_rng(1), frame.hogels)
    k, x0, y0, hf, vf, tr, turns, shift = (torch.tensor([d[i] for d in draws]) for i in range(8))
    for refocus in (False, True):
        want, want_labels = BA.numpy_augment(work.lf.numpy(), work.disparity.numpy(), frame, draws, refocus)
        module = BA.augment_pipeline(frame, refocus)
        prob = lambda on: on.float()  # noqa: E731  (batch_prob > 0.5: applied)
        params = [{"batch_prob": torch.ones(16), "factor": k, "x0": x0, "y0": y0}, {"batch_prob": prob(hf)},
                  {"batch_prob": prob(vf)}, {"batch_prob": prob(tr)}, {"batch_prob": torch.ones(16), "k": turns}]
        if refocus:
            params.append({"batch_prob": torch.ones(16), "shift": shift.double()})
        disparity = work.disparity[None].expand(16, -1, -1, -1)
        out = module(work.lf[None].expand(16, -1, -1, -1), disparity=disparity, params=params)
        got = out["lf"].numpy()
        hogel_major = module(hogel_major_source(work.lf[None], frame).expand(16, -1, -1, -1, -1, -1),
                             disparity=disparity, params=params)  # the bench's other lftorch row: the same batch
        assert torch.equal(hogel_major["lf"], out["lf"]) and torch.equal(hogel_major["disparity"], out["disparity"])
        if refocus:  # 5 hogels in from each edge no ray has shifted in from outside
            inner = (slice(None), slice(None), slice(5 * 9, 27 * 9), slice(5 * 9, 27 * 9))
            np.testing.assert_allclose(got[inner], want[inner], atol=1e-5, rtol=0)
        else:
            np.testing.assert_array_equal(got, want)
        np.testing.assert_allclose(out["disparity"].numpy(), want_labels, atol=1e-6, rtol=0)


def test_the_augmentation_row_reports_both_pipelines_side_by_side():
    from lftorch import bench_augment as BA

    frame = Frame(hogels=100, directions=9, fov_deg=2.0, size=100.0, z=10.0, convergence=0.0)
    work = BA.AugmentWorkload("small test scene", torch.rand(3, *frame.image_shape), frame, torch.rand(1, 100, 100))
    lines = []
    rows = BA.augment_rows(work, rounds=1, echo=lines.append)
    assert [(r["pipeline"], r["lftorch_source"]) for r in rows] == [
        (pipeline, source) for pipeline in ("without refocus", "with refocus") for source in BA.SOURCES]
    for r in rows:
        assert r["numpy_samples_per_s"] > 0 and r["lftorch_samples_per_s"] > 0
        assert r["ratio"] == pytest.approx(r["lftorch_samples_per_s"] / r["numpy_samples_per_s"])
        assert (r["prepare_ms"] > 0) == (r["lftorch_source"] == "hogel-major")
    assert rows[0]["numpy_samples_per_s"] == rows[1]["numpy_samples_per_s"]  # one numpy run per pipeline
    assert any("small test scene" in line and "load average" in line and "hogel-major" in line for line in lines)
    assert BA.augment_workload(None).source.startswith("synthetic")


def test_a_map_reading_outside_the_source_is_refused_before_the_kernel_runs():
    index = maps.IndexMap.identity(2, (4, 4), (3, 3))
    bad = FN.window_step(2, (4, 4), (3, 3), (2, 2), 0, 0)
    bad = maps.Step(bad.hogels, bad.directions, bad.swap, bad.p0 + 3, bad.p1, bad.q0, bad.q1, bad.taps, bad.weights,
                    bad.label)  # hogels 3 and 4 of 4: one past the edge
    with pytest.raises(ValueError, match="reads outside the source"):
        maps.gather(torch.rand(2, 1, 12, 12), index.then(bad))
    with pytest.raises(ValueError, match=r"gather: expected \(2, C, 12, 12\)"):
        maps.gather(torch.rand(3, 1, 12, 12), index)


@pytest.mark.parametrize("boxed, shifted", [(False, False), (True, False), (False, True), (True, True)])
def test_composed_steps_give_the_tables_of_walking_each_step(boxed, shifted):
    """IndexMap.then composes consecutive steps into one (Step.then); the chain walked step by step (a map built
    from the steps as they are) gives the same source lines, weights, labels and validity, and the same data."""
    batch, hogels, directions, size = 6, (24, 24), (5, 5), (6, 6)
    g = torch.Generator().manual_seed(3)
    k = torch.randint(1, 3, (batch,), generator=g)
    x0, y0 = ((torch.rand(batch, generator=g) * (24 - k * 6 + 1)).long() for _ in range(2))
    method = "area" if boxed else "subsample"
    steps = [FN.window_step(batch, hogels, directions, size, x0, y0, k, method),
             FN.d4_step(batch, size, directions, torch.rand(batch, generator=g) > 0.5,
                        torch.rand(batch, 2, generator=g) > 0.5)]
    if shifted:
        shift = (torch.rand(batch, generator=g).double() * 2 - 1).numpy()
        steps.append(maps.Shift(size, directions, shift, "bilinear"))
    steps += [FN.rot90_step(batch, size, directions, torch.randint(0, 4, (batch,), generator=g)),
              FN.window_step(batch, size, directions, (3, 3), 0, 0, 2, method),
              FN.views_step(batch, (3, 3), directions, (3, 3), 1, 1)]
    composed = maps.IndexMap.identity(batch, hogels, directions)
    for step in steps:
        composed = composed.then(step)
    walked = maps.IndexMap(hogels, directions, batch, tuple(steps))
    assert len(composed.steps) == (3 if shifted else 1) < len(walked.steps)
    for mine, theirs in zip(composed.tables, walked.tables):
        for a, b in zip(mine, theirs):
            assert (a is None and b is None) or np.array_equal(a, b)
    source = torch.rand(batch, 2, 120, 120, dtype=torch.float64)
    assert torch.equal(maps.gather(source, composed), maps.gather(source, walked))
    labels = torch.rand(batch, 1, 24, 24)
    assert torch.equal(maps.gather(labels, composed, False), maps.gather(labels, walked, False))


@pytest.mark.parametrize("mode", ["nearest", "bilinear", "bicubic"])
def test_line_taps_are_axis_taps_on_a_whole_direction(mode):
    """A refocus's hogel taps (taps.line_taps) are the fused kernel's (axis_taps) at integer directions: the same
    hogels and weights on the direction's own tap, validity, on positions inside, on the band's edges (within and
    past the slack), on samples and past the border."""
    from lftorch.kernels.taps import BAND_SLACK, TAPS_PER_AXIS, axis_taps, line_taps, tap_offsets
    n, a = 7, 5
    edges = [-0.5 - 2 * BAND_SLACK, -0.5 - BAND_SLACK / 2, -0.5, -0.25, 0.0, 3.0 + BAND_SLACK / 2, 3.5, n - 1.0,
             n - 0.75, n - 0.5 + BAND_SLACK / 2, n - 0.5 + 2 * BAND_SLACK, n + 1.0]
    i = np.concatenate([edges, np.random.default_rng(0).uniform(-1.5, n + 0.5, 200)]).reshape(2, -1, 1)
    i = np.broadcast_to(i, (2, i.shape[1], a))
    j = np.broadcast_to(np.arange(a, dtype=np.float64), i.shape)
    line, weight, valid = axis_taps(i, j, n, a, mode)
    taps, own = TAPS_PER_AXIS[mode], tap_offsets(mode).index(0)
    hogel, w, inside = line_taps(i, n, mode)
    assert (inside == valid).all() and not inside.all() and inside.any()
    assert (hogel == (line[..., own::taps] // a).reshape(hogel.shape)).all()
    assert (w == weight[..., own::taps].reshape(w.shape)).all()
    assert (line[..., own::taps] % a == j.reshape(2, -1)[..., None]).all()


@pytest.mark.parametrize("p, same_on_batch", [(0.0, False), (0.5, False), (0.5, True), (1.0, False)])
def test_parameters_are_kornias_draw(p, same_on_batch):
    """Each op's parameters (drawn without kornia's per-call overhead) are what kornia's forward_parameters draws
    from the same seed: the same keys, values, dtypes and shapes, and the random stream left at the same point."""
    from kornia.augmentation.base import _BasicAugmentationBase

    from lftorch.augment import _Labelled

    frame = Frame(hogels=8, directions=3, fov_deg=20, size=1.0)
    ops = [RandomLightFieldHorizontalFlip(frame, p=p, same_on_batch=same_on_batch),
           RandomLightFieldTranspose(frame, p=p, same_on_batch=same_on_batch),
           RandomLightFieldRot90(frame, p=p, same_on_batch=same_on_batch),
           RandomRefocus(frame, p=p, same_on_batch=same_on_batch),
           RandomFrameTranslation(frame, p=p, same_on_batch=same_on_batch),
           RandomLightFieldScale(frame, hogels=(4, 4), factors=(1, 2), same_on_batch=same_on_batch),
           RandomAngularCrop(frame, directions=(1, 1), centred=False, same_on_batch=same_on_batch)]
    shape = torch.Size((6, 3, 24, 24))
    for op in ops:
        torch.manual_seed(7)
        mine, after = _Labelled.forward_parameters(op, shape), torch.rand(1)
        torch.manual_seed(7)
        theirs, then = _BasicAugmentationBase.forward_parameters(op, shape), torch.rand(1)
        assert mine.keys() == theirs.keys() and torch.equal(after, then), type(op).__name__
        for key in mine:
            same = mine[key].dtype == theirs[key].dtype and torch.equal(mine[key], theirs[key])
            assert same, (type(op).__name__, key)


@pytest.mark.parametrize("same_on_batch, dtype", [(False, torch.float32), (True, torch.float32), (False, torch.float64)])
def test_window_draws_are_the_torch_formula(same_on_batch, dtype):
    """The scale's parameters (torch's random numbers, the arithmetic in numpy) equal the straightforward torch
    expression of the same draws: a factor index, then x0 = floor(u · (Nx - k·w + 1)), then y0, in the uniforms'
    dtype (also float64 as the default dtype), and they leave the random stream at the same point."""
    from lftorch.augment import RandomLightFieldScale

    frame = Frame(hogels=(37, 29), directions=3, fov_deg=20, size=1.0)
    op = RandomLightFieldScale(frame, hogels=(6, 5), factors=(1, 2, 5), same_on_batch=same_on_batch)
    shape = torch.Size((64, 3, 87, 111))
    default = torch.get_default_dtype()
    torch.set_default_dtype(dtype)
    try:
        torch.manual_seed(11)
        mine, after = op.generate_parameters(shape), torch.rand(1)
        torch.manual_seed(11)
        count = 1 if same_on_batch else 64
        factor = torch.tensor((1, 2, 5))[torch.randint(3, (count,))]
        x0 = (torch.rand(count) * (37 - factor * 6 + 1)).long()
        y0 = (torch.rand(count) * (29 - factor * 5 + 1)).long()
        then = torch.rand(1)
    finally:
        torch.set_default_dtype(default)
    assert torch.equal(after, then)
    for key, want in (("factor", factor), ("x0", x0), ("y0", y0)):
        assert mine[key].dtype == torch.int64 and mine[key].shape == (64,), key
        assert torch.equal(mine[key], want.expand(64)), key
    assert len(set(mine["factor"].tolist())) == (1 if same_on_batch else 3)
    assert ((mine["x0"] + mine["factor"] * 6 <= 37) & (mine["y0"] + mine["factor"] * 5 <= 29)).all()


@pytest.mark.parametrize("hogels, directions, axes", [((6, 6), (5, 5), (0, 1)), ((6, 4), (5, 3), (0,)),
                                                      ((6, 4), (5, 3), (1,))])
def test_a_refocus_at_the_end_starts_the_walk_with_the_lines_its_pull_gives(hogels, directions, axes):
    """Shift.output (the tables read as they are) equals Shift.pull of the output's own lines, field by field."""
    shift = maps.Shift(hogels, directions, np.array([0.0, 0.4, -1.3, 2.0]), "bicubic")
    n, a = hogels[axes[0]], directions[axes[0]]
    pulled, read = shift.pull(maps.Lines.output(4, axes, n, a)), shift.output(axes)
    for mine, theirs in zip(read, pulled):
        assert np.array_equal(mine, theirs)
    assert not read.valid.all() and read.hogel.shape == (4 * len(axes), n, a, 4)

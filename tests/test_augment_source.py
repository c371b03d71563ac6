"""The gather's 6-D source (lftorch.augment.source): a light field (B, C, Ny, Ay, Nx, Ax) in any memory layout —
the integral image's own view, hogel-major memory (hogel_major), another permutation, a strided slice, an expanded
batch of one capture — gives exactly what its integral image gives, through every op of LightFieldAugmentation
(labels, masks, validity and frames too), on the C++ kernel and on the torch path; and the kernel on such a source
agrees with the straightforward path."""

import kornia.augmentation as K
import pytest
import torch

from lftorch import Frame
from lftorch.augment import (AngularStride, LightFieldAugmentation, RandomAngularCrop, RandomFrameTranslation,
                             RandomLightFieldCrop, RandomLightFieldHorizontalFlip, RandomLightFieldRot90,
                             RandomLightFieldScale, RandomLightFieldTranspose, RandomLightFieldVerticalFlip,
                             RandomRefocus, functional as FN, hogel_major, maps)

SQUARE = Frame(hogels=12, directions=5, fov_deg=30, size=2.0)
OBLONG = Frame(hogels=(12, 10), directions=(5, 3), fov_deg=(30, 20), size=(2.0, 1.6))
BATCH = 6


def _split(lf, frame):
    (nx, ny), (ax, ay) = frame.hogels, frame.directions
    return lf.view(lf.shape[0], lf.shape[1], ny, ay, nx, ax)


def _layouts(lf, frame):
    """The integral images ``lf`` ``(B, C, H, W)`` (an expanded batch of one) as 6-D sources in other memory."""
    one = lf[:1]
    # memory (B, Ax, Nx, C, Ay, Ny): every axis moved
    scrambled = _split(one, frame).permute(0, 5, 4, 1, 3, 2).contiguous().permute(0, 3, 5, 4, 2, 1)
    return {"view": _split(lf, frame), "hogel-major": hogel_major(lf, frame),
            "scrambled": scrambled.expand(lf.shape[0], -1, -1, -1, -1, -1)}


def _pipelines(frame):
    """Pipelines that use every op the gather applies, and ones whose first op it does not."""
    small = frame.replace(hogels=(4, 4))
    if frame.hogels[0] == frame.hogels[1]:
        scale = RandomLightFieldScale(frame, hogels=(4, 4), factors=(1, 2, 3))
        area = RandomLightFieldScale(frame, hogels=(4, 4), factors=(1, 2), method="area")
        yield "scale, d4, refocus", [scale, RandomLightFieldHorizontalFlip(small), RandomLightFieldVerticalFlip(small),
                                     RandomLightFieldTranspose(small), RandomLightFieldRot90(small, times=(0, 3)),
                                     RandomRefocus(small, shift=(-1.0, 1.0), p=0.7)]
        yield "area, angular crop, refocus", [area, RandomAngularCrop(area.output_frame, directions=(3, 3)),
                                              RandomRefocus(small.replace(directions=3), mode="bicubic", p=1.0)]
    crop = RandomLightFieldCrop(frame, hogels=(5, 4))
    yield "crop, flips, angular stride", [crop, RandomLightFieldHorizontalFlip(crop.output_frame),
                                          AngularStride(crop.output_frame, stride=(2, 2))]
    yield "intensity first", [K.ColorJitter(0.2, 0.2, 0.2, p=1.0), RandomLightFieldHorizontalFlip(frame)]
    yield "translation first", [RandomFrameTranslation(frame, dz=(-0.3, 0.3), p=1.0),
                                RandomLightFieldVerticalFlip(frame)]


def _same(out, expected):
    for key in ("lf", "disparity", "mask", "valid"):
        assert out[key].shape == expected[key].shape and torch.equal(out[key], expected[key]), key
    assert list(out["frame"]) == list(expected["frame"])


def _cases():
    for frame in (SQUARE, OBLONG):
        for name, ops in _pipelines(frame):
            yield pytest.param(frame, ops, id=f"{frame.hogels[0]}x{frame.hogels[1]}-{name}")


@pytest.mark.parametrize("frame, ops", list(_cases()))
@pytest.mark.parametrize("kernel", [True, False], ids=["kernel", "torch path"])
def test_every_layout_of_the_source_gives_the_integral_image_s_output(frame, ops, kernel, monkeypatch):
    if kernel:
        assert maps._library() is not None, "the C++ gather kernel was not built"
    else:
        monkeypatch.setattr(maps, "_library", lambda: None)  # the numpy walk's tables and torch.take
    g = torch.Generator().manual_seed(1)
    lf = torch.rand(1, 3, *frame.image_shape, generator=g).expand(BATCH, -1, -1, -1)
    (nx, ny) = frame.hogels
    disparity = torch.randn(BATCH, 1, ny, nx, generator=g)
    mask = (torch.rand(BATCH, 1, ny, nx, generator=g) > 0.2).float()
    aug = LightFieldAugmentation(*ops)
    torch.manual_seed(2)
    expected = aug(lf, disparity=disparity, mask=mask)
    params = aug.params
    for layout, source in _layouts(lf, frame).items():
        out = aug(source, disparity=disparity, mask=mask, params=params)
        _same(out, expected)
    # a strided slice of samples of their own (no expanded batch)
    (ax, ay) = frame.directions
    larger = torch.rand(BATCH, 3, ny + 2, ay, nx + 1, ax + 2, generator=g)
    sliced = larger[:, :, 1:-1, :, :-1, 1:-1]
    _same(aug(sliced, disparity=disparity, mask=mask, params=params),
          aug(sliced.reshape(BATCH, 3, *frame.image_shape), disparity=disparity, mask=mask, params=params))


@pytest.mark.parametrize("directions", [4, 5, 9])
@pytest.mark.parametrize("weighted", [False, True], ids=["copy", "weighted"])
def test_the_kernel_on_a_hogel_major_source_agrees_with_the_straightforward_path(directions, weighted):
    """Scales by stride 1-3 (the source's hogels read sparsely), mirrors, transposed samples (the kernel makes
    those column by column), box filters and refocus taps: hogels of 4 (segments of their own length), 5 and 9
    directions (the lengths the kernel unrolls)."""
    g = torch.Generator().manual_seed(3)
    n, batch, size = 14, 6, (4, 4)
    frame = Frame(hogels=n, directions=directions, fov_deg=30, size=2.0)
    source = hogel_major(torch.rand(1, 2, *frame.image_shape, generator=g), frame).expand(batch, -1, -1, -1, -1, -1)
    hogels, a = (n, n), (directions, directions)
    k = torch.tensor([1, 2, 3, 1, 2, 3])
    x0, y0 = ((torch.rand(batch, generator=g) * (n - k * size[0] + 1)).long() for _ in range(2))
    index = maps.IndexMap.identity(batch, hogels, a).then(
        FN.window_step(batch, hogels, a, size, x0, y0, k, "area" if weighted else "subsample"))
    turned = torch.arange(batch) % 2 == 1  # every other sample transposed
    index = index.then(FN.d4_step(batch, size, a, turned, torch.rand(batch, 2, generator=g) > 0.5))
    if weighted:
        index = index.then(maps.Shift(size, a, (torch.rand(batch, generator=g).double() * 2 - 1).numpy(), "bilinear"))
    assert index.weighted == weighted and {bool(s) for s in index.tables[0].axis} == {False, True}
    fast = maps.gather(source, index)
    slow = maps._gather_torch(source, *maps._offsets(source, index)[:1], source.stride(1),
                              *maps._offsets(source, index)[1:5], index.weighted)
    torch.testing.assert_close(fast, slow, atol=1e-6 if weighted else 0, rtol=1e-6 if weighted else 0)
    # and, bit for bit, the kernel's on the integral image (its own tables, the same arithmetic)
    assert torch.equal(fast, maps.gather(source.reshape(batch, 2, *frame.image_shape), index))


def test_hogel_major_lays_each_hogel_out_contiguously_and_keeps_an_expanded_batch():
    g = torch.Generator().manual_seed(4)
    lf = torch.rand(2, 3, *OBLONG.image_shape, generator=g)
    out = hogel_major(lf, OBLONG)
    assert out.shape == (2, 3, 10, 3, 12, 5) and torch.equal(out, _split(lf, OBLONG))
    assert out.permute(0, 1, 2, 4, 3, 5).is_contiguous()  # memory (B, C, Ny, Nx, Ay, Ax)
    shared = hogel_major(lf[:1].expand(4, -1, -1, -1), OBLONG)
    assert shared.stride(0) == 0 and torch.equal(shared, _split(lf[:1], OBLONG).expand(4, -1, -1, -1, -1, -1))


def test_a_source_whose_dims_disagree_with_the_frame_is_refused_naming_its_shape():
    aug = LightFieldAugmentation(RandomLightFieldHorizontalFlip(OBLONG))
    lf = torch.rand(2, 3, *OBLONG.image_shape)
    swapped = _split(lf, OBLONG).transpose(2, 3)  # (B, C, Ay, Ny, Nx, Ax)
    with pytest.raises(ValueError, match=r"\(B, C, 10, 3, 12, 5\), got shape \(2, 3, 3, 10, 12, 5\)"):
        aug(swapped)
    with pytest.raises(ValueError, match=r"\(B, C, H, W\) or \(B, C, Ny, Ay, Nx, Ax\), got shape \(2, 3, 30, 12, 5\)"):
        aug(lf.view(2, 3, 30, 12, 5))
    index = maps.IndexMap.identity(2, OBLONG.hogels, OBLONG.directions)
    with pytest.raises(ValueError, match=r"or \(2, C, 10, 3, 12, 5\), got \(2, 3, 3, 10, 12, 5\)"):
        maps.gather(swapped, index)
    with pytest.raises(ValueError, match=r"hogel_major: .*\(B, C, 30, 60\).*got shape \(2, 3, 60, 30\)"):
        hogel_major(lf.transpose(2, 3), OBLONG)

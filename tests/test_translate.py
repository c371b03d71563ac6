"""lftorch.translation against the independent reference of DESIGN.md §2 (tests/reference.py)."""

import math

import numpy as np
import pytest
import torch

from lftorch import Frame, FrameTranslation, translate
from lftorch.translation import KERNELS, MODES, source_coordinates
from reference import translate_map_coordinates, translate_tensor_product

BASE = Frame(hogels=(9, 7), directions=(5, 6), fov_deg=(50, 35), size=(3.0, 2.2), z=0.0)

# (source, destination) pairs: each names what it exercises.
CASES = {
    "anisotropic": (BASE, BASE.replace(z=0.7, hogels=(6, 8), directions=(7, 4))),
    "offset-centres": (BASE.replace(center=(0.3, -0.2)),
                       BASE.replace(z=-0.5, center=(-0.1, 0.25), size=(2.5, 1.9))),
    "convergent": (BASE.replace(convergence=4.0), BASE.replace(z=0.6, convergence=4.0, hogels=(8, 6))),
    "every-parameter": (
        BASE.replace(center=(0.1, 0.05), convergence=-3.0),
        Frame(hogels=(5, 9), directions=(4, 3), fov_deg=(25, 42), size=(1.7, 2.6), z=1.3,
              center=(-0.2, 0.15), convergence=6.0),
    ),
}


def _lf(frame, batch=1, channels=2, seed=0, dtype=torch.float32):
    gen = torch.Generator().manual_seed(seed)
    return torch.rand(batch, channels, *frame.image_shape, generator=gen, dtype=torch.float64).to(dtype)


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("mode,order", [("bilinear", 1), ("nearest", 0)])
def test_matches_map_coordinates(case, mode, order, kernel):
    src, dst = CASES[case]
    lf = _lf(src)
    out, mask = translate(lf, src, dst, mode=mode, return_mask=True, kernel=kernel)
    ref, ref_mask = translate_map_coordinates(lf[0].numpy(), src, dst, dst.z - src.z, order=order)
    assert out.shape == (1, 2, *dst.image_shape) and out.dtype == torch.float32
    assert np.array_equal(mask[0, 0].numpy() == 1, ref_mask)
    assert 0.2 < ref_mask.mean() < 1.0 or case == "anisotropic"  # the band's edge is exercised
    np.testing.assert_allclose(out[0].numpy(), ref, atol=1e-4, rtol=0)


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("mode", ["nearest", "bilinear", "bicubic"])
def test_matches_tensor_product_of_1d_weights(case, mode, kernel):
    src, dst = CASES[case]
    lf = _lf(src, channels=1, seed=1)
    ref = translate_tensor_product(lf[0].numpy(), src, dst, dst.z - src.z, mode)
    np.testing.assert_allclose(translate(lf, src, dst, mode=mode, kernel=kernel)[0].numpy(), ref, atol=1e-4, rtol=0)


@pytest.mark.parametrize("mode", MODES)
def test_per_sample_dz_equals_one_translation_per_sample(mode):
    src, dst = CASES["convergent"]
    lf = _lf(src, batch=3, seed=2)
    dz = torch.tensor([0.4, -0.3, 1.1])
    out, mask = FrameTranslation(src, dst, mode=mode, return_mask=True)(lf, dz=dz)
    for b in range(3):
        one, one_mask = translate(lf[b], src, dst.replace(z=src.z + float(dz[b])), mode=mode, return_mask=True)
        torch.testing.assert_close(out[b], one, atol=1e-6, rtol=0)
        assert torch.equal(mask[b], one_mask)


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("mode", ["nearest", "bilinear", "bicubic"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.float16, torch.bfloat16])
@pytest.mark.parametrize("frame", [BASE, CASES["every-parameter"][0]])
def test_onto_itself_is_bit_exact(mode, dtype, frame, kernel):
    lf = _lf(frame, batch=2, dtype=dtype)
    out, mask = translate(lf, frame, frame, mode=mode, return_mask=True, kernel=kernel)
    assert out.dtype == dtype and torch.equal(out, lf) and bool(mask.all())


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_half_precision_keeps_dtype_and_agrees_with_float32(dtype):
    src, dst = CASES["every-parameter"]
    lf = _lf(src, dtype=dtype)
    out = translate(lf, src, dst)
    assert out.dtype == dtype
    expected = translate(lf.float(), src, dst)
    torch.testing.assert_close(out.float(), expected, atol=float(torch.finfo(dtype).eps), rtol=0)


def test_integer_shift_is_exact():
    """A shift by whole hogels lands on samples: every mode copies them exactly."""
    src = BASE
    dst = BASE.replace(center=(2 * BASE.hogel_pitch[0], -BASE.hogel_pitch[1]))
    lf = _lf(src)
    outs = [translate(lf, src, dst, mode=m) for m in ("nearest", "bilinear", "bicubic")]
    assert torch.equal(outs[0], outs[1]) and torch.equal(outs[0], outs[2])
    ref, _ = translate_map_coordinates(lf[0].numpy(), src, dst, 0.0, order=0)
    assert np.array_equal(outs[0][0].numpy(), ref.astype(np.float32))


def test_gradients_reach_lf_and_dz():
    src, dst = CASES["every-parameter"]
    src = src.replace(hogels=(4, 3), directions=(3, 2))
    dst = dst.replace(hogels=(3, 2), directions=(2, 3))
    lf = _lf(src, batch=2, channels=1, dtype=torch.float64).requires_grad_()
    dz = torch.tensor([0.31, -0.17], dtype=torch.float64, requires_grad=True)
    for mode in ("bilinear", "bicubic"):
        assert torch.autograd.gradcheck(lambda x, d: translate(x, src, dst, mode=mode, dz=d), (lf, dz))
    assert torch.autograd.gradcheck(lambda x: translate(x, src, dst, mode="nearest", dz=dz.detach()), (lf,))


def test_gradient_to_dz_is_the_derivative_of_the_translation():
    """d out / d Δz against a central difference of translations at Δz ± h."""
    src, dst = CASES["offset-centres"]
    lf = _lf(src, dtype=torch.float64)
    dz = torch.tensor([0.2], dtype=torch.float64, requires_grad=True)
    weights = torch.rand(1, 2, *dst.image_shape, dtype=torch.float64, generator=torch.Generator().manual_seed(5))
    (translate(lf, src, dst, dz=dz) * weights).sum().backward()
    h = 1e-6
    f = lambda d: float((translate(lf, src, dst, dz=torch.tensor([d], dtype=torch.float64)) * weights).sum())  # noqa
    assert dz.grad.item() == pytest.approx((f(0.2 + h) - f(0.2 - h)) / (2 * h), rel=1e-5)


def test_dz_gradient_with_dz_zero_on_same_frame():
    """Translating a frame onto itself with a Δz that requires grad still yields d/dΔz (no exact shortcut)."""
    lf = _lf(BASE, dtype=torch.float64)
    dz = torch.zeros(1, dtype=torch.float64, requires_grad=True)
    out = translate(lf, BASE, BASE, dz=dz)
    torch.testing.assert_close(out, lf)
    out.sum().backward()
    assert dz.grad is not None and torch.isfinite(dz.grad).all()


# ------------------------------------------------------------------------------------ extremes


def _ramp(frame, batch=1, dtype=torch.float32):
    """A smooth light field (a ramp over hogels plus one over directions), so that index rounding in the
    float32 grid of very wide frames shows as tiny value errors and the comparison stays tight."""
    (nx, ny), (ax, ay) = frame.hogels, frame.directions
    hx = torch.arange(nx, dtype=torch.float64) / nx
    dx = torch.arange(ax, dtype=torch.float64) / ax
    hy = torch.arange(ny, dtype=torch.float64) / ny
    dy = torch.arange(ay, dtype=torch.float64) / ay
    cols = (hx[:, None] + 0.3 * dx[None, :]).reshape(-1)
    rows = (0.5 * hy[:, None] + 0.2 * dy[None, :]).reshape(-1)
    return (rows[:, None] + cols[None, :]).to(dtype).expand(batch, 1, -1, -1).contiguous()


EXTREMES = {
    "dz-1e-12": (BASE, BASE.replace(z=1e-12)),
    "dz-1e6": (BASE, BASE.replace(z=1e6)),
    "dz-minus-1e6": (BASE, BASE.replace(z=-1e6, directions=(5, 7))),
    "fov-0.001": (BASE.replace(fov_deg=0.001), BASE.replace(fov_deg=0.001, z=200.0)),
    "fov-179.9": (BASE.replace(fov_deg=179.9), BASE.replace(fov_deg=179.9, z=1e-4)),
    "fov-179.9-to-0.001": (BASE.replace(fov_deg=179.9), BASE.replace(fov_deg=0.001, z=0.3)),
    "one-hogel": (BASE.replace(hogels=1), BASE.replace(hogels=1, z=0.2, directions=9)),
    "one-direction": (BASE.replace(directions=1), BASE.replace(directions=1, z=0.2, hogels=(12, 3))),
    "one-by-one": (BASE.replace(hogels=1, directions=1), BASE.replace(hogels=3, directions=1, z=0.4)),
    "thousands-of-hogels": (Frame(hogels=(4000, 2), directions=(3, 2), fov_deg=40, size=(100.0, 1.0)),
                            Frame(hogels=(3500, 2), directions=(2, 2), fov_deg=30, size=(90.0, 1.0), z=2.0)),
    "convergence-near-frame": (BASE.replace(convergence=1e-9), BASE.replace(convergence=1e-9, z=0.5)),
}


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("case", EXTREMES)
@pytest.mark.parametrize("mode", ["bilinear", "bicubic"])
def test_extremes_are_finite_and_match_reference(case, mode, kernel):
    src, dst = EXTREMES[case]
    lf = _ramp(src)
    out, mask = translate(lf, src, dst, mode=mode, return_mask=True, kernel=kernel)
    assert torch.isfinite(out).all() and torch.isfinite(mask).all()
    assert bool((out[mask.expand_as(out) == 0] == 0).all())
    if mode == "bilinear" and lf.numel() * dst.image_shape[0] * dst.image_shape[1] < 1e9:
        ref, ref_mask = translate_map_coordinates(lf[0].numpy(), src, dst, dst.z - src.z, order=1)
        np.testing.assert_allclose(out[0].numpy(), ref, atol=1e-4, rtol=0)
        assert np.array_equal(mask[0, 0].numpy() == 1, ref_mask)


@pytest.mark.parametrize("dz", [1e-12, 1e-6, 1e3, 1e6, -1e6, 1e30])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float16, torch.bfloat16])
def test_extreme_dz_never_gives_nan_or_inf(dz, dtype):
    src, dst = CASES["every-parameter"]
    lf = _lf(src, batch=2, dtype=dtype)
    out = translate(lf, src, dst, dz=torch.tensor([dz, -dz]))
    assert out.dtype == dtype and torch.isfinite(out).all()


def test_tiny_dz_is_nearly_the_identity():
    lf = _lf(BASE)
    out = translate(lf, BASE, BASE, dz=1e-12)
    torch.testing.assert_close(out, lf, atol=1e-6, rtol=0)


# ------------------------------------------------------------------------------------ errors


def test_wrong_shape_is_a_clear_error():
    with pytest.raises(ValueError, match=r"lf has shape \(1, 2, 42, 44\).*needs \(\.\.\., 42, 45\)"):
        translate(torch.zeros(1, 2, 42, 44), BASE, BASE)
    with pytest.raises(ValueError, match="integral image"):
        translate(torch.zeros(42, 45), BASE, BASE)
    with pytest.raises(TypeError, match="floating-point"):
        translate(torch.zeros(1, 1, 42, 45, dtype=torch.uint8), BASE, BASE)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_dz_is_a_clear_error(bad):
    with pytest.raises(ValueError, match="dz must be finite"):
        translate(_lf(BASE, batch=2), BASE, BASE, dz=torch.tensor([0.1, bad]))


def test_dz_of_wrong_shape_and_bad_mode():
    with pytest.raises(ValueError, match=r"dz must be .*shape \(2,\).*got shape \(3,\)"):
        translate(_lf(BASE, batch=2), BASE, BASE, dz=torch.zeros(3))
    with pytest.raises(ValueError, match="mode must be one of"):
        translate(_lf(BASE), BASE, BASE, mode="trilinear")
    with pytest.raises(ValueError, match="mode must be one of"):
        FrameTranslation(BASE, BASE, mode="area")


def test_unbatched_input_and_module():
    src, dst = CASES["anisotropic"]
    lf = _lf(src)
    out, mask = translate(lf[0], src, dst, return_mask=True)
    assert out.shape == (2, *dst.image_shape) and mask.shape == (1, *dst.image_shape)
    torch.testing.assert_close(out, FrameTranslation(src, dst)(lf)[0], atol=0, rtol=0)
    assert "seed" not in repr(FrameTranslation(src, dst)) and "hogels 9×7" in repr(FrameTranslation(src, dst))


# ------------------------------------------------------------------------------------ fast paths and options


@pytest.mark.parametrize("case", list(CASES) + ["fov-179.9-to-0.001", "thousands-of-hogels", "dz-minus-1e6"])
@pytest.mark.parametrize("mode", ["nearest", "bilinear", "bicubic"])
def test_cropped_fast_path_equals_the_straightforward_path(case, mode):
    src, dst = CASES.get(case) or EXTREMES[case]
    lf = _lf(src, batch=2, seed=4) if case in CASES else _ramp(src, batch=2)
    dz = torch.tensor([dst.z - src.z, 0.37 * (dst.z - src.z) + 0.05])
    fast, fast_mask = translate(lf, src, dst, mode=mode, dz=dz, return_mask=True, kernel="grid_sample")
    slow, slow_mask = translate(lf, src, dst, mode=mode, dz=dz, return_mask=True, optimize=False, kernel="grid_sample")
    torch.testing.assert_close(fast, slow, atol=2e-5, rtol=0)
    assert torch.equal(fast_mask, slow_mask)


def test_crop_reads_less_of_the_source():
    from lftorch.demo import seed_frames
    from lftorch.kernels.grid import Window

    src, dst = seed_frames(0.5)
    dz = torch.tensor([1.0], dtype=torch.float64)
    i, j = source_coordinates(src, dst, 0, dz)
    valid = torch.ones_like(i, dtype=torch.bool)
    window = Window.needed(i, j, valid, src.hogels[0], src.directions[0], margin=1)
    assert (window.i1 - window.i0) < 0.8 * src.hogels[0] and (window.j1 - window.j0) < 0.6 * src.directions[0]
    assert window.i0 <= float(i.min()) - 1 and float(i.max()) + 1 <= window.i1


def test_antialias_averages_sub_rays():
    """A box prefilter of a function linear in the ray reproduces it (the mean of symmetric sub-rays)."""
    frame = BASE.replace(hogels=(12, 10), directions=(6, 5))
    lf = _ramp(frame, dtype=torch.float64)
    out, mask = translate(lf, frame, frame, antialias=2, return_mask=True)
    assert bool(mask.all())
    views, ref = (to.reshape(1, 1, 10, 5, 12, 6)[:, :, 1:-1, 1:-1, 1:-1, 1:-1] for to in (out, lf))
    torch.testing.assert_close(views, ref, atol=1e-9, rtol=0)  # interior: no clamped sub-ray
    src, dst = CASES["every-parameter"]
    lf = _lf(src)
    fine = dst.replace(hogels=tuple(3 * n for n in dst.hogels), directions=tuple(3 * a for a in dst.directions))
    sub, sub_mask = translate(lf, src, fine, return_mask=True)
    sub = sub.reshape(1, 2, dst.hogels[1], 3, dst.directions[1], 3, dst.hogels[0], 3, dst.directions[0], 3)
    sub_mask = sub_mask.reshape(1, 1, *sub.shape[2:])
    count = sub_mask.sum(dim=(3, 5, 7, 9))
    expected = (sub.sum(dim=(3, 5, 7, 9)) / count.clamp(min=1)).reshape(1, 2, *dst.image_shape)
    got, got_mask = translate(lf, src, dst, antialias=3, return_mask=True)
    torch.testing.assert_close(got, expected, atol=1e-6, rtol=0)
    assert torch.equal(got_mask, (count > 0).float().reshape(1, 1, *dst.image_shape))
    with pytest.raises(ValueError, match="antialias must be an integer >= 1"):
        translate(lf, src, dst, antialias=0)


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("mode", ["nearest", "bilinear", "bicubic"])
def test_pass_order_and_chunking_do_not_change_results(case, mode):
    from lftorch.translation import sample_rays, source_coordinates

    src, dst = CASES[case]
    lf = _lf(src, batch=3, channels=4, seed=7)
    dz = torch.tensor([0.2, -0.4, 0.9], dtype=torch.float64)
    coords = [source_coordinates(src, dst, axis, dz) for axis in (0, 1)]
    xy, vx, vy = sample_rays(lf, src, *coords, mode, order="xy", kernel="grid_sample")
    yx, vx2, vy2 = sample_rays(lf, src, *coords, mode, order="yx", kernel="grid_sample")
    torch.testing.assert_close(xy, yx, atol=2e-5, rtol=0)
    assert torch.equal(vx, vx2) and torch.equal(vy, vy2)
    for budget in (1, 5000):  # one plane at a time; a few channels of one sample at a time
        for order in ("xy", "yx"):
            chunked = sample_rays(lf, src, *coords, mode, order=order, memory_budget=budget, kernel="grid_sample")[0]
            torch.testing.assert_close(chunked, xy if order == "xy" else yx, atol=1e-6, rtol=0)


def test_cheaper_order_follows_the_intermediate_size():
    """Few output rows but many output columns: resampling the rows first moves far less."""
    from lftorch.kernels.grid import PassSizes, Window

    wide = PassSizes(Window.full(40, 5), Window.full(40, 5), out_x=(400, 5), out_y=(4, 5), source=(40, 5, 40, 5))
    tall = PassSizes(Window.full(40, 5), Window.full(40, 5), out_x=(4, 5), out_y=(400, 5), source=(40, 5, 40, 5))
    assert wide.cost("yx") < wide.cost("xy") and tall.cost("xy") < tall.cost("yx")


def test_the_module_is_not_named_after_the_function():
    import inspect

    import lftorch
    import lftorch.translation as T

    assert inspect.ismodule(T) and T.translate is lftorch.translate and inspect.isfunction(lftorch.translate)

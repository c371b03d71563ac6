"""Depth-guided translation (issue 24) against ground truth: the analytic renderer (exact depth) and HCI antinous.

Invariants: a frame onto itself is the identity whatever the disparity (every ray sees itself); a zero disparity is
planar translation (the surface on the source plane is what planar interpolation assumes); a batch is its samples.
Accuracy: on a scene with depth the way back from a few directions beats the best planar frame, with exact and with
noisy depth.
"""

import math

import pytest
import torch
import torch.nn.functional as F
from torch import Tensor

import lftorch
from lftorch import depth_translation
from lftorch.augment import disparity as disparity_at
from lftorch.depth_translation import (MARCH_LIMIT, MARCH_SPACING, REFINE_STEPS, VISIBILITY_TOLERANCE, DepthTranslation, _edges,
                                      _ends, _fast_path, _flat, _march_count, depth_translate, ray_lines,
                                      surface_disparity, y_disparity)
from lftorch.kernels import depth as depth_kernel
from lftorch.kernels import fused
from lftorch.frame import Frame, crop_light_field
from lftorch.metrics import psnr
from lftorch.plan import plane_at_disparity, reduced_frame
from lftorch.scene import Rectangle, Scene, random_texture, render
from lftorch.translation import ray_mask
from test_data import HCI, needs_data

# A card before a wall, seen by a parallel frame: disparities +0.78 (card) and -0.97 (wall) hogels per direction.
FRAME = Frame(hogels=48, directions=9, fov_deg=40, size=6.0, z=0.0)
# The card's edges lie on the centre view's hogel boundaries (multiples of the pitch 0.125 from the frame's edge at
# -3), where a disparity map sampled at hogel centres puts them; elsewhere the map places an edge up to half a hogel
# off, and the views' pixels that close to an edge take the wrong side (a limit of any sampled depth map).
SCENE = Scene((Rectangle(-1.2, (-0.5, 0.25), (3.0, 2.5), random_texture(7, 0.9)),
               Rectangle(1.5, (0.0, 0.0), (math.inf, math.inf), random_texture(8, 0.7))))


def centre_disparity(scene: Scene, frame: Frame) -> Tensor:
    """The exact disparity ``(1, 1, Ny, Nx)`` of what each ray of ``frame``'s centre view meets first (the
    renderer's rule: nearest rectangle along the whole line)."""
    rays = []
    for axis in (0, 1):
        m = frame.affine(axis)
        i = torch.arange(frame.hogels[axis], dtype=torch.float64)
        j = (frame.directions[axis] - 1) / 2
        rays.append((m[0, 0] * i + m[0, 1] * j + m[0, 2], m[1, 0] * i + m[1, 1] * j + m[1, 2]))
    (x, tx), (y, ty) = rays
    depth = torch.full((len(y), len(x)), math.nan, dtype=torch.float64)
    for rect in sorted(scene.rectangles, key=lambda r: r.z):
        u, v = x + tx * (rect.z - frame.z) - rect.center[0], y + ty * (rect.z - frame.z) - rect.center[1]
        inside = (v.abs() <= rect.size[1] / 2)[:, None] & (u.abs() <= rect.size[0] / 2)[None, :]
        depth = torch.where(inside & depth.isnan(), rect.z, depth)
    return disparity_at(frame, depth).float()[None, None]



@pytest.fixture(scope="module")
def card():
    lf = render(SCENE, FRAME)
    kept = reduced_frame(FRAME, FRAME.z, 3)
    return lf, lftorch.translate(lf, FRAME, kept), kept, centre_disparity(SCENE, FRAME)


def test_ray_lines_are_the_disparity_convention():
    """A point of disparity u seen at centre hogel h is seen by direction j_c + k at hogel h + k·u."""
    for frame in (FRAME, Frame(hogels=(20, 16), directions=(5, 7), fov_deg=(30, 20), size=(4, 3), z=5.0,
                               convergence=0.0)):
        p, q = ray_lines(frame, torch.tensor([frame.z], dtype=torch.float64), frame, 0)
        i = torch.arange(frame.hogels[0], dtype=torch.float64)[:, None]
        k = torch.arange(frame.directions[0], dtype=torch.float64) - (frame.directions[0] - 1) / 2
        assert torch.allclose(p[0], i.expand_as(p[0]), atol=1e-9) and torch.allclose(q[0], -k.expand_as(q[0]))


def test_identity_whatever_the_disparity(card):
    lf, _, _, _ = card
    noise = torch.randn(1, 1, 48, 48, generator=torch.Generator().manual_seed(0))
    out, confidence = depth_translate(lf, FRAME, FRAME, noise, return_mask=True)
    assert torch.allclose(out, lf, atol=2e-6)
    assert float(confidence.min()) > 0.99


def test_zero_disparity_is_planar(card):
    lf, small, kept, _ = card
    for dst in (FRAME, FRAME.replace(z=0.7, hogels=40, size=5.0), FRAME.replace(fov_deg=30, directions=5)):
        planar = lftorch.translate(small, kept, dst)
        guided = depth_translate(small, kept, dst, torch.zeros(1, 1, 48, 48))
        assert torch.allclose(guided, planar, atol=1e-5), dst.describe()


def test_constant_disparity_is_the_plane_of_that_disparity():
    """A flat scene at disparity c: depth-guided with c is exact up to interpolation, planar at the source plane not."""
    z = float(plane_at_disparity(FRAME, 1.2))
    flat = Scene((Rectangle(z, (0.0, 0.0), (math.inf, math.inf), random_texture(3, 0.8)),))
    lf = render(flat, FRAME)
    kept = reduced_frame(FRAME, FRAME.z, 3)
    small = lftorch.translate(lf, FRAME, kept)
    guided = depth_translate(small, kept, FRAME, torch.full((1, 1, 48, 48), 1.2), FRAME)
    on_plane = lftorch.translate(lftorch.translate(lf, FRAME, reduced_frame(FRAME, z, 3)), reduced_frame(FRAME, z, 3),
                                 FRAME)
    cut = (slice(None), slice(9 * 6, -9 * 6), slice(9 * 6, -9 * 6))
    # the scene's own plane is the best planar frame; depth-guided reaches it (within 0.5 dB) from the capture plane
    assert psnr(guided[cut], lf[cut]) > psnr(on_plane[cut], lf[cut]) - 0.5
    assert psnr(guided[cut], lf[cut]) > psnr(lftorch.translate(small, kept, FRAME)[cut], lf[cut]) + 10


def _best_plane_psnr(lf, frame, cut):
    scores = []
    for value in torch.linspace(-2.5, 2.5, 11).tolist():
        plane = reduced_frame(frame, float(plane_at_disparity(frame, value)), 3)
        back = lftorch.translate(lftorch.translate(lf, frame, plane), plane, frame)
        scores.append(psnr(back[cut], lf[cut]))
    return max(scores)


def test_way_back_beats_the_best_plane_on_the_analytic_scene(card):
    """3 of 9 directions per axis kept at the capture plane: the depth-guided way back beats the best of 11 planes
    (the views beyond the outermost kept ones see strips no kept view sees: planar fills them, which bounds the
    gain here), and with noisy depth it still beats the capture plane."""
    lf, small, kept, disp = card
    cut = (slice(None), slice(9 * 6, -9 * 6), slice(9 * 6, -9 * 6))
    best = _best_plane_psnr(lf, FRAME, cut)
    guided = psnr(depth_translate(small, kept, FRAME, disp, FRAME)[cut], lf[cut])
    assert guided > best + 1, (guided, best)
    capture = psnr(lftorch.translate(small, kept, FRAME)[cut], lf[cut])
    noisy = disp + 0.05 * torch.randn(disp.shape, generator=torch.Generator().manual_seed(1))
    assert psnr(depth_translate(small, kept, FRAME, noisy, FRAME)[cut], lf[cut]) > capture + 2


def test_other_frames_against_the_renderer(card):
    """Onto a frame moved off the capture plane with other hogels, fov and directions: closer to the scene's own
    light field there than planar translation."""
    _, small, kept, disp = card
    dst = FRAME.replace(z=0.8, hogels=40, size=5.0, directions=7, fov_deg=34)
    truth = render(SCENE, dst)
    guided, confidence = depth_translate(small, kept, dst, disp, FRAME, return_mask=True)
    planar, has_data = lftorch.translate(small, kept, dst, return_mask=True)
    inside = (has_data > 0).expand_as(truth)
    assert psnr(guided[inside], truth[inside]) > psnr(planar[inside], truth[inside]) + 5
    assert float(confidence.mean()) > 0.9 and float(confidence.max()) <= 1


def test_source_off_the_disparity_frame(card):
    """Kept on a plane other than the disparity map's (exact samples there, from the renderer): still well above
    the planar way back from the same frame."""
    lf, _, _, disp = card
    kept = reduced_frame(FRAME, float(plane_at_disparity(FRAME, 0.5)), 3)
    there = render(SCENE, kept)
    cut = (slice(None), slice(9 * 6, -9 * 6), slice(9 * 6, -9 * 6))
    guided = psnr(depth_translate(there, kept, FRAME, disp, FRAME)[cut], lf[cut])
    assert guided > psnr(lftorch.translate(there, kept, FRAME)[cut], lf[cut]) + 2


def test_batch_with_per_sample_disparity(card):
    lf, small, kept, disp = card
    other = torch.zeros_like(disp)
    out = depth_translate(torch.stack([small, small * 0.5]), kept, FRAME, torch.cat([disp, other]), FRAME)
    assert torch.allclose(out[0], depth_translate(small, kept, FRAME, disp, FRAME), atol=1e-6)
    assert torch.allclose(out[1], depth_translate(small * 0.5, kept, FRAME, other, FRAME), atol=1e-6)
    module = DepthTranslation(kept, FRAME, FRAME)
    assert torch.equal(module(small[None], disp)[0], depth_translate(small, kept, FRAME, disp, FRAME))


def test_an_empty_batch_is_an_empty_output(card):
    """A batch of none (a DataLoader's last, filtered batch) raised from the march's length (a max over no rays)."""
    _, small, kept, disp = card
    full = depth_translate(small[None], kept, FRAME, disp, FRAME, return_mask=True)
    for needs_grad in (False, True):  # the C++ path and the torch path
        image, mask = depth_translate(small[None, :][:0].clone().requires_grad_(needs_grad), kept, FRAME, disp, FRAME,
                                      return_mask=True)
        assert image.shape == (0, *full[0].shape[1:]) and mask.shape == (0, *full[1].shape[1:])


@pytest.mark.parametrize("mode", ["bilinear", "bicubic"])
def test_gradients(mode):
    frame = Frame(hogels=6, directions=3, fov_deg=40, size=2.0)
    dst = frame.replace(directions=4, z=0.1)
    gen = torch.Generator().manual_seed(2)
    lf = torch.rand(1, 2, *frame.image_shape, dtype=torch.float64, generator=gen, requires_grad=True)
    disp = (0.3 + 0.2 * torch.rand(1, 1, 6, 6, dtype=torch.float64, generator=gen))
    assert torch.autograd.gradcheck(lambda x: depth_translate(x, frame, dst, disp, mode=mode), (lf,), fast_mode=True)
    # the disparity: a directional derivative against central differences of the whole output
    disp.requires_grad_(True)
    direction = torch.randn(disp.shape, dtype=torch.float64, generator=gen)
    out = depth_translate(lf.detach(), frame, dst, disp, mode=mode)
    weights = torch.randn(out.shape, dtype=torch.float64, generator=gen)
    (grad,) = torch.autograd.grad((out * weights).sum(), disp)
    eps = 1e-6
    f = lambda d: float((depth_translate(lf.detach(), frame, dst, d, mode=mode) * weights).sum())  # noqa: E731
    numeric = (f(disp.detach() + eps * direction) - f(disp.detach() - eps * direction)) / (2 * eps)
    assert float((grad * direction).sum()) == pytest.approx(numeric, rel=1e-3, abs=1e-6)


@pytest.mark.skipif(not depth_kernel.available(), reason="the C++ depth kernel is not built here")
def test_fast_path_agrees_with_the_torch_path():
    """The C++ kernel (no gradient needed) and the torch path (a gradient needed) give the same way back: exact and
    noisy depth, another plane, fov and directions, nearest and bicubic mode (with noisy depth the 4×4 hogels of
    many taps span an occluding edge, where the light field is read bilinearly), a frame whose axes differ (a
    y-disparity of its own) with random content in four channels (the kernel's second group of vector lanes), and
    rows of 98 and 91 rays (the kernel takes two blocks of 8 at once: a row's last pair has one block of 2 rays and
    none, or one of 8 and one of 3)."""
    frame = FRAME.replace(hogels=16, size=2.0)  # the card's middle
    kept = reduced_frame(frame, frame.z, 3)
    small = lftorch.translate(render(SCENE, frame), frame, kept)
    disp = centre_disparity(SCENE, frame)
    noisy = disp + 0.1 * torch.randn(disp.shape, generator=torch.Generator().manual_seed(4))
    moved = frame.replace(z=0.8, hogels=14, size=1.8, directions=7, fov_deg=34)
    skewed = Frame(hogels=(12, 10), directions=(3, 5), fov_deg=(30, 20), size=(4.0, 3.0), z=5.0, convergence=0.0)
    assert y_disparity(skewed) is not None
    gen = torch.Generator().manual_seed(5)
    skewed_lf = torch.rand(2, 4, *skewed.image_shape, generator=gen)
    skewed_disp = F.avg_pool2d(torch.randn(2, 1, 10, 12, generator=gen), 3, 1, 1) * 2
    assert (moved.image_shape[1], moved.replace(hogels=13).image_shape[1]) == (98, 91)
    cases = [(small, kept, frame, disp, frame, "bilinear"), (small, kept, moved, noisy, frame, "bilinear"),
             (small, kept, moved.replace(hogels=13), noisy, frame, "bilinear"),
             (small, kept, frame, noisy, frame, "nearest"),
             (small, kept, frame, disp, frame, "bicubic"), (small, kept, moved, noisy, frame, "bicubic"),
             *((skewed_lf, skewed, skewed.replace(directions=(4, 6), z=5.2), skewed_disp, skewed, mode)
               for mode in ("bilinear", "bicubic"))]
    for lf, src, dst, d, frame_d, mode in cases:
        assert _fast_path(lf, d, src)
        fast, seen = depth_translate(lf, src, dst, d, frame_d, mode=mode, return_mask=True)
        slow, slow_seen = depth_translate(lf.clone().requires_grad_(), src, dst, d, frame_d, mode=mode,
                                          return_mask=True)
        assert torch.allclose(fast, slow, atol=1e-6) and torch.allclose(seen, slow_seen, atol=1e-6), dst.describe()
        assert float(seen.mean()) > 0.5  # the taps see their points: the sums compared are not the planar fill


def test_the_torch_path_in_blocks_of_rows_seeds_as_the_whole_frame(monkeypatch):
    """The torch path runs the destination's rows in blocks (memory); its seeds come from the whole frame's splat,
    whose 3×3 neighbourhoods cross the blocks, so blocks of 5 rows (not whole hogels of 9 directions) give the
    kernel's way back, on a corner of the card (edges) with noisy depth."""
    kept = reduced_frame(SMALL, SMALL.z, 3)
    small = lftorch.translate(render(SCENE, SMALL), SMALL, kept)
    disp = centre_disparity(SCENE, SMALL)
    noisy = disp + 0.1 * torch.randn(disp.shape, generator=torch.Generator().manual_seed(6))
    fast = depth_translate(small, kept, SMALL, noisy)
    monkeypatch.setattr(depth_translation, "_RAYS_PER_CHUNK", 5 * SMALL.image_shape[1])
    blocks = depth_translate(small.clone().requires_grad_(), kept, SMALL, noisy)
    assert torch.allclose(fast, blocks, atol=1e-6)


def surfaces(d: Tensor, rays: Frame, frame_d: Frame, seeded: bool, fast: bool, count: int | None = None) -> Tensor:
    """The surface each ray of ``rays`` (at its own z) meets on the map ``d`` of ``frame_d``, ``(B, R, K)``: seeded
    by the splat or marched only, on the C++ kernel or the torch path (its march of ``count`` samples, by default
    the fewest that keep the spacing)."""
    z = torch.full((d.shape[0],), rays.z, dtype=torch.float64)
    lines = [_flat(ray_lines(rays, z, frame_d, axis)) for axis in (0, 1)]
    to_y = y_disparity(frame_d)
    (a, b, _), (c, e, _), _ = frame_d.affine(0).tolist()
    nearer = 1.0 if a * e - b * c > 0 else -1.0
    count = _march_count(*lines, _ends(d, nearer), to_y, MARCH_SPACING) if count is None else count
    directions = rays.directions if seeded else None
    if fast:
        state = depth_kernel.Surface(d, _edges(d), _ends(d, nearer), REFINE_STEPS, VISIBILITY_TOLERANCE, nearer, to_y)
        return depth_kernel.surface(state, *lines, count, directions)
    return surface_disparity(d, *lines, to_y, nearer, count=count, directions=directions)


SMALL = FRAME.replace(hogels=16, size=2.0, center=(1.0, 1.5))  # a corner of the card: two edges, the wall around


def _surface_cases():
    """(map, rays, disparity frame): the card exact and noisy onto itself, onto another plane, hogels, fov and
    directions and onto the kept 3×3; the card seen with its directions flipped (a larger disparity farther: nearer
    = -1); a frame whose axes differ (a y-disparity of its own), a batch of two."""
    disp = centre_disparity(SCENE, SMALL)
    noisy = disp + 0.1 * torch.randn(disp.shape, generator=torch.Generator().manual_seed(4))
    moved = SMALL.replace(z=0.8, hogels=14, size=1.8, directions=7, fov_deg=34)
    flipped = moved.replace(flip_directions=(True, True))
    skewed = Frame(hogels=(12, 10), directions=(3, 5), fov_deg=(30, 20), size=(4.0, 3.0), z=5.0, convergence=0.0)
    skewed_disp = F.avg_pool2d(torch.randn(2, 1, 10, 12, generator=torch.Generator().manual_seed(5)), 3, 1, 1) * 2
    return [(disp, SMALL, SMALL), (noisy, SMALL, SMALL), (disp, moved, SMALL), (noisy, moved, SMALL),
            (disp, reduced_frame(SMALL, SMALL.z, 3), SMALL), (centre_disparity(SCENE, flipped), flipped, flipped),
            (skewed_disp, skewed.replace(directions=(4, 6), z=5.2), skewed)]


def test_the_edges_box_maximum_is_max_pool():
    """_edges' 3×3 maximum (element-wise maxima of shifted maps) is F.max_pool2d's, the -inf border included, on maps
    with plateaus, ties of +0 and -0 and a batch; and the edges are the max_pool2d formulation's."""
    gen = torch.Generator().manual_seed(4)
    d = torch.randn(3, 1, 17, 23, generator=gen).round(decimals=1)
    d[0, :, 4:9] = 0.0
    d[1, 0, ::2, ::3] = -0.0
    d[2, 0, :, 7:] = 0.7  # an occluding edge along a column
    for values in (d, -d, d[:, :, :1], d[:, :, :, :2]):
        assert torch.equal(depth_translation._box_maximum(values), F.max_pool2d(values, 3, 1, 1))
        pooled = (F.max_pool2d(values, 3, 1, 1) + F.max_pool2d(-values, 3, 1, 1)) > 2 * VISIBILITY_TOLERANCE
        assert torch.equal(_edges(values), pooled.to(values.dtype))
    assert _edges(d)[2, 0, :, 6:8].all() and not _edges(d)[2, 0, :, 9:].any()


def test_the_splat_seed_finds_the_surface_the_march_finds():
    """Seeded by the map splatted onto each direction, a ray lands where the march lands: on exact depth every ray
    (the card and the wall, the renderer's surfaces), on noisy depth as close to the exact surface as the march
    (rms); and the seed does the work: on a slanted plane, with a march of a single sample (which finds next to
    nothing), the seeded rays still meet the surface (within the two fixed-point steps' 0.01) on the view."""
    for d, rays, frame_d in _surface_cases()[:6]:
        exact = surfaces(centre_disparity(SCENE, frame_d), rays, frame_d, seeded=False, fast=False)
        marched, seeded = (surfaces(d, rays, frame_d, seeded=s, fast=False) for s in (False, True))
        if torch.equal(d, centre_disparity(SCENE, frame_d)):
            assert torch.equal(seeded, marched), rays.describe()
            # U(h) = -0.5 + h/15 along x: the ray h = p + q·u meets it at u = (p/15 - 0.5)/(1 - q/15)
            slant = torch.linspace(-0.5, 0.5, 16).expand(1, 1, 16, 16)
            (p, q), (py, qy) = (_flat(ray_lines(rays, torch.tensor([rays.z], dtype=torch.float64), frame_d, axis))
                                for axis in (0, 1))
            meets = ((p / 15 - 0.5) / (1 - q / 15)).float()[:, None]

            def on_view(p, q):  # between the map's ends: not the view's edge continued (what the march reads there)
                return ((p[..., None] + q[..., None] * torch.tensor([-0.5, 0.5], dtype=p.dtype)) - 7.5).abs().amax(-1) \
                    <= 7.5

            inside = on_view(p, q)[:, None, :] & on_view(py, qy)[:, :, None]
            assert float(inside.float().mean()) > 0.4
            for seeded in (True, False):
                alone = surfaces(slant, rays, frame_d, seeded=seeded, fast=False, count=1)
                share = float(((alone - meets).abs() < 0.01)[inside].float().mean())
                assert share > 0.95 if seeded else share < 0.25, (rays.describe(), seeded, share)
        else:
            def rms(u):
                return float((u - exact).square().mean().sqrt())
            assert rms(seeded) < 1.05 * rms(marched), rays.describe()
            assert float(((seeded - marched).abs() < 1e-3).float().mean()) > 0.75, rays.describe()


@pytest.mark.skipif(not depth_kernel.available(), reason="the C++ depth kernel is not built here")
def test_the_kernels_splat_seed_agrees_with_the_torch_path():
    """The C++ kernel's seeded surface (the splat, the seed's check, the fixed point, the march where it fails) is
    the torch path's, on every case and an empty batch; the door refuses directions that do not divide the rays, and
    writes into a given output (a channel of a stack) as into a fresh one."""
    for d, rays, frame_d in _surface_cases():
        for seeded in (False, True):
            fast, slow = (surfaces(d, rays, frame_d, seeded=seeded, fast=f) for f in (True, False))
            assert torch.allclose(fast, slow, atol=1e-6), (rays.describe(), seeded)
    d, rays, frame_d = _surface_cases()[2]
    assert surfaces(d[:0], rays, frame_d, seeded=True, fast=True, count=1).shape == (0, *rays.image_shape)
    state = depth_kernel.Surface(d, _edges(d), _ends(d, 1.0), REFINE_STEPS, VISIBILITY_TOLERANCE, 1.0, None)
    lines = (torch.zeros(1, 12), torch.ones(1, 12))
    for bad in ((5, 3), (3, 0), (0, 3), (3.0, 3)):
        with pytest.raises(ValueError, match="directions must be None or two positive integers dividing"):
            depth_kernel.surface(state, lines, lines, 4, bad)
    # written into a channel of a stack (each sample contiguous, samples apart), as into a fresh output, seeded or
    # marched; the channels around it untouched; an output of another dtype, not contiguous per sample or whose samples
    # overlap refused
    d, rays, frame_d = _surface_cases()[-1]  # a batch of two
    state = depth_kernel.Surface(d, _edges(d), _ends(d, 1.0), REFINE_STEPS, VISIBILITY_TOLERANCE, 1.0,
                                 y_disparity(frame_d))
    z = torch.full((2,), rays.z, dtype=torch.float64)
    lines = [_flat(ray_lines(rays, z, frame_d, axis)) for axis in (0, 1)]
    for directions in (rays.directions, None):
        stack = torch.full((2, 3, *rays.image_shape), 7.0)
        out = depth_kernel.surface(state, *lines, 9, directions, out=stack[:, 1])
        assert out.data_ptr() == stack[:, 1].data_ptr() and (stack[:, ::2] == 7).all()
        assert torch.equal(stack[:, 1], depth_kernel.surface(state, *lines, 9, directions))
    rows, cols = rays.image_shape
    for bad in (torch.zeros(2, rows, cols, dtype=torch.float64), torch.zeros(2, cols, rows).transpose(1, 2),
                torch.zeros(1, rows, cols).expand(2, -1, -1)):  # (the last: both samples in the same memory)
        with pytest.raises(ValueError, match="out must be float32 with each sample contiguous"):
            depth_kernel.surface(state, *lines, 9, rays.directions, out=bad)


@pytest.mark.skipif(not depth_kernel.available(), reason="the C++ depth kernel is not built here")
def test_a_wild_disparity_range_is_marched_in_at_most_march_limit_samples():
    """A map with one wild value (4000 hogels per direction) would need a march of some 8000 samples a hogel apart;
    it takes MARCH_LIMIT, wider apart, and the kernel's marched surfaces are still the torch path's. Below the limit
    the count is the spacing's (the card's)."""
    frame = Frame(hogels=8, directions=3, fov_deg=20, size=2.0)
    d = F.avg_pool2d(torch.randn(1, 1, 8, 8, generator=torch.Generator().manual_seed(3)), 3, 1, 1)
    d[0, 0, 5, 2] = 4000.0
    z = torch.tensor([frame.z], dtype=torch.float64)
    lines = [_flat(ray_lines(frame, z, frame, axis)) for axis in (0, 1)]
    near, far = _ends(d, 1.0)
    assert float((near - far).amax()) * float(lines[0][1].abs().amax()) / MARCH_SPACING > MARCH_LIMIT
    assert _march_count(*lines, (near, far), None, MARCH_SPACING) == MARCH_LIMIT
    slow = surfaces(d, frame, frame, seeded=False, fast=False)
    assert torch.allclose(surfaces(d, frame, frame, seeded=False, fast=True), slow, atol=1e-6)
    card = centre_disparity(SCENE, SMALL)
    lines = [_flat(ray_lines(SMALL, torch.tensor([0.0], dtype=torch.float64), SMALL, axis)) for axis in (0, 1)]
    span = float((card.amax() - card.amin()) * lines[0][1].abs().amax())
    assert _march_count(*lines, _ends(card, 1.0), None, MARCH_SPACING) == 1 + math.ceil(span / MARCH_SPACING)


@pytest.mark.skipif(not depth_kernel.available(), reason="the C++ depth kernel is not built here")
def test_the_kernels_march_bound_over_many_tiles_is_the_torch_path_s():
    """The kernel starts each march after the samples nearer than the nearest disparity under the ray's box of
    16×16-hogel tiles, read from runs of 2^j × 2^i tiles (four per box): on a map of 5 × 4 tiles (the last ones cut
    short), its range wide enough that the boxes span two or three tiles, its marched and seeded surfaces are the
    torch path's (tile runs that missed a tile would start marches past their surface)."""
    frame = Frame(hogels=(72, 52), directions=3, fov_deg=30, size=(7.2, 5.2))
    d = F.avg_pool2d(torch.randn(1, 1, 52, 72, generator=torch.Generator().manual_seed(11)), 5, 1, 2) * 24
    lines = [_flat(ray_lines(frame, torch.tensor([frame.z], dtype=torch.float64), frame, a))[1] for a in (0, 1)]
    # the widest boxes (the segment and a hogel each side) wider than two tiles: they span three in x
    assert float(d.amax() - d.amin()) * float(lines[0].abs().amax()) + 2 > 2 * 16
    for seeded in (False, True):
        fast, slow = (surfaces(d, frame, frame, seeded=seeded, fast=f) for f in (True, False))
        assert torch.allclose(fast, slow, atol=1e-6), seeded


@pytest.mark.skipif(not depth_kernel.available(), reason="the C++ depth kernel is not built here")
def test_the_kernels_surfaces_are_the_same_bits_on_any_number_of_threads():
    """The kernel's threads take rows and the splat's directions in blocks (in groups of direction rows sized to the
    threads: from one row to all of them, a last group shorter): every count gives one thread's bits, on a batch of
    two."""
    d, rays, frame_d = _surface_cases()[-1]  # 4×6 directions of a skewed frame with a y-disparity of its own
    cases = [(d, rays, frame_d), (d, rays.replace(directions=(3, 5)), frame_d)]
    threads = torch.get_num_threads()
    try:
        for d, rays, frame_d in cases:
            results = []
            for n in (1, 2, 3, 5):
                torch.set_num_threads(n)
                results.append(surfaces(d, rays, frame_d, seeded=True, fast=True))
            assert all(torch.equal(r.view(torch.int32), results[0].view(torch.int32)) for r in results), \
                rays.describe()
    finally:
        torch.set_num_threads(threads)


@pytest.mark.skipif(not depth_kernel.available(), reason="the C++ depth kernel is not built here")
def test_the_guided_door_checks_the_surfaces_and_writes_in_place_as_into_fresh_outputs(card, monkeypatch):
    """depth_translate hands the kernel its planar translation to write over (in_place) and, without return_mask,
    asks for no confidence: the same way back as into fresh outputs, in planar's own memory; the door refuses
    surfaces of another shape, dtype or layout, and validity vectors of another shape, by name."""
    _, small, kept, disp = card
    dst = FRAME.replace(z=0.8, hogels=40, size=5.0, directions=7, fov_deg=34)  # 280 columns: a partial block of rays
    real, seen = depth_kernel.guided, []

    def compared(state, lines_x, lines_y, u, stack, *args, in_place=False, confidence=True):
        fresh = real(state, lines_x, lines_y, u, stack, *args)
        planar, (valid_x, valid_y) = args[5], args[6]
        for bad, match in ((u[:, :-1], r"surface_u must be a CPU tensor of shape"), (u.double(), "float32"),
                           (u.transpose(1, 2).contiguous().transpose(1, 2), "not contiguous")):
            with pytest.raises(ValueError, match=match):
                real(state, lines_x, lines_y, bad, stack, *args)
        with pytest.raises(ValueError, match=r"valid must be a CPU tensor of shape \(1, 280\)"):
            real(state, lines_x, lines_y, u, stack, *args[:6], (valid_x[:, 1:], valid_y), *args[7:])
        assert in_place and not confidence
        placed = real(state, lines_x, lines_y, u, stack, *args, in_place=True, confidence=False)
        assert placed[0].data_ptr() == planar.data_ptr() and placed[1] is None
        assert torch.equal(placed[0], fresh[0])
        seen.append(float(fresh[1].mean()))
        return placed

    monkeypatch.setattr(depth_kernel, "guided", compared)
    depth_translate(small, kept, dst, disp, FRAME)
    assert len(seen) == 1 and seen[0] > 0.5  # the taps see their points: not only the planar fill


def test_the_planar_fill_s_validity_is_translate_s_mask(card):
    """depth_translate blends the planar translation in where it has data, from the validity of each axis (the
    kernel makes each ray's from the two, the torch path their outer product): translate's own mask, on both of its
    kernels, for a frame that sees beyond the source and one inside it."""
    _, _, kept, _ = card
    kernels = ("grid_sample", "fused") if fused.available() else ("grid_sample",)
    lf = torch.rand(2, 1, *kept.image_shape, generator=torch.Generator().manual_seed(3))
    for dst, partial in ((FRAME.replace(z=0.8, size=9.0, fov_deg=60), True), (FRAME, False)):
        _, valid = depth_translation._planar_directions(kept, dst, torch.full((2,), dst.z - kept.z,
                                                                               dtype=torch.float64))
        has_data = ray_mask(*valid)
        assert bool((~has_data).any()) == partial and bool(has_data.any())
        for kernel in kernels:
            _, mask = lftorch.translate(lf, kept, dst, return_mask=True, kernel=kernel)
            assert torch.equal(has_data, mask.bool()), (dst.describe(), kernel)


def test_a_source_beyond_the_kernel_s_32_bit_offsets_takes_the_torch_path():
    """The kernel's offsets into a group of four channels of a sample's laid-out source are int32: 4 floats per ray,
    each row of a view 3 hogels longer (its padding), up to 2³¹ − 1 whatever the channels; beyond, depth_translate
    does not take the fast path."""
    assert depth_kernel.takes((2**14 - 3, 2**15 - 1), (1, 1)) and not depth_kernel.takes((2**14 - 3, 2**15), (1, 1))
    assert not depth_kernel.takes((2**14 - 2, 2**15 - 1), (1, 1))  # (which would fit without the padding)
    assert depth_kernel.takes((2**13 - 3, 2**14 - 1), (2, 2)) and not depth_kernel.takes((2**13 - 3, 2**14), (2, 2))
    disp = torch.zeros(1, 1, 4, 4)
    for hogels, fast in (((2**14 - 3, 2**15 - 1), depth_kernel.available()), ((2**14 - 3, 2**15), False)):
        src = Frame(hogels=hogels, directions=1, fov_deg=20, size=(1.0, 1.0))
        for channels in (3, 4):
            assert _fast_path(torch.zeros(()).expand(1, channels, hogels[1], hogels[0]), disp, src) == fast


@pytest.mark.skipif(not depth_kernel.available(), reason="the C++ depth kernel is not built here")
@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_a_non_finite_pixel_reaches_the_same_rays_on_both_paths(monkeypatch, bad):
    """The torch path added its taps of weight 0 as 0·value: a NaN or inf pixel made NaN of 38 rays that never
    read it, where the C++ kernel (which skips those taps) had 17. The planar fill is the same on both paths here
    (no gradient needed), so the paths differ only in the way back."""
    src = Frame(hogels=16, directions=3, fov_deg=20, size=4.0)
    dst = src.replace(directions=5, z=0.2)
    gen = torch.Generator().manual_seed(0)
    clean = torch.rand(1, 3, *src.image_shape, generator=gen)
    disp = torch.rand(1, 1, 16, 16, generator=gen) - 0.5
    lf = clean.clone()
    lf[0, 0, 20, 20] = bad
    fast, reference = depth_translate(lf, src, dst, disp), depth_translate(clean, src, dst, disp)
    monkeypatch.setattr(lftorch.depth_translation, "_fast_path", lambda *args: False)
    slow = depth_translate(lf, src, dst, disp)
    finite = torch.isfinite(fast)
    assert torch.equal(finite, torch.isfinite(slow)) and torch.equal(fast.isnan(), slow.isnan())
    assert 0 < int((~finite).sum()) < 40 and torch.equal(fast[finite], reference[finite])
    assert torch.allclose(fast[finite], slow[finite], atol=1e-6)


def test_bad_inputs_are_named(card):
    _, small, kept, disp = card
    with pytest.raises(ValueError, match=r"disparity must be \(B, 1, 48, 48\)"):
        depth_translate(small, kept, FRAME, disp[..., :40], FRAME)
    with pytest.raises(ValueError, match="non-finite"):
        depth_translate(small, kept, FRAME, torch.full_like(disp, math.nan), FRAME)
    with pytest.raises(ValueError, match="mode must be one of"):
        depth_translate(small, kept, FRAME, disp, FRAME, mode="cubic")
    with pytest.raises(TypeError, match="disparity must be a torch.Tensor"):
        depth_translate(small, kept, FRAME, disp.numpy(), FRAME)
    with pytest.raises(ValueError, match="lf has shape"):
        depth_translate(small[:, :-1], kept, FRAME, disp, FRAME)
    with pytest.raises(ValueError, match=r"B = 2 or 1"):
        depth_translate(torch.stack([small] * 2), kept, FRAME, torch.cat([disp] * 3), FRAME)
    with pytest.raises(ValueError, match=r"\(B = 1\): the centre view"):  # not "B = 1 or 1"
        depth_translate(small[None], kept, FRAME, torch.cat([disp] * 2), FRAME)


@needs_data
def test_antinous_way_back_beats_the_best_plane():
    """A crop of antinous (128×128 hogels, all 81 cameras), kept on 3×3 directions at the capture plane, brought
    back with HCI's ground-truth disparity: well above the best of a sweep of planes, and still above it with
    noisy disparity (σ = 0.1)."""
    from lftorch.data import read_hci, read_pfm

    lf, frame = read_hci(HCI)
    gt = read_pfm(HCI / "gt_disp_lowres.pfm")
    window = (128, 256, 32, 160)  # the left of the head: hair, its silhouette against the wall
    lf, frame = crop_light_field(lf, frame, hogels=window)
    disp = gt[window[2]:window[3], window[0]:window[1]][None, None]
    kept = reduced_frame(frame, frame.z, 3)
    small = lftorch.translate(lf, frame, kept)
    cut = (slice(None), slice(9 * 16, -9 * 16), slice(9 * 16, -9 * 16))
    best = _best_plane_psnr(lf, frame, cut)
    guided = psnr(depth_translate(small, kept, frame, disp, frame)[cut], lf[cut])
    assert guided > best + 10, (guided, best)
    noisy = disp + 0.1 * torch.randn(disp.shape, generator=torch.Generator().manual_seed(3))
    assert psnr(depth_translate(small, kept, frame, noisy, frame)[cut], lf[cut]) > best + 9.5


def test_planning_with_depth_returns_the_fewest_directions(card):
    """frame_for_light_field(..., psnr=, disparity=): the count it returns reaches the target with a depth-guided
    round trip and one fewer does not; without depth the same target needs more directions at the capture plane."""
    from lftorch.plan import frame_for_light_field
    from lftorch.roundtrip import round_trip_psnr

    lf, _, _, disp = card
    def score(n, d):
        return round_trip_psnr(lf, FRAME, reduced_frame(FRAME, FRAME.z, n), border=6, disparity=d)

    target = score(3, disp) - 0.5
    planned = frame_for_light_field(lf, FRAME, psnr=target, disparity=disp, border=6)
    count = planned.directions[0]
    assert planned.z == FRAME.z and planned.directions == (count, count)
    assert score(count, disp) >= target and (count == 1 or score(count - 1, disp) < target)
    assert score(count, None) < target  # the planar way back from as few directions at this plane falls short
    with pytest.raises(ValueError, match="disparity= plans the fewest directions for a psnr= target"):
        frame_for_light_field(lf, FRAME, directions=3, disparity=disp)


def test_show_sweeps_a_depth_guided_reconstruction(tmp_path, capsys):
    from lftorch import io
    from lftorch.cli import main
    from lftorch.data import write_pfm

    frame = FRAME.replace(hogels=16, size=2.0)
    lf = render(SCENE, frame)
    kept = reduced_frame(frame, frame.z, 3)
    io.write_light_field(tmp_path / "dense.exr", lf, frame)
    io.write_light_field(tmp_path / "kept.exr", lftorch.translate(lf, frame, kept), kept)
    write_pfm(tmp_path / "disp.pfm", centre_disparity(SCENE, frame)[0, 0])
    inputs = [str(tmp_path / "dense.exr"), str(tmp_path / "kept.exr")]
    out = tmp_path / "sheet.png"
    assert main(["show", *inputs, "--disparity", str(tmp_path / "disp.pfm"), "-o", str(out), "--views", "3"]) == 0
    sheet = io.read_image(out)
    assert sheet.shape[-1] == 3 * 16 + 2 * 4  # three light fields side by side: dense, kept, kept brought back
    write_pfm(tmp_path / "small.pfm", torch.zeros(8, 8))
    assert main(["show", *inputs, "--disparity", str(tmp_path / "small.pfm"), "-o", str(out)]) != 0
    assert "small.pfm: a disparity map of (8, 8) pixels" in capsys.readouterr().err
    # every mode translate takes has a depth-guided way back
    assert main(["show", *inputs, "--disparity", str(tmp_path / "disp.pfm"), "--mode", "bicubic", "-o", str(out)]) == 0

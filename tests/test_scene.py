"""The ground-truth renderer against brute force, and the accuracy it lets us measure; metrics."""

import math

import numpy as np
import pytest
import torch

from lftorch import Frame, translate
from lftorch.demo import seed_frames
from lftorch.metrics import difference_image, mse, psnr
from lftorch.scene import Rectangle, Scene, demo_scene, random_texture, render
from reference import pixel_rays


def _brute_force(scene: Scene, frame: Frame) -> np.ndarray:
    """Every ray on its own: walk the rectangles from the viewer's side and take the first hit."""
    (nx, ny), (ax, ay) = frame.hogels, frame.directions
    x, tx = pixel_rays(frame, 0)
    y, ty = pixel_rays(frame, 1)
    out = np.zeros((scene.channels, ny * ay, nx * ax))
    for hy in range(ny):
        for a_y in range(ay):
            for hx in range(nx):
                for a_x in range(ax):
                    colour = np.array(scene.background, dtype=float)
                    for rect in sorted(scene.rectangles, key=lambda r: r.z):
                        u = x[hx, a_x] + tx[hx, a_x] * (rect.z - frame.z) - rect.center[0]
                        v = y[hy, a_y] + ty[hy, a_y] * (rect.z - frame.z) - rect.center[1]
                        if abs(u) <= rect.size[0] / 2 and abs(v) <= rect.size[1] / 2:
                            colour = rect.texture(torch.tensor(u), torch.tensor(v)).numpy()
                            break
                    out[:, hy * ay + a_y, hx * ax + a_x] = colour
    return out


def test_render_matches_brute_force():
    scene = Scene((
        Rectangle(0.5, (0.2, -0.1), (0.8, 0.6), random_texture(1, 3.0)),
        Rectangle(-0.4, (-0.3, 0.2), (0.7, 0.9), random_texture(2, 2.0)),  # behind the viewer's side of z
        Rectangle(2.0, (0.0, 0.0), (3.0, 2.0), random_texture(3, 1.0)),
    ), background=(0.1, 0.2, 0.3))
    frame = Frame(hogels=(6, 5), directions=(4, 3), fov_deg=(50, 40), size=(2.0, 1.6), z=0.1,
                  center=(0.05, 0.0), convergence=3.0)
    got = render(scene, frame, rows_per_chunk=4).numpy()
    want = _brute_force(scene, frame)
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert len({tuple(np.round(got[:, r, c], 6)) for r in range(15) for c in range(24)}) > 100  # not flat


def test_render_is_the_same_light_field_on_every_frame():
    """Rays are lines: rendering at a moved frame equals translating onto it exactly where the moved
    frame's rays coincide with the source's (Δz·Δt = pitch on both axes, odd direction counts)."""
    src = Frame(hogels=(8, 6), directions=(5, 5), fov_deg=40, size=(2.0, 1.5))
    assert src.hogel_pitch[0] == src.hogel_pitch[1]
    dst = src.replace(z=src.hogel_pitch[0] / src.angular_step[0])
    scene = demo_scene()
    moved, mask = translate(render(scene, src), src, dst, return_mask=True)
    truth = render(scene, dst)
    assert 0.3 < float(mask.mean()) < 1
    np.testing.assert_allclose((moved * mask).numpy(), (truth * mask).numpy(), atol=1e-5)


def test_accuracy_improves_with_denser_capture():
    """Interpolation error falls as the source frame samples the same rays more densely."""
    _, dst = seed_frames(0.25)
    scene = demo_scene()
    truth = render(scene, dst)
    scores = []
    for scale in (0.15, 0.3, 0.6):
        src, _ = seed_frames(scale)
        scores.append(psnr(translate(render(scene, src), src, dst), truth))
    assert scores[0] + 2 < scores[1] and scores[1] + 2 < scores[2], scores


def test_metrics():
    a = torch.tensor([[0.0, 0.5], [1.0, 0.25]])
    b = torch.tensor([[0.0, 0.25], [0.5, 0.25]])
    assert mse(a, b) == pytest.approx((0.0625 + 0.25) / 4)
    assert psnr(a, b) == pytest.approx(10 * math.log10(1 / ((0.0625 + 0.25) / 4)))
    mask = torch.tensor([[1.0, 1.0], [0.0, 1.0]])
    assert mse(a, b, mask) == pytest.approx(0.0625 / 3)
    assert psnr(a, a) == math.inf
    assert torch.equal(difference_image(a, b, gain=2.0), torch.tensor([[0.0, 0.5], [1.0, 0.0]]))
    with pytest.raises(ValueError, match="differ in shape"):
        mse(a, b[0])
    with pytest.raises(ValueError, match="mask selects no element"):
        mse(a, b, torch.zeros(2, 2))

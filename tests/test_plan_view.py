"""Frame planning (DESIGN.md §6) and the display simulator against the ground-truth renderer."""

import math

import pytest
import torch

from lftorch import Frame, io, translate, view
from lftorch.cli import main
from lftorch.demo import deep_scene, run_planning_demo
from lftorch.metrics import psnr
from lftorch.layout import to_views
from lftorch.plan import (depth_of_field, depth_range, frame_for_depth, frame_for_depth_map, frame_for_disparity,
                          frame_for_light_field, frame_for_scene, reduced_frame)
from lftorch.scene import demo_scene, render, render_view
from test_data import HCI, needs_data

CAPTURE = Frame(hogels=(100, 80), directions=48, fov_deg=(40, 30), size=(10, 8), z=0.0)


def test_frame_for_depth_is_the_design_formula():
    planned = frame_for_depth(CAPTURE, 4.0, 6.0)
    assert planned.z == 5.0 and planned.hogels == CAPTURE.hogels and planned.size == CAPTURE.size
    assert planned.directions == (math.ceil(2 * math.tan(math.radians(20)) / 0.1),
                                  math.ceil(2 * math.tan(math.radians(15)) / 0.1))
    near, far = planned.depth_of_field
    assert near <= 4.0 and far >= 6.0  # the planned frame's depth of field covers the scene ...
    fewer = planned.replace(directions=tuple(a - 1 for a in planned.directions))
    assert fewer.depth_of_field[0] > 4.0  # ... and one direction fewer would not
    assert frame_for_depth(CAPTURE, 2.0, 2.0).directions == (1, 1)
    with pytest.raises(ValueError, match="z_near <= z_far"):
        frame_for_depth(CAPTURE, 3.0, 1.0)


def test_planner_on_analytic_scenes():
    scene = deep_scene()
    assert frame_for_scene(CAPTURE, scene) == frame_for_depth(CAPTURE, 4.0, 6.0)
    assert frame_for_scene(CAPTURE, demo_scene()).z == pytest.approx((0.4 + 4.0) / 2)


def test_depth_map_range_is_robust():
    depth = torch.full((100, 100), 5.0)
    depth[:50] = 3.0
    depth[0, 0], depth[0, 1], depth[0, 2] = 1e6, float("nan"), float("inf")
    assert depth_range(depth, (1, 99)) == pytest.approx((3.0, 5.0))
    assert frame_for_depth_map(CAPTURE, depth).z == pytest.approx(4.0)


@needs_data
def test_planner_on_the_hci_disparity_map():
    """A camera array converges on its cameras: the planned plane is the middle of the disparity range (of inverse
    depth), not of depth, and its directions stay on the cameras."""
    from lftorch.augment import disparity as frame_disparity
    from lftorch.data import hci_disparity_to_depth, hci_frame, read_hci_parameters, read_pfm

    params = read_hci_parameters(HCI / "parameters.cfg")
    frame = hci_frame(params)
    disparity = read_pfm(HCI / "gt_disp_lowres.pfm")
    planned = frame_for_disparity(frame, disparity, params)
    lo, hi = torch.quantile(disparity.double().flatten(), torch.tensor([0.99, 0.01], dtype=torch.float64))
    near, far = hci_disparity_to_depth(torch.stack([lo, hi]), params).tolist()  # larger disparity = nearer
    # the frame's disparity is the benchmark's, so the plane's disparity is the middle of the map's range
    assert float(frame_disparity(frame, near)) == pytest.approx(float(lo), abs=1e-9)
    assert float(frame_disparity(frame, planned.z)) == pytest.approx(float(lo + hi) / 2, abs=1e-9)
    assert planned.z < (near + far) / 2  # nearer than the middle of the depth range
    assert float(frame_disparity(planned, near)) == pytest.approx(-float(frame_disparity(planned, far)))
    dof = depth_of_field(planned)
    assert dof[0] <= near and dof[1] >= far
    assert depth_of_field(planned.replace(directions=tuple(a - 1 for a in planned.directions)))[0] > near
    # the fan stays on the cameras: the outermost directions span the same aperture on the cameras' plane
    aperture = lambda f: math.tan(math.radians(f.fov_deg[0]) / 2) * (f.z - f.convergence_z[0])  # noqa: E731
    assert aperture(planned) == pytest.approx(aperture(frame))
    # In the benchmark's own units: a disparity range Δd (pixels per camera step) needs A ≈ (A_capture / 2)·Δd
    # directions; antinous spans ~6 px, more than its 9 cameras resolve.
    assert planned.directions[0] == pytest.approx(frame.directions[0] / 2 * float(lo - hi), rel=0.1)
    assert planned.directions[0] > frame.directions[0]


def test_plan_command(tmp_path, capsys):
    CAPTURE.save(tmp_path / "a.json")
    assert main(["plan", "--frame", str(tmp_path / "a.json"), "--near", "4", "--far", "6", "-o",
                 str(tmp_path / "b.json")]) == 0
    out = capsys.readouterr().out
    before, after = 100 * 80 * 48 * 48, 100 * 80 * 8 * 6  # 8×6 directions: see the formula test above
    assert f"{before:,} -> {after:,} ({before / after:.1f}× fewer)" in out
    assert Frame.load(tmp_path / "b.json") == frame_for_depth(CAPTURE, 4.0, 6.0)


# --------------------------------------------------------------------------- display simulator

EYES = [(0.0, 0.0, -20.0), (1.2, -0.6, -18.0)]


@pytest.mark.parametrize("eye", EYES)
def test_view_of_a_rendered_light_field_matches_the_scene(eye):
    """A dense light field of the scene, viewed, matches the scene viewed directly (up to interpolation)."""
    scene = deep_scene()
    frame = frame_for_scene(CAPTURE.replace(hogels=150, size=10, fov_deg=40), scene).replace(directions=16)
    lf = render(scene, frame)
    out, mask = view.render(lf, frame, eye, 16.0, (90, 70), return_mask=True)
    truth = render_view(scene, eye, 16.0, (90, 70))
    assert out.shape == (3, 70, 90) and bool(mask.all())
    assert psnr(out, truth) > 33


def test_view_render_matches_an_explicit_multilinear_lookup():
    """Each view pixel's ray, mapped to indices with §2's formulas, read with 1D linear weights per index."""
    from reference import _in_band, _weights_1d

    frame = Frame(hogels=(12, 9), directions=(5, 3), fov_deg=(30, 20), size=(2.4, 1.8), z=1.0, convergence=6.0)
    lf = torch.rand(2, 3, *frame.image_shape, dtype=torch.float64)
    eye = (0.1, -0.05, -3.0)
    out = view.render(lf, frame, eye, 25.0, (7, 5))
    sx, sy = view.pinhole_slopes(25.0, (7, 5))
    weights = []
    for axis, slopes in ((0, sx), (1, sy)):
        n, a, w, c = frame.hogels[axis], frame.directions[axis], frame.size[axis], frame.center[axis]
        x = eye[axis] + slopes * (frame.z - eye[2])
        i = ((x - c) / w + 0.5) * n - 0.5
        kappa = -1 / (frame.convergence - frame.z)
        j = ((slopes - kappa * (x - c)) / frame.slope_range[axis] + 1) / 2 * a - 0.5
        wi, wj = _weights_1d(i.numpy(), n, "bilinear"), _weights_1d(j.numpy(), a, "bilinear")
        inside = torch.from_numpy(_in_band(i.numpy(), j.numpy(), n, a)).double()[:, None]
        weights.append(torch.from_numpy(wi[:, :, None] * wj[:, None, :]).reshape(len(slopes), n * a) * inside)
    assert 0 < float(weights[0].sum(1).count_nonzero()) < 7  # some rays miss the light field
    want = torch.einsum("rk,bckl,wl->bcrw", weights[1], lf, weights[0])
    torch.testing.assert_close(out, want)


def test_view_render_is_batched_and_differentiable():
    frame = Frame(hogels=8, directions=4, fov_deg=30, size=2.0, z=1.0)
    lf = torch.rand(2, 1, *frame.image_shape, dtype=torch.float64, requires_grad=True)
    eye = torch.tensor([[0.05, 0.0, -2.0], [-0.1, 0.07, -2.5]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x, e: view.render(x, frame, e, 20.0, (4, 3)), (lf, eye))
    single = view.render(lf[1], frame, eye[1], 20.0, (4, 3))
    torch.testing.assert_close(view.render(lf, frame, eye, 20.0, (4, 3))[1], single)
    with pytest.raises(ValueError, match=r"eye must be \(x, y, z\)"):
        view.render(lf, frame, torch.zeros(3, 3), 20.0, (4, 3))
    with pytest.raises(ValueError, match="fov_deg must lie in"):
        view.render(lf, frame, (0, 0, -1), 180.0, (4, 3))


def test_rays_outside_the_light_field_are_zero_and_masked():
    frame = Frame(hogels=8, directions=4, fov_deg=10, size=2.0, z=1.0)
    lf = torch.rand(1, 3, *frame.image_shape) + 0.5
    out, mask = view.render(lf, frame, (0.0, 0.0, -2.0), 60.0, (30, 30), return_mask=True)
    assert 0 < float(mask.mean()) < 1 and bool((out[mask.expand_as(out) == 0] == 0).all())
    assert bool((out[mask.expand_as(out) == 1] > 0).all())


def test_planned_frame_beats_the_same_budget_at_the_capture_plane(tmp_path):
    results = {r.case: r for r in run_planning_demo(tmp_path, echo=lambda *a: None)}
    dense, planned, budget = results["dense capture"], results["planned frame"], results["same budget at capture plane"]
    assert planned.pixels == budget.pixels and dense.pixels / planned.pixels > 20
    mean = lambda r: sum(r.psnr_db) / len(r.psnr_db)  # noqa: E731
    assert mean(planned) > mean(budget) + 5  # a wide margin ...
    assert mean(planned) > mean(dense) - 1.5  # ... for nearly the dense capture's accuracy
    assert all(p > b for p, b in zip(planned.psnr_db, budget.psnr_db))
    assert (tmp_path / "planning_views.png").is_file()


def test_sweep_from_the_cameras_gives_back_their_views():
    """Eyes on a camera array's cameras, looking at its frame, see exactly the cameras' images."""
    frame = Frame(hogels=(12, 10), directions=(5, 3), fov_deg=(8, 6), size=(2.4, 2.0), z=10.0, convergence=0.0)
    lf = torch.rand(3, *frame.image_shape, dtype=torch.float64)
    views = view.sweep([(lf, frame), (lf * 0.5, frame)], count=5)
    assert views.shape == (5, 2, 3, 10, 12)
    cameras = to_views(lf, frame)  # (C, Ay, Ax, Ny, Nx); direction index runs against the eye's x
    for k in range(5):
        torch.testing.assert_close(views[k, 0], cameras[:, 1, 4 - k])
    torch.testing.assert_close(views[:, 1], views[:, 0] * 0.5)
    with pytest.raises(ValueError, match="differ in channels"):
        view.sweep([(lf, frame), (lf[:1], frame)])


def test_show_command(tmp_path, capsys):
    import OpenImageIO as oiio

    frame = Frame(hogels=(12, 10), directions=(5, 3), fov_deg=(8, 6), size=(2.4, 2.0), z=10.0, convergence=0.0)
    lf = torch.rand(3, *frame.image_shape)
    planned = reduced_frame(frame, 9.0, 3)
    io.write_light_field(tmp_path / "dense.png", lf, frame)
    io.write_light_field(tmp_path / "planned.png", translate(lf, frame, planned), planned)
    inputs = [str(tmp_path / "dense.png"), str(tmp_path / "planned.png")]
    assert main(["show", *inputs, "-o", str(tmp_path / "sweep.gif"), "--views", "3"]) == 0
    gif = oiio.ImageInput.open(str(tmp_path / "sweep.gif"))
    frames = 0
    while gif.seek_subimage(frames, 0):
        assert (gif.spec().width, gif.spec().height) == (2 * 12 + 4, 10)  # two views and a 4 px line
        frames += 1
    gif.close()
    assert frames == 4  # three eyes, and back through the middle one
    assert main(["show", *inputs, "-o", str(tmp_path / "sheet.png"), "--views", "3"]) == 0
    sheet = io.read_image(tmp_path / "sheet.png")
    assert sheet.shape == (3, 3 * 10 + 2 * 4, 2 * 12 + 4)
    views = view.sweep([io.read_light_field(path) for path in inputs], count=3)
    torch.testing.assert_close(sheet[:, 14:24, 16:28], views[1, 1], atol=0.5 / 255, rtol=0)  # middle eye, planned
    assert "3 eyes across the viewing zone" in capsys.readouterr().out


def test_plan_command_on_a_light_field(tmp_path, capsys):
    from test_plan import ARRAY, _card_and_wall

    capture = ARRAY.replace(hogels=32, size=4.0, directions=5)
    io.write_light_field(tmp_path / "scene.exr", render(_card_and_wall(), capture), capture)
    lf, frame = io.read_light_field(tmp_path / "scene.exr")
    path = str(tmp_path / "scene.exr")
    assert main(["plan", path, "--directions", "2", "--border", "2", "-o", str(tmp_path / "planned.json")]) == 0
    rows = {line[2:35].strip(): float(line.split()[-1]) for line in capsys.readouterr().out.splitlines()
            if line.startswith("  ") and line.split()[-1][0].isdigit()}
    assert set(rows) == {"capture plane, same directions", "planned from the light field"}
    assert rows["planned from the light field"] >= rows["capture plane, same directions"]
    assert Frame.load(tmp_path / "planned.json") == frame_for_light_field(lf, frame, directions=2, border=2)
    assert main(["plan", path, "--psnr", "25", "--border", "2"]) == 0
    out = capsys.readouterr().out
    assert "capture plane, fewest for target" in out
    assert main(["plan", path]) == 2
    assert "--directions N" in capsys.readouterr().err


def test_every_eye_of_a_parallel_frame_sweep_sees_all_of_it():
    frame = Frame(hogels=16, directions=6, fov_deg=20, size=4.0, z=1.0)
    z_eye, reach = view.viewing_zone(frame)
    fov = 2 * math.degrees(math.atan(frame.size[0] / 2 / (frame.z - z_eye)))  # the frame fills the view
    lf = torch.rand(1, *frame.image_shape)
    seen = lambda x: float(view.render(lf, frame, (x, 0.0, z_eye), fov, (16, 16), return_mask=True,  # noqa: E731
                                       look_at=(0.0, 0.0, frame.z))[1].mean())
    assert seen(-reach) == seen(0.0) == seen(reach) == 1.0
    band = frame.slope_range[0] * (frame.z - z_eye) - frame.size[0] / 2  # past it the outer rays have no data
    assert reach < band and seen(1.1 * band) < 1.0

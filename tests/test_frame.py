"""Frame: validation, JSON, immutability and the derived geometry (against DESIGN.md §2 and §6)."""

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from lftorch import Frame, FrameError, translate
from lftorch.demo import SEED_ORIGINAL, SEED_TRANSLATED, seed_frames
from lftorch.frame import crop_light_field
from reference import pixel_rays, random_general_frame, rays_at, rays_inside

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
GOOD = {"hogels": [200, 200], "directions": [60, 60], "fov_deg": [60, 60], "size": [10, 10], "z": 0.0}


def test_contract_example():
    src = Frame.load(CONFIGS / "seed-original.json")
    dst = src.replace(z=src.z + 1.0, hogels=(100, 100))
    assert dst.hogels == (100, 100) and dst.z == 1.0 and src.hogels == (200, 200)
    assert src.image_shape == (12000, 12000)


def test_configs_are_the_seed_table_and_the_demo_frames():
    assert Frame.load(CONFIGS / "seed-original.json") == SEED_ORIGINAL
    assert Frame.load(CONFIGS / "seed-translated.json") == SEED_TRANSLATED
    assert (Frame.load(CONFIGS / "demo-original.json"), Frame.load(CONFIGS / "demo-translated.json")) == seed_frames(0.5)


def test_json_round_trip(tmp_path):
    frame = Frame(hogels=(7, 5), directions=(3, 4), fov_deg=(40, 33.5), size=(2.0, 1.5), z=-0.25,
                  center=(0.1, -0.2), convergence=3.0, name="x")
    path = tmp_path / "f.json"
    frame.save(path)
    assert Frame.load(path) == frame
    assert Frame.from_dict(json.loads(path.read_text())) == frame
    assert list(tmp_path.iterdir()) == [path]  # the atomic write left no temporary file


def test_scalars_stand_for_both_axes_and_defaults():
    frame = Frame.from_dict({"hogels": 4, "directions": 3, "fov_deg": 20, "size": 1})
    assert frame.hogels == (4, 4) and frame.center == (0.0, 0.0) and frame.z == 0.0 and frame.convergence is None


def test_focal_length_is_the_seed_position_and_z_wins():
    base = {k: v for k, v in GOOD.items() if k != "z"}
    assert Frame.from_dict({**base, "focal_length": 2.0}).z == 2.0
    assert Frame.from_dict({**base, "focal_length": 2.0, "z": 1.0}).z == 1.0


def test_frames_are_immutable_values():
    frame = Frame.from_dict(GOOD)
    with pytest.raises(dataclasses.FrozenInstanceError):
        frame.z = 1.0
    assert frame == Frame.from_dict(GOOD) and hash(frame) == hash(Frame.from_dict(GOOD))


@pytest.mark.parametrize("change,pattern", [
    ({"colour": 1}, r"unknown key\(s\) \['colour'\]"),
    ({"hogels": None}, r"missing key\(s\) \['hogels'\]"),
    ({"hogels": [200, 0]}, r"key 'hogels': counts must be >= 1, got \[200, 0\]"),
    ({"directions": [60, -1]}, r"key 'directions': counts must be >= 1"),
    ({"hogels": [200.5, 200]}, r"key 'hogels': expected an integer, got 200.5"),
    ({"hogels": "200"}, r"key 'hogels': expected an integer, got '200'"),
    ({"directions": [True, 3]}, r"key 'directions': expected an integer, got True"),
    ({"size": [10, 0]}, r"key 'size': must be > 0"),
    ({"size": [10, math.inf]}, r"key 'size': expected a finite number"),
    ({"fov_deg": [180, 60]}, r"key 'fov_deg': must lie in \(0, 180\), got \[180.0, 60.0\]"),
    ({"fov_deg": [0, 60]}, r"key 'fov_deg': must lie in \(0, 180\)"),
    ({"hogels": [1, 2, 3]}, r"key 'hogels': expected a number or \[x, y\]"),
    ({"convergence": 0.0}, r"key 'convergence': must differ from z = 0.0"),
    ({"z": "near"}, r"key 'z': expected a number, got 'near'"),
    ({"center": [0, None]}, r"key 'center': expected a number, got None"),
    ({"name": 3}, r"key 'name': expected a string"),
    ({"convergence": [1.0, 2.0, 3.0]}, r"key 'convergence': expected a number, null or \[x, y\]"),
    ({"convergence": [None, 0.0]}, r"key 'convergence': must differ from z = 0.0, got \(None, 0.0\)"),
    ({"flip_directions": "yes"}, r"key 'flip_directions': expected true/false or \[x, y\] of them, got 'yes'"),
    ({"slope_center": [0.1, "up"]}, r"key 'slope_center': expected a number, got 'up'"),
    ({"convergence": 2.0, "hogel_depth": [0.0, 2.0]}, r"key 'hogel_depth': hogels and directions cannot meet on one "
                                                       r"plane \(axis y"),
])
def test_invalid_frame_files_name_key_value_and_file(tmp_path, change, pattern):
    data = {k: v for k, v in {**GOOD, **change}.items() if v is not None or k != "hogels"}
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(FrameError, match=pattern) as info:
        Frame.load(path)
    assert str(info.value).startswith(f"{path}: ")
    assert isinstance(info.value, ValueError)


def test_unreadable_frame_files(tmp_path):
    with pytest.raises(FrameError, match=r"missing\.json: cannot read frame file"):
        Frame.load(tmp_path / "missing.json")
    (tmp_path / "broken.json").write_text("{hogels: 3")
    with pytest.raises(FrameError, match=r"broken\.json: not valid JSON"):
        Frame.load(tmp_path / "broken.json")
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(FrameError, match=r"list\.json: a frame is a JSON object, got list"):
        Frame.load(tmp_path / "list.json")


def test_constructor_and_replace_validate():
    with pytest.raises(FrameError, match="key 'size'"):
        Frame(hogels=2, directions=2, fov_deg=30, size=-1)
    with pytest.raises(FrameError, match="key 'convergence'"):
        Frame.from_dict(GOOD).replace(convergence=0.0)


def _affine_against_reference(frame, axis):
    """``frame.affine(axis)`` as numpy, checked ray for ray against the reference; with the reference's ``(x, t)``."""
    x, t = pixel_rays(frame, axis)
    i, j = np.meshgrid(np.arange(frame.hogels[axis]), np.arange(frame.directions[axis]), indexing="ij")
    m = frame.affine(axis).numpy()
    np.testing.assert_allclose(m[0, 0] * i + m[0, 1] * j + m[0, 2], x, atol=1e-12)
    np.testing.assert_allclose(m[1, 0] * i + m[1, 1] * j + m[1, 2], t, atol=1e-12)
    return m, x, t


@pytest.mark.parametrize("axis", [0, 1])
@pytest.mark.parametrize("convergence", [None, 2.5, -4.0])
def test_affine_is_the_design_formula(axis, convergence):
    frame = Frame(hogels=(7, 5), directions=(3, 4), fov_deg=(40, 70), size=(2.0, 1.5), z=0.5,
                  center=(0.1, -0.2), convergence=convergence)
    m, _, _ = _affine_against_reference(frame, axis)
    n, a = frame.hogels[axis], frame.directions[axis]
    if convergence is not None:  # every hogel's central ray passes through (c, convergence)
        central = m[1, 0] * np.arange(n) + m[1, 1] * (a - 1) / 2 + m[1, 2]
        xs = m[0, 0] * np.arange(n) + m[0, 2]
        np.testing.assert_allclose(xs + central * (convergence - frame.z), frame.center[axis], atol=1e-12)


@pytest.mark.parametrize("convergence", [None, 2.5])
def test_inverse_affine_inverts(convergence):
    frame = Frame(hogels=(7, 5), directions=(3, 4), fov_deg=(40, 70), size=(2.0, 1.5), z=0.5,
                  center=(0.1, -0.2), convergence=convergence)
    for axis in (0, 1):
        torch.testing.assert_close(frame.inverse_affine(axis) @ frame.affine(axis), torch.eye(3, dtype=torch.float64))


def test_affine_batched_over_z_is_differentiable():
    frame = Frame(hogels=3, directions=2, fov_deg=30, size=1, convergence=2.0)
    z = torch.tensor([0.0, 0.5], dtype=torch.float64, requires_grad=True)
    m = frame.affine(0, z)
    assert m.shape == (2, 3, 3)
    torch.testing.assert_close(m[1], frame.replace(z=0.5).affine(0))
    m[:, 1, 0].sum().backward()  # κ·p = -p / (z_c - z): d/dz = -p / (z_c - z)²
    torch.testing.assert_close(z.grad, torch.tensor([-1 / 3 / 4, -1 / 3 / 2.25], dtype=torch.float64))


def test_depth_of_field_is_pitch_over_angular_step():
    frame = Frame(hogels=(200, 100), directions=(60, 20), fov_deg=(60, 30), size=(10, 6), z=1.0)
    reach_x = (10 / 200) / (2 * math.tan(math.radians(30)) / 60)
    reach_y = (6 / 100) / (2 * math.tan(math.radians(15)) / 20)
    assert frame.full_resolution_depth == pytest.approx((reach_x, reach_y))
    assert frame.depth_of_field == pytest.approx((1 - min(reach_x, reach_y), 1 + min(reach_x, reach_y)))
    assert frame.hogel_pitch == pytest.approx((0.05, 0.06))


# ------------------------------------------------------------------------------------------ the general form

GENERAL = Frame(hogels=(7, 5), directions=(3, 4), fov_deg=(40, 70), size=(2.0, 1.5), z=0.5, center=(0.1, -0.2),
                convergence=(None, -3.0), slope_center=(0.05, -0.1), hogel_depth=(0.3, -0.4),
                flip_hogels=(True, False), flip_directions=(False, True), name="general")


@pytest.mark.parametrize("seed", range(6))
def test_general_affine_is_the_reference_construction(seed):
    frame = random_general_frame(np.random.default_rng(seed), z=0.3) if seed else GENERAL
    for axis in (0, 1):
        m, x, t = _affine_against_reference(frame, axis)
        n, a = frame.hogels[axis], frame.directions[axis]
        # what the parameters promise, read off the map: each hogel's rays meet at z + hogel_depth, each
        # direction's at the convergence plane, the central ray is (center, slope_center), and the signs
        h = frame.hogel_depth[axis]
        np.testing.assert_allclose(np.ptp(x + t * h, axis=1), 0, atol=1e-12)
        zc = frame.convergence_z[axis]
        if zc is None:
            np.testing.assert_allclose(np.ptp(t, axis=0), 0, atol=1e-12)
        else:
            np.testing.assert_allclose(np.ptp(x + t * (zc - frame.z), axis=0), 0, atol=1e-12)
        mid = m[:2] @ [(n - 1) / 2, (a - 1) / 2, 1]
        np.testing.assert_allclose(mid, [frame.center[axis], frame.slope_center[axis]], atol=1e-12)
        assert (m[0, 0] < 0) == frame.flip_hogels[axis] and (m[1, 1] < 0) == frame.flip_directions[axis]


@pytest.mark.parametrize("seed", range(4))
def test_general_inverse_affine_and_from_affine_invert(seed):
    frame = random_general_frame(np.random.default_rng(seed), z=-0.7) if seed else GENERAL
    for axis in (0, 1):
        torch.testing.assert_close(frame.inverse_affine(axis) @ frame.affine(axis), torch.eye(3, dtype=torch.float64),
                                   atol=1e-13, rtol=0)
    again = Frame.from_affine(frame.affine(0), frame.affine(1)[:2], hogels=frame.hogels, directions=frame.directions,
                              z=frame.z, name=frame.name)
    for axis in (0, 1):
        torch.testing.assert_close(again.affine(axis), frame.affine(axis), atol=1e-13, rtol=0)
    assert again.flip_hogels == frame.flip_hogels and again.flip_directions == frame.flip_directions
    assert [zc is None for zc in again.convergence_z] == [zc is None for zc in frame.convergence_z]


def test_general_json_round_trip_and_todays_files_unchanged(tmp_path):
    GENERAL.save(tmp_path / "g.json")
    assert Frame.load(tmp_path / "g.json") == GENERAL
    data = json.loads((tmp_path / "g.json").read_text())
    assert data["convergence"] == [None, -3.0] and data["flip_directions"] == [False, True]
    plain = Frame.from_dict(GOOD)
    assert set(plain.to_dict()) == {"hogels", "directions", "fov_deg", "size", "z", "center"}
    assert Frame(hogels=3, directions=2, fov_deg=30, size=1, convergence=[4, 4]).convergence == 4.0


def test_from_affine_refuses_degenerate_maps():
    with pytest.raises(FrameError, match=r"affine map of axis y: degenerate"):
        Frame.from_affine([[1, 0, 0], [0, 1, 0]], [[1, 2, 0], [0.5, 1, 0]], hogels=3, directions=2)
    with pytest.raises(FrameError, match=r"affine map of axis x: expected \[\[a, b, x0\], \[c, d, t0\]\]"):
        Frame.from_affine([1, 0, 0], [[1, 0, 0], [0, 1, 0]], hogels=3, directions=2)


@pytest.mark.parametrize("seed", range(4))
def test_crop_is_the_same_rays(seed):
    frame = random_general_frame(np.random.default_rng(seed)).replace(hogels=(9, 8), directions=(5, 4))
    if not seed:
        frame = frame.replace(convergence=4.0, slope_center=0.0, hogel_depth=0.0, flip_hogels=False,
                              flip_directions=False)
    hogels, directions = (2, 7, 1, 8), (1, 4, 0, 3)
    cropped = frame.crop(hogels=hogels, directions=directions)
    assert cropped.hogels == (5, 7) and cropped.directions == (3, 3)
    for axis in (0, 1):
        n, a = cropped.hogels[axis], cropped.directions[axis]
        i, j = np.meshgrid(np.arange(n), np.arange(a), indexing="ij")
        got = rays_at(cropped, axis, i, j)
        want = rays_at(frame, axis, i + hogels[2 * axis], j + directions[2 * axis])
        np.testing.assert_allclose(got, want, atol=1e-12)
        zc = frame.convergence_z[axis]
        assert (cropped.convergence_z[axis] is None) if zc is None else cropped.convergence_z[axis] == pytest.approx(zc)


def test_crop_light_field_and_errors():
    lf = torch.arange(2 * 8 * 5 * 6 * 4, dtype=torch.float32).reshape(2, 6 * 4, 8 * 5)
    frame = Frame(hogels=(8, 6), directions=(5, 4), fov_deg=30, size=2.0)
    part, cropped = crop_light_field(lf, frame, hogels=(1, 4, 2, 6))
    assert cropped.image_shape == (16, 15) and torch.equal(part, lf[:, 8:24, 5:20])
    part, cropped = crop_light_field(lf, frame, hogels=(1, 4, 2, 6), directions=(1, 3, 0, 4))
    views = lf.reshape(2, 6, 4, 8, 5)[:, 2:6, :, 1:4, 1:3]
    assert cropped.image_shape == (16, 6) and torch.equal(part, views.reshape(2, 16, 6))
    with pytest.raises(FrameError, match=r"crop: hogels range \[3, 3\) along x is empty or outside \[0, 8\)"):
        frame.crop(hogels=(3, 3, 0, 6))
    with pytest.raises(FrameError, match=r"crop: directions range \[0, 5\) along y"):
        frame.crop(directions=(0, 5, 0, 5))
    with pytest.raises(FrameError, match=r"crop: hogels must be four integers"):
        frame.crop(hogels=(0, 2))


@pytest.mark.parametrize("mode", ["nearest", "bilinear", "bicubic"])
@pytest.mark.parametrize("kind", ["parallel", "convergent", "general"])
def test_translating_a_crop_is_translating_the_whole_on_the_rays_both_see(mode, kind):
    src = Frame(hogels=(12, 10), directions=(7, 6), fov_deg=(40, 30), size=(3.0, 2.5), center=(0.1, 0.0))
    if kind == "convergent":
        src = src.replace(convergence=-6.0)
    if kind == "general":
        src = random_general_frame(np.random.default_rng(7)).replace(hogels=(12, 10), directions=(7, 6))
    dst = src.moved(0.4, keep="convergence").replace(hogels=(9, 8))
    lf = torch.rand(2, *src.image_shape, generator=torch.Generator().manual_seed(0))
    part, cropped = crop_light_field(lf, src, hogels=(3, 10, 2, 9), directions=(1, 7, 0, 5))
    whole = translate(lf, src, dst, mode=mode)
    out, mask = translate(part, cropped, dst, mode=mode, return_mask=True)
    both = torch.from_numpy(rays_inside(cropped, dst, dst.z - src.z, mode))
    assert int(both.sum()) >= 40 and bool((mask[0].bool() | ~both).all())
    torch.testing.assert_close(out[:, both], whole[:, both], atol=2e-6, rtol=0)


@pytest.mark.parametrize("dz", [0.7, 9.5])  # 9.5: past some of the convergence planes (the fan flips)
@pytest.mark.parametrize("seed", range(3))
def test_moved_keeping_convergence_keeps_every_rays_point_on_the_convergence_plane(seed, dz):
    frame = random_general_frame(np.random.default_rng(seed), z=1.0)
    moved = frame.moved(dz, keep="convergence")
    assert moved.z == 1.0 + dz and moved.hogels == frame.hogels and moved.convergence == frame.convergence
    for axis in (0, 1):
        x, t = pixel_rays(frame, axis)
        x2, t2 = pixel_rays(moved, axis)
        np.testing.assert_allclose(x2, x, atol=1e-12)  # the hogels stay where they are on the plane
        zc = frame.convergence_z[axis]
        if zc is None:  # a parallel axis: both ways of moving agree
            np.testing.assert_allclose(t2, t, atol=1e-12)
        else:
            assert moved.convergence_z[axis] == pytest.approx(zc)
            np.testing.assert_allclose(x2 + t2 * (zc - moved.z), x + t * (zc - frame.z), atol=1e-12)
    assert frame.moved(dz) == frame.moved(dz, keep="fov") == frame.replace(z=1.0 + dz)


def test_moved_errors():
    frame = Frame(hogels=4, directions=3, fov_deg=30, size=1.0, z=2.0, convergence=0.0)
    with pytest.raises(ValueError, match=r"keep must be 'fov' or 'convergence', got 'cameras'"):
        frame.moved(1.0, keep="cameras")
    with pytest.raises(FrameError, match=r"would sit on its convergence plane"):
        frame.moved(-2.0, keep="convergence")
    with pytest.raises(FrameError, match=r"key 'convergence': must differ from z = 0.0"):
        frame.moved(-2.0)


def test_general_config_is_the_crop_it_says():
    from lftorch.data import hci_frame, read_hci_parameters

    from data_paths import HCI, REASON

    cfg = HCI / "parameters.cfg"
    if not cfg.is_file():
        pytest.skip(REASON)
    shipped = Frame.load(CONFIGS / "hci-antinous-crop.json")
    crop = hci_frame(read_hci_parameters(cfg)).crop(hogels=(256, 384, 128, 256))
    assert shipped.hogels == crop.hogels and shipped.directions == crop.directions and shipped.z == crop.z
    for axis in (0, 1):
        torch.testing.assert_close(shipped.affine(axis), crop.affine(axis), atol=1e-9, rtol=1e-12)


def test_frame_files_that_json_would_misread_name_the_file(tmp_path):
    """A key given twice (json keeps the last, silently), an image given as a frame (a bare UnicodeDecodeError
    without the file), nesting too deep (a RecursionError traceback): each a FrameError naming the file."""
    cases = {"twice.json": (b'{"hogels": [200, 200], "directions": 60, "fov_deg": 60, "size": 10, "hogels": 2}',
                            r"twice\.json: not valid JSON: key 'hogels' is given twice"),
             "image.json": (b"\x89PNG\r\n\x1a\n", r"image\.json: cannot read frame file: not UTF-8 text"),
             "deep.json": (b"[" * 100_000 + b"]" * 100_000, r"deep\.json: cannot read frame file: nested too deeply")}
    for name, (content, pattern) in cases.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(FrameError, match=pattern):
            Frame.load(tmp_path / name)


def test_a_byte_order_mark_is_allowed(tmp_path):
    (tmp_path / "bom.json").write_bytes(b"\xef\xbb\xbf" + json.dumps(GOOD).encode())
    assert Frame.load(tmp_path / "bom.json") == Frame.from_dict(GOOD)


@pytest.mark.parametrize("change", [{"size": 5e-324}, {"size": 1e-310}, {"fov_deg": 5e-324}, {"convergence": 1e-300},
                                    {"convergence": 5e-324}, {"center": [1e15, 0.0]}, {"slope_center": [0.0, 1e15]}])
def test_frames_float64_cannot_tell_apart_are_refused(change):
    """Each value is valid alone, but together their samples collapse: translating such a frame onto itself used to
    raise ZeroDivisionError, return NaN, or keep 17 % of an identity translation (a silent wrong result)."""
    with pytest.raises(FrameError, match=r"numerically degenerate along [xy]: float64 cannot tell its samples apart"):
        Frame.from_dict({**GOOD, "hogels": [6, 5], "directions": [4, 3], **change})


def test_tiny_but_distinct_frames_still_translate_onto_themselves():
    frame = Frame.from_dict({**GOOD, "hogels": [6, 5], "directions": [4, 3], "size": 1e-150, "fov_deg": 1e-150})
    lf = torch.rand(2, 3, *frame.image_shape, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(translate(lf, frame, frame), lf, atol=1e-6, rtol=0)


def test_moved_too_close_to_the_convergence_plane_says_so():
    frame = Frame(hogels=6, directions=4, fov_deg=170, size=2.0, convergence=5.0)
    with pytest.raises(FrameError, match=r"moved: .* moved by [0-9.]+ would sit too close to its convergence plane"):
        frame.moved(5.0 - 8.9e-16, keep="convergence")  # its slopes would need a fov of 180 degrees
    # Nearer than about 1e-13, tan(fov/2) has too few digits left: the rays would miss their points on the
    # convergence plane by over 1/1000 of a hogel (measured 0.0017 at 1e-13, 0.017 at 1e-14), silently.
    frame = frame.replace(fov_deg=40)
    for gap in (1e-13, -1e-13, 1e-14):
        with pytest.raises(FrameError, match=r"too close .*its rays would miss their points on it by [0-9.e-]+ hogels"):
            frame.moved(5.0 - gap, keep="convergence")
    near = frame.moved(5.0 - 1e-9, keep="convergence")  # still within 1/1000 of a hogel, and allowed
    for axis in (0, 1):
        (a, b, x0), (c, d, t0), _ = frame.affine(axis).tolist()
        (a2, b2, x2), (c2, d2, t2), _ = near.affine(axis).tolist()
        for i in (0, frame.hogels[axis] - 1):
            for j in (0, frame.directions[axis] - 1):
                on_plane = x0 + a * i + b * j + (t0 + c * i + d * j) * (5.0 - frame.z)
                on_plane_near = x2 + a2 * i + b2 * j + (t2 + c2 * i + d2 * j) * (5.0 - near.z)
                assert abs(on_plane_near - on_plane) < 1e-3 * a


def test_crop_light_field_takes_windows_as_arrays():
    frame = Frame(hogels=(8, 6), directions=3, fov_deg=30, size=(4.0, 3.0))
    lf = torch.arange(3 * 18 * 24, dtype=torch.float32).reshape(3, 18, 24)
    window = np.array([2, 6, 1, 5])
    part, cropped = crop_light_field(lf, frame, hogels=window, directions=np.array([0, 3, 1, 2]))
    expected, same = crop_light_field(lf, frame, hogels=(2, 6, 1, 5), directions=(0, 3, 1, 2))
    assert torch.equal(part, expected) and cropped == same

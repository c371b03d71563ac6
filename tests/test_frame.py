"""Frame: validation, JSON, immutability and the derived geometry (against DESIGN.md §2 and §6)."""

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from lftorch import Frame, FrameError
from lftorch.demo import SEED_ORIGINAL, SEED_TRANSLATED, seed_frames
from reference import pixel_rays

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


@pytest.mark.parametrize("axis", [0, 1])
@pytest.mark.parametrize("convergence", [None, 2.5, -4.0])
def test_affine_is_the_design_formula(axis, convergence):
    frame = Frame(hogels=(7, 5), directions=(3, 4), fov_deg=(40, 70), size=(2.0, 1.5), z=0.5,
                  center=(0.1, -0.2), convergence=convergence)
    x, t = pixel_rays(frame, axis)
    n, a = frame.hogels[axis], frame.directions[axis]
    i, j = np.meshgrid(np.arange(n), np.arange(a), indexing="ij")
    m = frame.affine(axis).numpy()
    np.testing.assert_allclose(m[0, 0] * i + m[0, 1] * j + m[0, 2], x, atol=1e-12)
    np.testing.assert_allclose(m[1, 0] * i + m[1, 1] * j + m[1, 2], t, atol=1e-12)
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

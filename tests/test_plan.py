"""Depth of field and frame placement for any frame (DESIGN.md §6), checked by brute force and on rendered scenes."""

import math

import numpy as np
import pytest
import torch

from lftorch import Frame
from lftorch.augment import disparity
from lftorch.plan import (depth_of_field, frame_for_depth, frame_for_depth_map, frame_for_light_field,
                          plane_at_disparity, reduced_frame)
from lftorch.roundtrip import round_trip_psnr
from lftorch.scene import Rectangle, Scene, random_texture, render
from reference import random_general_frame, rays_at

PARALLEL = Frame(hogels=(100, 80), directions=48, fov_deg=(40, 30), size=(10, 8), z=0.0)
# a camera array: cameras on z = 0 spanning 2 units, frame (on the focus plane) at z = 10
ARRAY = Frame(hogels=64, directions=7, fov_deg=2 * math.degrees(math.atan(0.1)), size=8.0, z=10.0, convergence=0.0)
FRAMES = [PARALLEL, ARRAY, ARRAY.replace(directions=20),  # cameras 0.1 apart, under a hogel: detail to infinity
          Frame(hogels=50, directions=6, fov_deg=30, size=5.0, z=1.0, convergence=12.0),  # converging ahead
          *(random_general_frame(np.random.default_rng(seed), z=0.5) for seed in range(4))]


def brute_force_spread(frame: Frame, z: float) -> float:
    """How many hogels apart neighbouring directions see a point at depth ``z``, from the rays themselves.

    For each direction, the (fractional) hogel whose ray passes through the point ``(X, z)`` is found from the rays
    of two hogels (a ray's crossing of the plane ``z`` is affine in the hogel index); the spread is the largest
    change of that hogel from one direction to the next, over both axes.
    """
    spread = 0.0
    for axis in (0, 1):
        j = np.arange(frame.directions[axis])
        x0, t0 = rays_at(frame, axis, 0.0, j)
        x1, t1 = rays_at(frame, axis, 1.0, j)
        at0, at1 = x0 + t0 * (z - frame.z), x1 + t1 * (z - frame.z)
        hogel = (frame.center[axis] - at0) / (at1 - at0)  # where the point X = centre is seen, per direction
        spread = max(spread, float(np.abs(np.diff(hogel)).max()))
    return spread


def _depths_on_the_frame_side(frame: Frame, count: int = 161) -> list[float]:
    """Depths around the frame, all on its side of where its rays converge."""
    reach = 4 * max(max(frame.size), 1.0) / min(math.tan(math.radians(f) / 2) for f in frame.fov_deg)
    lo, hi = frame.z - reach, frame.z + reach
    for zc in frame.convergence_z:
        if zc is not None:
            lo, hi = (max(lo, zc + 1e-3 * abs(zc - frame.z)), hi) if zc < frame.z else \
                (lo, min(hi, zc - 1e-3 * abs(zc - frame.z)))
    return np.linspace(lo, hi, count).tolist()


@pytest.mark.parametrize("frame", FRAMES, ids=lambda f: f.describe())
def test_depth_of_field_is_where_a_rendered_point_stays_within_a_hogel(frame):
    near, far = depth_of_field(frame)
    assert near < frame.z < far
    for z in _depths_on_the_frame_side(frame):
        spread = brute_force_spread(frame, z)
        assert spread == pytest.approx(max(abs(float(disparity(frame, z, axis))) for axis in (0, 1)), rel=1e-9)
        if min(abs(z - near), abs(z - far)) > 1e-6 * (1 + abs(z)):
            assert (spread <= 1) == (near <= z <= far), (z, spread, near, far)
    for bound in (near, far):
        if math.isfinite(bound):
            assert brute_force_spread(frame, bound) == pytest.approx(1.0, abs=1e-9)
    if frame == ARRAY.replace(directions=20):
        assert far == math.inf


def test_camera_array_depth_of_field_is_symmetric_in_inverse_depth():
    """DESIGN.md §6: |1 − (z_f − z_c)/(z − z_c)| ≤ p/(Δt·(z_f − z_c)) for a frame converging on z_c."""
    near, far = depth_of_field(ARRAY)
    zc, zf, p, dt = 0.0, ARRAY.z, ARRAY.hogel_pitch[0], ARRAY.angular_step[0]
    reach = p / (dt * (zf - zc))
    assert 1 - (zf - zc) / (near - zc) == pytest.approx(-reach)
    assert 1 - (zf - zc) / (far - zc) == pytest.approx(reach)
    assert 1 / (near - zc) - 1 / zf == pytest.approx(1 / zf - 1 / (far - zc))  # symmetric in 1/(z − z_c)
    assert zf - near < far - zf  # ... so not in z


def test_frame_for_depth_on_a_camera_array():
    """The plane at the middle of 1/(z − z_c), the fewest directions, and the fan kept on the cameras."""
    z_near, z_far = 7.0, 20.0
    planned = frame_for_depth(ARRAY, z_near, z_far)
    assert 1 / planned.z == pytest.approx((1 / z_near + 1 / z_far) / 2)
    near, far = depth_of_field(planned)
    assert near <= z_near and far >= z_far
    fewer = planned.replace(directions=tuple(a - 1 for a in planned.directions))
    assert depth_of_field(fewer)[0] > z_near
    middle = planned.replace(z=(z_near + z_far) / 2)  # the middle of the depth range does not cover it
    assert not depth_of_field(middle)[0] <= z_near <= z_far <= depth_of_field(middle)[1]
    for k in (0, planned.directions[0] - 1):  # every hogel's ray of direction k meets the capture's camera plane
        x, t = rays_at(planned, 0, np.arange(64.0), k)
        on_cameras = x - t * planned.z
        assert np.ptp(on_cameras) < 1e-9 and abs(on_cameras[0]) <= 1.0 + 1e-9  # within the cameras' 2 units
    with pytest.raises(ValueError, match="converge"):
        frame_for_depth(ARRAY, -1.0, 5.0)


def test_plane_at_disparity_inverts_disparity():
    for frame in FRAMES:
        for value in (-0.7, 0.0, 0.4):
            assert float(disparity(frame, plane_at_disparity(frame, value))) == pytest.approx(value, abs=1e-9)


def test_budget_plane_follows_the_texture():
    """Half the view is textured at one depth and half is flat at another: a budget puts the plane on the texture."""
    gen = torch.Generator().manual_seed(0)
    textured = torch.rand(3, 64, 32, generator=gen, dtype=torch.float64)
    flat = torch.full((3, 64, 32), 0.5, dtype=torch.float64)
    depth = torch.cat([torch.full((64, 32), 8.0), torch.full((64, 32), 16.0)], dim=1)
    step = (float(disparity(ARRAY, 8.0)) - float(disparity(ARRAY, 16.0))) / 240  # the candidates' spacing
    for image, z in ((torch.cat([textured, flat], 2), 8.0), (torch.cat([flat, textured], 2), 16.0)):
        planned = frame_for_depth_map(ARRAY, depth, directions=3, image=image)
        assert planned.directions == (3, 3)
        assert float(disparity(ARRAY, planned.z)) == pytest.approx(float(disparity(ARRAY, z)), abs=step)
    with pytest.raises(ValueError, match="needs the image"):
        frame_for_depth_map(ARRAY, depth, directions=3)


def _card_and_wall(card_z: float = 8.0, wall_z: float = 14.0) -> Scene:
    card = Rectangle(card_z, (-1.0, 0.0), (3.0, 6.0), random_texture(21, 1.5))
    wall = Rectangle(wall_z, (0.0, 0.0), (math.inf, math.inf), random_texture(22, 1.0))
    return Scene((card, wall))


def test_light_field_planner_finds_a_textured_plane():
    """One textured wall: from the light field alone the plane lands on it, far better than the capture plane."""
    wall = 13.0
    scene = Scene((Rectangle(wall, (0.0, 0.0), (math.inf, math.inf), random_texture(23, 1.2)),))
    lf = render(scene, ARRAY)
    planned = frame_for_light_field(lf, ARRAY, directions=2)
    assert planned.directions == (2, 2) and planned.hogels == ARRAY.hogels
    assert float(disparity(ARRAY, planned.z)) == pytest.approx(float(disparity(ARRAY, wall)), abs=0.05)
    at_capture = round_trip_psnr(lf, ARRAY, ARRAY.replace(directions=2), border=4)
    assert round_trip_psnr(lf, ARRAY, planned, border=4) > at_capture + 10
    with pytest.raises(ValueError, match="exactly one"):
        frame_for_light_field(lf, ARRAY)


def test_light_field_planner_meets_a_target_with_the_fewest_directions():
    """Card before a wall: the returned frame reaches the target and no sweep of planes does with fewer."""
    lf = render(_card_and_wall(), ARRAY)
    target = 34.0
    planned = frame_for_light_field(lf, ARRAY, psnr=target, border=4)
    assert round_trip_psnr(lf, ARRAY, planned, border=4) >= target
    count = planned.directions[0]
    assert 1 < count < ARRAY.directions[0]
    sweep = [plane_at_disparity(ARRAY, v) for v in np.linspace(-2, 4, 13)]  # -2.29: the disparity of infinity
    fewer = max(round_trip_psnr(lf, ARRAY, reduced_frame(ARRAY, z, count - 1), border=4) for z in sweep)
    assert fewer < target

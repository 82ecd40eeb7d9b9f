import math
import os

import numpy as np
import pybullet_data
import pytest

from dreamjax import geometry
from dreamjax.world import office
from dreamjax.world.office import OfficeWorld


@pytest.fixture(scope="module")
def world():
    with OfficeWorld(32) as w:
        yield w


def run(world, seed, steps=5):
    rng = np.random.default_rng(seed)
    obs = [world.reset(rng)]
    for a in rng.uniform([-30, 0, -30], [30, 20, 30], size=(steps, 3)):
        obs.append(world.step(a))
    return obs


def test_same_seed_gives_bit_identical_frames(world):
    a, b = run(world, 11), run(world, 11)
    with OfficeWorld(32) as other:
        c = run(other, 11)
    for x, y, z in zip(a, b, c):
        assert np.array_equal(x.image, y.image) and np.array_equal(x.image, z.image)
        assert np.array_equal(x.pose, z.pose) and x.goal == z.goal
    d = run(world, 12)
    assert not np.array_equal(a[0].image, d[0].image)


def test_frames_are_rgb_uint8_at_any_size(world):
    obs = world.reset(np.random.default_rng(0))
    assert obs.image.shape == (32, 32, 3) and obs.image.dtype == np.uint8
    for size in (64, 128, 256):
        assert world.render(size, size).shape == (size, size, 3)
    assert world.render(80, 60).shape == (60, 80, 3)
    rgb, seg = world.render(segmentation=True)
    assert seg.shape == (32, 32) and seg.dtype == np.int32
    assert obs.image.std() > 5  # a real picture, not a blank frame


@pytest.mark.parametrize("action, message", [
    ((np.nan, 0, 0), "non-finite"),
    ((0, 25, 0), "d_v_cm=25"),
    ((-31, 0, 0), "d_alpha_deg=-31"),
    ((0, 0, 30.5), "d_omega_deg=30.5"),
    ((0, 0), "expected shape"),
])
def test_bad_actions_raise_clear_errors(world, action, message):
    world.reset(np.random.default_rng(1))
    pose = world.pose.copy()
    with pytest.raises(ValueError, match=message):
        world.step(action)
    assert np.array_equal(world.pose, pose)  # nothing moved


def test_action_is_rotate_move_rotate_hand_computed():
    pose, moved = geometry.apply_action((1.0, 2.0, 0.0), (90.0 / 3, 20.0, -30.0))
    assert moved == pytest.approx(0.2)
    assert pose[0] == pytest.approx(1.0 + 0.2 * math.cos(math.radians(30)))
    assert pose[1] == pytest.approx(2.0 + 0.2 * math.sin(math.radians(30)))
    assert pose[2] == pytest.approx(0.0, abs=1e-12)


def test_contact_with_a_wall_stops_the_motion(world):
    world.reset(np.random.default_rng(2))
    # Face the west wall (x = 0) with the robot's edge 5 cm from it.
    world.pose = np.array([geometry.ROBOT_RADIUS + 0.05, 2.5, math.pi])
    obs = world.step((0.0, 20.0, 0.0))
    assert 0.03 <= obs.moved <= 0.05
    assert obs.pose[0] >= geometry.ROBOT_RADIUS - 1e-3  # never inside the wall
    obs = world.step((0.0, 20.0, 0.0))
    assert obs.moved < 0.011
    # Turning away frees it again.
    obs = world.step((30.0, 0.0, 30.0))
    obs = world.step((30.0, 0.0, 30.0))
    obs = world.step((30.0, 20.0, 30.0))
    assert obs.moved == pytest.approx(0.2)


def test_contact_with_the_target_stops_the_motion(world):
    world.reset(np.random.default_rng(3), target_id=0)
    tx, ty = world.target_xy
    start = geometry.ROBOT_RADIUS + world.target_radius + 0.5
    # Pick a free approach direction.
    for ang in np.linspace(-math.pi, math.pi, 16, endpoint=False):
        x, y = tx + start * math.cos(ang), ty + start * math.sin(ang)
        if not world.blocked(x, y) and 0.3 < x < geometry.ROOM_W - 0.3 and 0.3 < y < geometry.ROOM_D - 0.3:
            break
    world.pose = np.array([x, y, ang + math.pi])
    total = sum(world.step((0.0, 20.0, 0.0)).moved for _ in range(6))
    assert total < start + 1e-6  # stopped before driving through the target's centre line
    obs = world.step((0.0, 0.0, 0.0))
    assert geometry.goal_gap(obs.pose, obs.target_xy, world.target_radius) < geometry.GOAL_GAP
    assert obs.goal


@pytest.mark.parametrize("pose, expected", [
    ((0.0, 0.0, 0.0), True),  # gap 0.1 m, target straight ahead
    ((0.0, 0.0, math.radians(29)), True),  # just inside the half angle
    ((0.0, 0.0, math.radians(31)), False),  # just outside it
    ((0.0, 0.0, math.pi), False),  # target behind
    ((-0.11, 0.0, 0.0), False),  # gap 0.21 m
])
def test_goal_flag_matches_the_geometry(pose, expected):
    # Target of radius 0.1 at (0.375 + 0.1, 0): centre distance 0.475 = 0.175 + 0.1 + 0.2 gap... minus 0.1.
    target = (geometry.ROBOT_RADIUS + 0.1 + 0.1, 0.0)
    assert geometry.goal_gap((0, 0, 0), target, 0.1) == pytest.approx(0.1)
    assert geometry.goal_flag(pose, target, 0.1) is expected


def test_targets_by_name_and_by_urdf_path():
    path = os.path.join(pybullet_data.getDataPath(), "random_urdfs/002/002.urdf")
    with OfficeWorld(32, targets=("teddy", path)) as w:
        obs = w.reset(np.random.default_rng(0), target_id=1)
        assert obs.target_id == 1 and max(w.target_radii) < office.TARGET_SIZE
    with pytest.raises(ValueError, match="unknown target 'nope'"):
        OfficeWorld(32, targets=("nope",))
    with pytest.raises(FileNotFoundError, match="missing.urdf"):
        OfficeWorld(32, targets=("/no/such/missing.urdf",))



def test_the_wide_unseen_set_is_forty_random_objects_never_recorded():
    wide = office.WIDE_UNSEEN_TARGETS
    assert len(set(wide)) == 40 and not set(wide) & (set(office.SEEN_TARGETS) | set(office.UNSEEN_TARGETS))
    assert office.resolve_target("random_123") == os.path.join(pybullet_data.getDataPath(),
                                                              "random_urdfs/123/123.urdf")
    with OfficeWorld(32, targets=wide) as w:
        obs = w.reset(np.random.default_rng(0), target_id=39)
        assert obs.target_id == 39 and len(w.target_radii) == 40 and max(w.target_radii) < office.TARGET_SIZE
    with pytest.raises(ValueError, match="unknown target 'random_12'"):
        office.resolve_target("random_12")

def test_obstacle_pipe_stands_between_robot_and_target():
    with OfficeWorld(32, obstacle=True) as w:
        for seed in range(3):
            obs = w.reset(np.random.default_rng(seed))
            pipe = np.array(w._call(office.p.getBasePositionAndOrientation, w.pipe)[0][:2])
            r, t = obs.pose[:2], obs.target_xy
            f = np.dot(pipe - r, t - r) / np.dot(t - r, t - r)
            assert 0.35 < f < 0.65
            assert np.linalg.norm(r + f * (t - r) - pipe) < 1e-6  # on the segment


def test_actuation_noise_is_off_by_default_and_seeded_when_on():
    with OfficeWorld(32) as w:
        w.reset(np.random.default_rng(0))
        w.pose = np.array([3.0, 2.5, 0.0])
        assert w.step((0.0, 10.0, 0.0)).pose[0] == pytest.approx(3.1, abs=1e-6)
    with OfficeWorld(32) as w:
        w.reset(np.random.default_rng(5))
        exact = w.step((10.0, 10.0, 0.0)).pose
    with OfficeWorld(32, actuation_noise=0.1) as w:
        poses = []
        for _ in range(2):
            w.reset(np.random.default_rng(5))
            poses.append(w.step((10.0, 10.0, 0.0)).pose)
        assert np.array_equal(poses[0], poses[1])
        assert not np.allclose(poses[0], exact, atol=1e-4)


def test_the_unseen_targets_load_and_render():
    with office.OfficeWorld(image_size=16, targets=office.UNSEEN_TARGETS) as w:
        for t in range(len(office.UNSEEN_TARGETS)):
            obs = w.reset(np.random.default_rng(t), target_id=t)
            assert obs.image.shape == (16, 16, 3) and w.target_radius > 0.05


@pytest.mark.parametrize("gap", [office.NEAR_GAP, office.FAR_GAP])
def test_near_and_far_starts_face_the_target_at_their_gap(gap):
    with OfficeWorld(64, segmentation=True) as w:
        for seed in range(8):
            obs = w.reset(np.random.default_rng(seed), gap=gap)
            g = geometry.goal_gap(obs.pose, obs.target_xy, w.target_radius)
            assert gap[0] <= g <= gap[1] + 0.011
            assert abs(geometry.bearing(obs.pose, obs.target_xy)) <= office.FACING_JITTER + 1e-6
            assert (obs.classes == office.CLASSES.index("target")).any(), f"target not in view, seed {seed}"


def test_a_world_leaves_no_temporary_files_even_unclosed():
    """Collect's worker processes exit without closing their worlds."""
    w = OfficeWorld(32)
    assert not os.path.exists(w._tmp)
    assert w.reset(np.random.default_rng(0)).image.shape == (32, 32, 3)
    w.close()

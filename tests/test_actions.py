import numpy as np
import pytest

from dreamjax import actions as A


def test_bounds_match_the_paper():
    assert A.LOW.tolist() == [-30.0, 0.0, -30.0]
    assert A.HIGH.tolist() == [30.0, 20.0, 30.0]


def test_unit_scaling_round_trip_and_corners():
    np.testing.assert_allclose(A.to_unit(A.LOW), [-1, -1, -1])
    np.testing.assert_allclose(A.to_unit(A.HIGH), [1, 1, 1])
    np.testing.assert_allclose(A.to_unit(np.array([0.0, 10.0, 15.0])), [0.0, 0.0, 0.5])
    a = np.array([[12.0, 3.0, -29.0]], np.float32)
    np.testing.assert_allclose(A.from_unit(A.to_unit(a)), a, atol=1e-5)


def test_pose_change_by_hand_in_numpy_and_jax():
    import jax.numpy as jnp
    a = np.array([[90.0, 10.0, 0.0], [0.0, 20.0, -30.0], [30.0, 0.0, -30.0], [-60.0 / 2, 4.0, 10.0]], np.float32)
    want = [[0.0, 10.0, 90.0], [20.0, 0.0, -30.0], [0.0, 0.0, 0.0], [4.0 * np.cos(np.pi / 6), -2.0, -20.0]]
    np.testing.assert_allclose(A.pose_change(a), want, atol=1e-5)
    np.testing.assert_allclose(np.asarray(A.pose_change(jnp.asarray(a), jnp)), want, atol=1e-5)
    assert np.abs(A.pose_change(np.stack([A.LOW, A.HIGH])) / A.POSE_SCALE).max() <= 1.0


def test_compose_moves_as_the_two_actions_do_one_after_the_other():
    """The composed action's pose change is where geometry.apply_action takes the robot
    with a1 then a2, in the frame of its starting pose (numpy and jax alike)."""
    import jax.numpy as jnp
    from dreamjax import geometry
    rng = np.random.default_rng(0)
    a1, a2 = (rng.uniform(A.LOW, A.HIGH, (20, 3)) for _ in range(2))
    a1[0], a2[0] = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)  # no motion at all composes to no motion
    start = np.array([1.0, 2.0, 0.7])
    for i in range(20):
        end = geometry.apply_action(geometry.apply_action(start, a1[i])[0], a2[i])[0]
        d, c, s = 100 * (end[:2] - start[:2]), np.cos(start[2]), np.sin(start[2])
        turn = np.degrees(end[2] - start[2])
        for got in (A.pose_change(A.compose(a1[i], a2[i])), np.asarray(A.pose_change(A.compose(
                jnp.asarray(a1[i]), jnp.asarray(a2[i]), jnp), jnp))):
            np.testing.assert_allclose(got[:2], [c * d[0] + s * d[1], -s * d[0] + c * d[1]], atol=1e-3)
            assert abs((got[2] - turn + 180) % 360 - 180) < 1e-3
    assert abs(A.compose(A.HIGH, A.HIGH)[2] + A.compose(A.HIGH, A.HIGH)[0]) == pytest.approx(120.0)


@pytest.mark.parametrize("bad, message", [
    ([np.nan, 10, 0], "non-finite d_alpha_deg"),
    ([0, np.inf, 0], "non-finite d_v_cm"),
    ([31, 10, 0], "d_alpha_deg=31 .* outside \\[-30, 30\\]"),
    ([0, -1, 0], "d_v_cm=-1 .* outside \\[0, 20\\]"),
    ([0, 10, -45], "d_omega_deg=-45"),
])
def test_check_rejects_bad_actions_naming_the_component(bad, message):
    with pytest.raises(ValueError, match=message):
        A.check(np.array(bad, dtype=np.float64), "here")


def test_check_rejects_wrong_shape():
    with pytest.raises(ValueError, match="expected shape"):
        A.check(np.zeros((4, 2)))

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

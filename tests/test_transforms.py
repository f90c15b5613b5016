"""Group axioms and conversions of harvest_core.transforms (property tests over random poses)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from harvest_core.errors import InputError
from harvest_core.transforms import (
    Transform,
    rotation_angle,
    rotation_from_axes,
    rotation_from_rotvec,
    rotations_from_rotvecs,
    rotvec_from_rotation,
    rotvecs_from_rotations,
)

seeds = st.integers(min_value=0, max_value=2**32 - 1)


def rand(seed: int) -> Transform:
    return Transform.random(np.random.default_rng(seed))


@settings(max_examples=200, deadline=None)
@given(seeds, seeds, seeds)
def test_associativity(a, b, c):
    x, y, z = rand(a), rand(b), rand(c)
    assert ((x @ y) @ z).almost_equal(x @ (y @ z), atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(seeds)
def test_identity_and_inverse(a):
    x = rand(a)
    e = Transform.identity()
    assert (x @ e).almost_equal(x) and (e @ x).almost_equal(x)
    assert (x @ x.inverse()).almost_equal(e, atol=1e-12)
    assert (x.inverse() @ x).almost_equal(e, atol=1e-12)
    assert x.inverse().inverse().almost_equal(x, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(seeds, seeds)
def test_inverse_of_product_and_action(a, b):
    x, y = rand(a), rand(b)
    assert (x @ y).inverse().almost_equal(y.inverse() @ x.inverse(), atol=1e-12)
    p = np.random.default_rng(a).normal(size=(7, 3))
    np.testing.assert_allclose((x @ y).apply(p), x.apply(y.apply(p)), atol=1e-12)
    np.testing.assert_allclose((x @ y).as_matrix(), x.as_matrix() @ y.as_matrix(), atol=1e-12)


@settings(max_examples=300, deadline=None)
@given(seeds)
def test_conversions_round_trip(a):
    x = rand(a)
    assert Transform.from_matrix(x.as_matrix()).almost_equal(x)
    assert Transform.from_ur_pose(x.as_ur_pose()).almost_equal(x, atol=1e-9)
    assert Transform.from_quaternion(x.as_quaternion(), x.translation).almost_equal(x, atol=1e-9)
    assert Transform.from_dict(x.to_dict()).almost_equal(x, atol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-4, 0.5, np.pi / 2, np.pi - 1e-4, np.pi - 1e-8, np.pi])
def test_rotvec_edge_angles(angle, rng):
    for _ in range(20):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        r = rotation_from_rotvec(axis * angle)
        np.testing.assert_allclose(rotation_from_rotvec(rotvec_from_rotation(r)), r, atol=1e-7)
        assert rotation_angle(r) == pytest.approx(angle, abs=1e-7)


def test_monogram_convention_reads_right():
    # base B, tool T 1 m up; camera C 0.1 m along the tool's x axis
    X_B_T = Transform(np.eye(3), [0, 0, 1.0])
    X_T_C = Transform(rotation_from_rotvec([0, 0, np.pi / 2]), [0.1, 0, 0])
    X_B_C = X_B_T @ X_T_C
    # camera origin in base
    np.testing.assert_allclose(X_B_C.apply([0, 0, 0]), [0.1, 0, 1.0])
    # a point 1 m ahead on the camera's x axis lies along base +y (rotated 90 deg)
    np.testing.assert_allclose(X_B_C.apply([1, 0, 0]), [0.1, 1.0, 1.0], atol=1e-12)


def test_rotation_from_axes_is_right_handed():
    r = rotation_from_axes(z=[0, 0, 2.0], x=[1, 1, 0])
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    np.testing.assert_allclose(r[:, 2], [0, 0, 1])
    with pytest.raises(InputError, match="parallel"):
        rotation_from_axes(x=[1, 0, 0], y=[2, 0, 0])


def test_bad_input_is_rejected_clearly():
    with pytest.raises(InputError, match="orthonormal"):
        Transform(np.ones((3, 3)), np.zeros(3))
    with pytest.raises(InputError, match="NaN"):
        Transform(np.eye(3), [np.nan, 0, 0])
    with pytest.raises(InputError, match="4x4"):
        Transform.from_matrix(np.eye(3))
    with pytest.raises(InputError, match="shape"):
        Transform().apply(np.zeros((3, 4)))
    reflection = np.diag([1.0, 1.0, -1.0])
    with pytest.raises(InputError):
        Transform(reflection, np.zeros(3))


def test_values_are_immutable():
    x = Transform()
    with pytest.raises(ValueError):
        x.translation[0] = 1.0


def test_look_at_points_z_at_the_target_with_y_down():
    from harvest_core.transforms import look_at

    X = look_at([0.3, -1.0, 0.5], [0.3, 0.0, 0.5])
    np.testing.assert_allclose(X.rotation[:, 2], [0, 1, 0], atol=1e-12)  # +Z forward
    np.testing.assert_allclose(X.rotation[:, 1], [0, 0, -1], atol=1e-12)  # +Y down
    np.testing.assert_allclose(X.translation, [0.3, -1.0, 0.5])
    rolled = look_at([0.3, -1.0, 0.5], [0.3, 0.0, 0.5], roll_rad=0.3)
    np.testing.assert_allclose(rolled.rotation[:, 2], X.rotation[:, 2], atol=1e-12)
    assert rotation_angle(X.rotation.T @ rolled.rotation) == pytest.approx(0.3)
    straight_down = look_at([0, 0, 1.0], [0, 0, 0])  # degenerate up: still a proper frame
    np.testing.assert_allclose(straight_down.rotation[:, 2], [0, 0, -1], atol=1e-12)
    with pytest.raises(InputError, match="coincide"):
        look_at([1, 2, 3], [1, 2, 3])


def test_batched_rotation_helpers_agree_with_the_single_ones_and_keep_the_batch_shape():
    rng = np.random.default_rng(7)
    w = rng.normal(size=(4, 5, 3))
    R = rotations_from_rotvecs(w)
    assert R.shape == (4, 5, 3, 3)
    assert np.allclose(R[2, 3], rotation_from_rotvec(w[2, 3]), atol=1e-15)
    back = rotvecs_from_rotations(R)
    assert back.shape == (4, 5, 3)
    assert np.allclose(back[1, 4], rotvec_from_rotation(R[1, 4]), atol=1e-15)
    small = w / np.linalg.norm(w, axis=-1, keepdims=True)  # angle 1 rad < pi: the vector comes back
    assert np.allclose(rotvecs_from_rotations(rotations_from_rotvecs(small)), small, atol=1e-12)

"""legtrack.rotations against scipy.spatial.transform.Rotation (an independent implementation).

scipy stores quaternions scalar LAST; ``_sp(q)`` converts ours ``[w, x, y, z]``.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from legtrack import rotations as r

finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
quat_raw = arrays(np.float64, (4,), elements=finite).filter(lambda q: np.linalg.norm(q) > 1e-3)
unit_quat = quat_raw.map(lambda q: q / np.linalg.norm(q))
vec3 = arrays(np.float64, (3,), elements=st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False))
nonzero_vec3 = vec3.filter(lambda v: np.linalg.norm(v) > 1e-3)
# Rotation vectors with angle < pi (the log map's range).
rotvec = arrays(np.float64, (3,), elements=st.floats(-1.8, 1.8, allow_nan=False)).filter(
    lambda v: np.linalg.norm(v) < np.pi - 1e-6)

SETTINGS = settings(max_examples=60, deadline=None)


def _sp(q) -> Rotation:
    q = np.asarray(q, float)
    return Rotation.from_quat(q[..., [1, 2, 3, 0]])


def _ours(rot: Rotation) -> np.ndarray:
    return rot.as_quat()[..., [3, 0, 1, 2]]


def _same_rotation(q1, q2, atol=1e-9):
    q1, q2 = np.asarray(q1), np.asarray(q2)
    assert min(np.max(np.abs(q1 - q2)), np.max(np.abs(q1 + q2))) < atol, (q1, q2)


@SETTINGS
@given(unit_quat, unit_quat)
def test_product_matches_scipy_composition(p, q):
    # scipy: (a * b).apply(v) == a.apply(b.apply(v)), the same order as Hamilton p * q.
    _same_rotation(r.quat_mul(p, q), _ours(_sp(p) * _sp(q)))


@SETTINGS
@given(unit_quat, unit_quat, unit_quat)
def test_product_is_associative_and_composes_frames(p, q, s):
    np.testing.assert_allclose(r.quat_mul(r.quat_mul(p, q), s), r.quat_mul(p, r.quat_mul(q, s)), atol=1e-12)
    # q_a_c = q_a_b * q_b_c  <=>  R_a_c = R_a_b R_b_c
    np.testing.assert_allclose(r.quat_to_matrix(r.quat_mul(p, q)), r.quat_to_matrix(p) @ r.quat_to_matrix(q),
                               atol=1e-12)


@SETTINGS
@given(unit_quat)
def test_conjugate_is_inverse(q):
    _same_rotation(r.quat_conj(q), _ours(_sp(q).inv()))
    np.testing.assert_allclose(r.quat_positive(r.quat_mul(q, r.quat_conj(q))), r.IDENTITY, atol=1e-12)


@SETTINGS
@given(unit_quat, vec3)
def test_rotate_matches_scipy_apply(q, v):
    np.testing.assert_allclose(r.quat_rotate(q, v), _sp(q).apply(v), atol=1e-9)
    # v_a = q * v * conj(q), written out with quaternion products.
    pure = np.concatenate([[0.0], v])
    np.testing.assert_allclose(r.quat_mul(r.quat_mul(q, pure), r.quat_conj(q))[1:], r.quat_rotate(q, v), atol=1e-9)


def test_rotate_known_answer():
    # 90 deg about z maps x to y (right-handed).
    q = r.quat_from_axis_angle([0, 0, 1], np.pi / 2)
    np.testing.assert_allclose(r.quat_rotate(q, [1.0, 0, 0]), [0, 1.0, 0], atol=1e-15)
    np.testing.assert_allclose(q, [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)], atol=1e-15)



@pytest.mark.parametrize("call", [
    lambda: r.quat_rotate([1.0, 0, 0, 0], [1.0, 2.0, 3.0, 4.0]),
    lambda: r.quat_rotate(np.ones(5), [1.0, 0, 0]),
    lambda: r.quat_rotate(np.ones((3, 3)), np.ones((3, 3))),
    lambda: r.quat_mul(np.ones(5), r.IDENTITY),
    lambda: r.quat_mul(r.IDENTITY, np.ones((2, 3))),
    lambda: r.quat_mul(1.0, r.IDENTITY),
])
def test_products_reject_a_wrong_last_axis(call):
    # The per-component products would silently read the first components of a longer axis.
    with pytest.raises(ValueError, match=r"must have shape \(\.\.\., [34]\)"):
        call()

@SETTINGS
@given(quat_raw)
def test_to_matrix_matches_scipy_and_back(q):
    R = r.quat_to_matrix(q)
    np.testing.assert_allclose(R, _sp(q).as_matrix(), atol=1e-12)
    q2 = r.matrix_to_quat(R)
    assert q2[0] >= 0
    _same_rotation(q2, q / np.linalg.norm(q), atol=1e-9)
    np.testing.assert_allclose(q2, r.quat_positive(_ours(Rotation.from_matrix(R))), atol=1e-9)


def test_matrix_to_quat_all_branches_and_batch():
    rots = Rotation.from_rotvec([[np.pi, 0, 0], [0, np.pi, 0], [0, 0, np.pi], [0.1, 0.2, 0.3],
                                 [0, 0, 0], [np.pi - 1e-9, 1e-9, 0]])
    q = r.matrix_to_quat(rots.as_matrix().reshape(2, 3, 3, 3))
    assert q.shape == (2, 3, 4)
    np.testing.assert_allclose(r.quat_to_matrix(q).reshape(-1, 3, 3), rots.as_matrix(), atol=1e-9)


@SETTINGS
@given(rotvec)
def test_exp_log_match_scipy_rotvec(v):
    q = r.quat_exp(v)
    _same_rotation(q, _ours(Rotation.from_rotvec(v)), atol=1e-12)
    np.testing.assert_allclose(r.quat_log(q), v, atol=1e-9)
    np.testing.assert_allclose(r.quat_log(q), Rotation.from_rotvec(v).as_rotvec(), atol=1e-9)


def test_exp_log_small_angles():
    for ang in (0.0, 1e-12, 1e-9, 1e-6):
        v = np.array([ang, -ang, 0.5 * ang])
        np.testing.assert_allclose(r.quat_log(r.quat_exp(v)), v, atol=1e-15, rtol=1e-9)
        assert abs(np.linalg.norm(r.quat_exp(v)) - 1) < 1e-15


@SETTINGS
@given(unit_quat)
def test_log_is_shortest(q):
    v = r.quat_log(q)
    assert np.linalg.norm(v) <= np.pi + 1e-12
    _same_rotation(r.quat_exp(v), q, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(v), r.quat_angle_rad(q, r.IDENTITY), atol=1e-7)


@SETTINGS
@given(nonzero_vec3, nonzero_vec3)
def test_two_vector_rotation(a, b):
    q = r.quat_from_two_vectors(a, b)
    ua, ub = a / np.linalg.norm(a), b / np.linalg.norm(b)
    np.testing.assert_allclose(r.quat_rotate(q, ua), ub, atol=1e-7)
    # The shortest rotation: its angle is the angle between the vectors (scipy agrees).
    ang = np.arccos(np.clip(ua @ ub, -1, 1))
    np.testing.assert_allclose(r.quat_angle_rad(q, r.IDENTITY), ang, atol=1e-6)
    sp, _ = Rotation.align_vectors(ub[None], ua[None])
    if ang < np.pi - 1e-3:
        _same_rotation(q, _ours(sp), atol=1e-6)


def test_two_vector_antiparallel_and_zero():
    for a in ([1.0, 0, 0], [0, 0, 2.0], [1.0, 1.0, 1.0]):
        a = np.array(a)
        q = r.quat_from_two_vectors(a, -a)
        np.testing.assert_allclose(r.quat_rotate(q, a), -a, atol=1e-12)
    with pytest.raises(ValueError):
        r.quat_from_two_vectors([0, 0, 0], [1, 0, 0])


@settings(max_examples=40, deadline=None)
@given(unit_quat, st.integers(2, 8), st.integers(0, 2**31 - 1))
def test_davenport_exact(q, n, seed):
    rng = np.random.default_rng(seed)
    v_b = rng.normal(size=(n, 3))
    if np.max(np.linalg.norm(np.cross(v_b[0], v_b), axis=1) / np.linalg.norm(v_b, axis=1)) < 0.05:
        v_b[1] = np.cross(v_b[0], [0.3, -0.5, 0.8]) + v_b[0]
    v_a = r.quat_rotate(q, v_b) * rng.uniform(0.5, 3.0, size=(n, 1))  # lengths do not matter
    q_est = r.davenport_q_method(v_a, v_b)
    assert q_est[0] >= 0
    _same_rotation(q_est, q, atol=1e-6)


@settings(max_examples=30, deadline=None)
@given(unit_quat, st.integers(0, 2**31 - 1))
def test_davenport_noisy_matches_scipy_align_vectors(q, seed):
    rng = np.random.default_rng(seed)
    v_b = rng.normal(size=(20, 3))
    v_b /= np.linalg.norm(v_b, axis=1, keepdims=True)
    v_a = r.quat_rotate(q, v_b) + 0.05 * rng.normal(size=(20, 3))
    v_a /= np.linalg.norm(v_a, axis=1, keepdims=True)
    w = rng.uniform(0.2, 2.0, size=20)
    q_est = r.davenport_q_method(v_a, v_b, w)
    sp, _ = Rotation.align_vectors(v_a, v_b, weights=w)  # minimises the same weighted loss
    _same_rotation(q_est, _ours(sp), atol=1e-6)
    assert r.quat_angle_rad(q_est, q) < np.deg2rad(5)


def test_davenport_degenerate_inputs_raise():
    a = np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [-1.0, -2.0, -3.0]])
    with pytest.raises(ValueError, match="parallel"):
        r.davenport_q_method(a, a)
    with pytest.raises(ValueError, match="parallel"):
        r.davenport_q_method([[1, 0, 0], [0, 1, 0]], [[1, 0, 0], [2, 0, 0]])
    with pytest.raises(ValueError, match="two"):
        r.davenport_q_method([[1, 0, 0]], [[1, 0, 0]])
    with pytest.raises(ValueError, match="zero"):
        r.davenport_q_method([[1, 0, 0], [0, 0, 0]], [[1, 0, 0], [0, 1, 0]])
    with pytest.raises(ValueError):
        r.davenport_q_method(np.ones((3, 3)), np.ones((4, 3)))


@SETTINGS
@given(unit_quat, unit_quat, st.floats(0.0, 1.0))
def test_slerp_matches_scipy(q0, q1, t):
    from scipy.spatial.transform import Slerp
    q1 = np.where(q0 @ q1 < 0, -q1, q1)
    expected = Slerp([0.0, 1.0], _sp(np.stack([q0, q1])))([t])[0]
    _same_rotation(r.quat_slerp(q0, q1, t), _ours(expected), atol=1e-7)


def test_broadcasting_over_leading_axes():
    rng = np.random.default_rng(3)
    q = r.quat_normalize(rng.normal(size=(5, 2, 4)))
    v = rng.normal(size=(5, 2, 3))
    assert r.quat_rotate(q, v).shape == (5, 2, 3)
    np.testing.assert_allclose(r.quat_rotate(q, v), _sp(q.reshape(-1, 4)).apply(v.reshape(-1, 3)).reshape(5, 2, 3),
                               atol=1e-12)
    assert r.quat_to_matrix(q).shape == (5, 2, 3, 3)
    assert r.quat_log(q).shape == (5, 2, 3)
    np.testing.assert_allclose(r.quat_mul(q, r.quat_conj(q))[..., 0], 1.0)
    with pytest.raises(ValueError):
        r.quat_normalize(np.zeros(4))


def test_angle_between_orientations_is_exact_near_zero_and_pi():
    rng = np.random.default_rng(11)
    q = r.quat_normalize(rng.standard_normal((500, 4)))
    assert np.all(r.quat_angle_rad(q, q) < 1e-14)
    assert np.all(r.quat_angle_rad(q, -q) < 1e-14)                    # the same rotation
    for ang in (1e-9, 1e-4, 1.0, np.pi - 1e-6):
        axis = rng.standard_normal((500, 3))
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        p = r.quat_mul(q, r.quat_from_rotvec(axis * ang))
        np.testing.assert_allclose(r.quat_angle_rad(q, p), ang, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(r.quat_angle_rad(q, p), (_sp(q).inv() * _sp(p)).magnitude(), rtol=1e-9, atol=1e-15)

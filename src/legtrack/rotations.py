"""Quaternions and rotations, in the project's one convention.

Hamilton quaternions, scalar first ``[w, x, y, z]``. ``q_a_b`` maps a vector
expressed in frame ``b`` to frame ``a``: ``v_a = q_a_b * v_b * conj(q_a_b)``
(the same as ``R_a_b @ v_b`` with ``R_a_b = quat_to_matrix(q_a_b)``).
Composition follows the frame names: ``q_a_c = quat_mul(q_a_b, q_b_c)``.

Every function broadcasts over leading axes: quaternions are ``(..., 4)``,
vectors ``(..., 3)``, matrices ``(..., 3, 3)``. Inputs are not modified.

Note on scipy: ``scipy.spatial.transform.Rotation`` stores quaternions scalar
*last*; ``Rotation.from_quat(q[..., [1, 2, 3, 0]])`` gives the same rotation as
``quat_to_matrix(q)``.
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "quat_mul", "quat_conj", "quat_normalize", "quat_positive", "quat_rotate",
    "quat_to_matrix", "matrix_to_quat", "quat_from_rotvec", "quat_to_rotvec",
    "quat_exp", "quat_log", "quat_from_two_vectors", "davenport_q_method",
    "quat_angle_rad", "quat_slerp", "quat_from_axis_angle", "IDENTITY",
]

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def _f(a) -> np.ndarray:
    return np.asarray(a, dtype=float)


def _last_axis(a: np.ndarray, n: int, name: str) -> None:
    # The per-component products below would read the first n components of any longer axis.
    if a.ndim == 0 or a.shape[-1] != n:
        raise ValueError(f"{name} must have shape (..., {n}), got {a.shape}")


def quat_mul(p, q) -> np.ndarray:
    """Hamilton product ``p * q``, shape ``(..., 4)`` (the exact bilinear product, unit or not)."""
    p, q = _f(p), _f(q)
    _last_axis(p, 4, "p")
    _last_axis(q, 4, "q")
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(np.broadcast_shapes(p.shape[:-1], q.shape[:-1]) + (4,))
    out[..., 0] = pw * qw - px * qx - py * qy - pz * qz
    out[..., 1] = pw * qx + px * qw + py * qz - pz * qy
    out[..., 2] = pw * qy - px * qz + py * qw + pz * qx
    out[..., 3] = pw * qz + px * qy - py * qx + pz * qw
    return out


def quat_conj(q) -> np.ndarray:
    """Conjugate ``[w, -x, -y, -z]`` (the inverse of a unit quaternion): ``q_b_a`` from ``q_a_b``."""
    q = _f(q)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_normalize(q) -> np.ndarray:
    """Scale to unit norm. Raises ``ValueError`` for a zero quaternion."""
    q = _f(q)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n == 0):
        raise ValueError("cannot normalise a zero quaternion")
    return q / n


def quat_positive(q) -> np.ndarray:
    """The same rotation with ``w >= 0`` (the sign writers use)."""
    q = _f(q)
    s = np.where(q[..., :1] < 0, -1.0, 1.0)
    return q * s


def quat_to_matrix(q) -> np.ndarray:
    """Rotation matrix ``R_a_b`` of unit ``q_a_b``, shape ``(..., 3, 3)``."""
    q = quat_normalize(q)
    w, x, y, z = np.moveaxis(q, -1, 0)
    R = np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], axis=-1)
    return R.reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(R) -> np.ndarray:
    """Unit quaternion (``w >= 0``) of rotation matrix ``R``, shape ``(..., 4)``.

    Uses the largest-diagonal branch (Shepperd's method), stable for every rotation;
    vectorised over the leading axes.
    """
    R = _f(R)
    shape = R.shape[:-2]
    m = R.reshape(-1, 3, 3)
    m00, m01, m02 = m[:, 0, 0], m[:, 0, 1], m[:, 0, 2]
    m10, m11, m12 = m[:, 1, 0], m[:, 1, 1], m[:, 1, 2]
    m20, m21, m22 = m[:, 2, 0], m[:, 2, 1], m[:, 2, 2]
    tr = m00 + m11 + m22
    k = np.argmax(np.stack([m00, m11, m22, tr], axis=1), axis=1)
    # 4|q_i|^2 for the branch's largest component, then the other three from off-diagonals.
    big = np.choose(k, [1.0 + m00 - m11 - m22, 1.0 + m11 - m00 - m22, 1.0 + m22 - m00 - m11, 1.0 + tr])
    s = 2.0 * np.sqrt(np.maximum(big, 1e-300))
    cand = np.stack([
        np.stack([(m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s], axis=1),  # x largest
        np.stack([(m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s], axis=1),  # y largest
        np.stack([(m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s], axis=1),  # z largest
        np.stack([0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s], axis=1),  # w largest
    ], axis=0)
    out = cand[k, np.arange(m.shape[0])]
    out = quat_positive(quat_normalize(out))
    return out.reshape(shape + (4,))


def quat_rotate(q, v) -> np.ndarray:
    """Rotate vectors by unit quaternions: ``R(q) @ v``; shapes ``(..., 4)``, ``(..., 3)``.

    ``q`` must be of unit norm: the formula (``v + w t + u x t``, ``t = 2 u x v``) equals the
    sandwich ``q * v * conj(q)`` only on the unit sphere, and is not normalised here.
    """
    q, v = _f(q), _f(v)
    _last_axis(q, 4, "q")
    _last_axis(v, 3, "v")
    # v + w t + u x t with t = 2 u x v, the cross products written out per component
    # (the same products and sums as np.cross, without its axis moves)
    w, ux, uy, uz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    tx = 2.0 * (uy * vz - uz * vy)
    ty = 2.0 * (uz * vx - ux * vz)
    tz = 2.0 * (ux * vy - uy * vx)
    out = np.empty(np.broadcast_shapes(q.shape[:-1], v.shape[:-1]) + (3,))
    out[..., 0] = vx + w * tx + (uy * tz - uz * ty)
    out[..., 1] = vy + w * ty + (uz * tx - ux * tz)
    out[..., 2] = vz + w * tz + (ux * ty - uy * tx)
    return out


def quat_from_rotvec(rotvec) -> np.ndarray:
    """Quaternion of a rotation vector (axis times angle in rad), shape ``(..., 4)``."""
    r = _f(rotvec)
    ang = np.linalg.norm(r, axis=-1, keepdims=True)
    half = 0.5 * ang
    # sin(x/2)/x, with its Taylor series near zero.
    small = ang < 1e-8
    safe = np.where(small, 1.0, ang)
    k = np.where(small, 0.5 - ang * ang / 48.0, np.sin(half) / safe)
    return np.concatenate([np.cos(half), k * r], axis=-1)


def quat_to_rotvec(q) -> np.ndarray:
    """Rotation vector (rad) of a unit quaternion, the shortest one (angle in [0, pi])."""
    q = quat_positive(quat_normalize(q))
    w = np.clip(q[..., :1], -1.0, 1.0)
    u = q[..., 1:]
    s = np.linalg.norm(u, axis=-1, keepdims=True)
    ang = 2.0 * np.arctan2(s, w)
    small = s < 1e-12
    k = np.where(small, 2.0 / np.where(small, w, 1.0), ang / np.where(small, 1.0, s))
    return k * u


def quat_exp(rotvec) -> np.ndarray:
    """Exponential map from the tangent space: ``exp(rotvec / 2)`` as a unit quaternion.

    Same as :func:`quat_from_rotvec`; named for use in filters (``q + d = q * exp(d)``).
    """
    return quat_from_rotvec(rotvec)


def quat_log(q) -> np.ndarray:
    """Logarithmic map to the tangent space (rotation vector, rad); inverse of :func:`quat_exp`."""
    return quat_to_rotvec(q)


def quat_from_axis_angle(axis, angle_rad) -> np.ndarray:
    """Quaternion for a rotation by ``angle_rad`` about ``axis`` (need not be unit)."""
    axis = _f(axis)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    return quat_from_rotvec(axis * np.asarray(angle_rad, float)[..., None])


def quat_angle_rad(q_a, q_b) -> np.ndarray:
    """Angle (rad, in [0, pi]) of the rotation between two orientations.

    ``2 atan2(|v|, |w|)`` of the relative quaternion ``conj(q_a) q_b``: exact to round-off at
    every angle (``2 acos(|q_a . q_b|)`` loses half the digits near 0: ~3e-8 rad for equal
    inputs)."""
    rel = quat_mul(quat_conj(quat_normalize(q_a)), quat_normalize(q_b))
    return 2.0 * np.arctan2(np.sqrt(np.sum(rel[..., 1:] ** 2, axis=-1)), np.abs(rel[..., 0]))


def quat_slerp(q0, q1, t) -> np.ndarray:
    """Spherical linear interpolation from ``q0`` (t=0) to ``q1`` (t=1), shortest path."""
    q0, q1 = quat_normalize(q0), quat_normalize(q1)
    t = np.asarray(t, float)[..., None]
    d = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(d < 0, -q1, q1)
    rel = quat_mul(quat_conj(q0), q1)
    return quat_normalize(quat_mul(q0, quat_exp(t * quat_log(rel))))


def quat_from_two_vectors(v_from, v_to) -> np.ndarray:
    """Shortest rotation ``q`` with ``quat_rotate(q, v_from) || v_to``.

    Raises ``ValueError`` for a zero vector. For antiparallel vectors a rotation by pi
    about an axis perpendicular to ``v_from`` is returned.
    """
    a, b = _f(v_from), _f(v_to)
    na, nb = np.linalg.norm(a, axis=-1, keepdims=True), np.linalg.norm(b, axis=-1, keepdims=True)
    if np.any(na == 0) or np.any(nb == 0):
        raise ValueError("cannot find the rotation between zero vectors")
    a, b = a / na, b / nb
    d = np.sum(a * b, axis=-1, keepdims=True)
    c = np.cross(a, b)
    q = np.concatenate([1.0 + d, c], axis=-1)
    anti = (1.0 + d)[..., 0] < 1e-10
    if np.any(anti):
        # Perpendicular axis: cross with the basis vector least aligned with a.
        aa = np.atleast_2d(a)
        qq = np.atleast_2d(q).copy()
        for i in np.flatnonzero(np.atleast_1d(anti)):
            e = np.zeros(3)
            e[np.argmin(np.abs(aa[i]))] = 1.0
            ax = np.cross(aa[i], e)
            qq[i] = np.concatenate([[0.0], ax / np.linalg.norm(ax)])
        q = qq.reshape(q.shape)
    return quat_positive(quat_normalize(q))


def davenport_q_method(v_a, v_b, weights=None) -> np.ndarray:
    """Solve Wahba's problem: ``q_a_b`` minimising ``sum w_i |v_a_i - R(q_a_b) v_b_i|^2``.

    Parameters
    ----------
    v_a : array_like, shape (N, 3)
        Directions expressed in frame ``a`` (normalised internally).
    v_b : array_like, shape (N, 3)
        The same directions expressed in frame ``b``.
    weights : array_like, shape (N,), optional
        Non-negative weights (default all one).

    Returns
    -------
    q_a_b : ndarray, shape (4,)
        Unit quaternion, ``w >= 0``.

    Raises
    ------
    ValueError
        Fewer than two vectors, a zero vector, or all vectors parallel (the rotation
        about them is then undetermined).
    """
    A, B = np.atleast_2d(_f(v_a)), np.atleast_2d(_f(v_b))
    if A.shape != B.shape or A.shape[-1] != 3:
        raise ValueError(f"v_a and v_b must both be (N, 3); got {A.shape} and {B.shape}")
    if A.shape[0] < 2:
        raise ValueError("Wahba's problem needs at least two vector pairs")
    na, nb = np.linalg.norm(A, axis=1), np.linalg.norm(B, axis=1)
    if np.any(na == 0) or np.any(nb == 0):
        raise ValueError("Wahba's problem: a vector has zero length")
    A, B = A / na[:, None], B / nb[:, None]
    w = np.ones(A.shape[0]) if weights is None else _f(weights)
    if np.linalg.matrix_rank(np.cross(A[0], A), tol=1e-6) == 0 or \
            np.max(np.linalg.norm(np.cross(A[0], A), axis=1)) < 1e-6 or \
            np.max(np.linalg.norm(np.cross(B[0], B), axis=1)) < 1e-6:
        raise ValueError("Wahba's problem: all vectors are parallel, the rotation about them is undetermined")
    # Attitude profile matrix; Davenport's K matrix; q = eigenvector of the largest eigenvalue.
    Bm = (w[:, None, None] * A[:, :, None] * B[:, None, :]).sum(axis=0)  # sum w a b^T
    S = Bm + Bm.T
    sigma = np.trace(Bm)
    z = np.array([Bm[1, 2] - Bm[2, 1], Bm[2, 0] - Bm[0, 2], Bm[0, 1] - Bm[1, 0]])
    K = np.empty((4, 4))
    K[0, 0] = sigma
    K[0, 1:] = z
    K[1:, 0] = z
    K[1:, 1:] = S - sigma * np.eye(3)
    vals, vecs = np.linalg.eigh(K)
    q = vecs[:, np.argmax(vals)]
    # K's eigenvector is q_b_a in the [w, x, y, z] Hamilton convention for a = R b with
    # this sign of z; conjugate to return q_a_b.
    q = quat_conj(q)
    return quat_positive(quat_normalize(q))

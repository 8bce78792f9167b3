"""Offline Rauch-Tung-Striebel smoothing of the camera's depth filter (batch only).

The depth filter (:class:`~legtrack.camera.depth.DepthFilter`) runs forward, frame by frame:
its predictions feed the identification of the next frame, so it stays causal. After the
whole video, the batch tracker (:func:`~legtrack.camera.track.track_camera`) runs a
Rauch-Tung-Striebel backward pass over the filter's stored priors and posteriors, so that
every frame's depths use the frames after it as well as those before.

The filter's prediction from frame ``k-1`` to ``k`` is linear: a marker reset after a gap
(``DepthFilter.reset_marker``: the marker's depth and rate replaced by a fresh guess,
uncorrelated) is ``x' = T x + u`` (``T`` the identity with that marker's rows zeroed, ``u``
the new depth), then the constant-velocity step ``F``. So ``x_prior[k] = A[k] x_post[k-1] +
c`` with ``A[k] = F T`` and the filter's ``P_prior[k] = A P_post[k-1] A^T + Q'`` (``Q'`` the
process noise plus the reset's own variance), and the smoother is, backwards from the last
frame of a stretch::

    C[k]   = P_post[k] A[k+1]^T P_prior[k+1]^-1
    x_s[k] = x_post[k] + C[k] (x_s[k+1] - x_prior[k+1])
    P_s[k] = P_post[k] + C[k] (P_s[k+1] - P_prior[k+1]) C[k]^T

A reset is part of ``A`` (the reset marker's past gets nothing from its new track, the
other markers keep their link), so a stretch ends only where the filter has no
predecessor (its first frame). The measurement model (the iterated EKF's linearisation
and its outlier rejection) enters only through the stored posteriors: this is an EKF-RTS
smoother, the measurements linearised once, at the forward pass's posteriors, not at the
smoothed states. That is an approximation where the distance equations are curved over the
posterior's spread (far, small markers); the consistent version is an iterated smoother
(re-linearise at the smoothed states, filter and smooth again until they stop moving), which
this is not.
"""
from __future__ import annotations

import numpy as np


def rts_smooth(x_prior: np.ndarray, P_prior: np.ndarray, x_post: np.ndarray, P_post: np.ndarray,
               A: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rauch-Tung-Striebel backward pass over a forward Kalman filter's stored states.

    Parameters
    ----------
    x_prior, x_post : ndarray (N, n)
        The filter's predicted and updated states at each of ``N`` steps.
    P_prior, P_post : ndarray (N, n, n)
        Their covariances.
    A : ndarray (N, n, n)
        ``A[k]`` maps the posterior of step ``k-1`` to the prior of step ``k``
        (``x_prior[k] = A[k] x_post[k-1] + c``); ``A[k]`` is unused where ``start[k]``.
    start : ndarray (N,) bool
        Step ``k`` has no predecessor (a stretch starts there; step 0 always does).

    Returns
    -------
    x_s : ndarray (N, n)
    P_s : ndarray (N, n, n)
        Smoothed states and covariances (equal to the posterior at each stretch's last step).

    Notes
    -----
    States with zero prior variance (held fixed, e.g. the lengths when they are trusted)
    carry nothing backwards: ``P_prior^-1`` is taken on the states with a variance.
    """
    x_prior, x_post = np.asarray(x_prior, float), np.asarray(x_post, float)
    P_prior, P_post, A = np.asarray(P_prior, float), np.asarray(P_post, float), np.asarray(A, float)
    start = np.asarray(start, bool)
    N = x_post.shape[0]
    x_s, P_s = x_post.copy(), P_post.copy()
    Ct_all = gains_transposed(P_prior, P_post, A, start)
    for k in range(N - 2, -1, -1):
        Ct = Ct_all[k]
        if Ct is None:
            continue  # the last step of its stretch (the smoothed state is the posterior), or nothing to carry
        C = Ct.T
        x_s[k] = x_post[k] + C @ (x_s[k + 1] - x_prior[k + 1])
        P = P_post[k] + C @ (P_s[k + 1] - P_prior[k + 1]) @ Ct
        P_s[k] = 0.5 * (P + P.T)
    return x_s, P_s


def gains_transposed(P_prior: np.ndarray, P_post: np.ndarray, A: np.ndarray, start: np.ndarray) -> list:
    """The smoother's gains ``C[k]^T = P_prior[k+1]^-1 A[k+1] P_post[k]`` of every step (on the
    states with a prior variance; ``P_prior`` symmetric), None where ``start[k + 1]`` or no
    state has a variance (and at the last step).

    They use the forward pass's states only, so they are solved before the backward pass, all
    steps with the same states held fixed in one stacked ``np.linalg.solve`` and ``A P_post`` in
    one stacked product: NumPy runs the same LAPACK and BLAS call on each matrix of a stack as
    on one matrix alone, so every gain is the same to the bit as solved step by step.

    Returns
    -------
    list of N (ndarray (n, n) or None)
    """
    N = P_post.shape[0]
    out: list = [None] * N
    if N < 2:
        return out
    ks = np.flatnonzero(~start[1:])                      # steps k whose k + 1 continues the stretch
    if ks.size == 0:
        return out
    act_mask = np.diagonal(P_prior[ks + 1], axis1=1, axis2=2) > 0.0
    AP = A[ks + 1] @ P_post[ks]
    groups: dict = {}
    for j, m in enumerate(act_mask):
        groups.setdefault(m.tobytes(), []).append(j)
    for key, js in groups.items():
        act = np.flatnonzero(np.frombuffer(key, bool))
        if act.size == 0:
            continue
        js = np.asarray(js)
        sel = ks[js] + 1
        Ct = np.zeros_like(AP[js])
        Ct[:, act] = np.linalg.solve(P_prior[sel][:, act][:, :, act], AP[js][:, act])
        for j, c in zip(js.tolist(), Ct):
            out[int(ks[j])] = c.copy()   # (a matrix of its own, as a gain solved alone is)
    return out


def smooth_depth_log(log: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Smooth the depth filter's per-frame record (:attr:`CameraTracker.depth_log`).

    Parameters
    ----------
    log : list of (DepthUpdate or None)
        One entry per frame: the frame's :class:`~legtrack.camera.depth.DepthUpdate`
        (``x_prior``, ``P_prior``, ``x_post``, ``P_post``, ``A``; ``A`` None at the filter's
        first frame), None where the filter had no state.

    Returns
    -------
    have : ndarray (F,) bool
        Frames with a filter state.
    x_s : ndarray (F, n)
    P_s : ndarray (F, n, n)
        Smoothed states and covariances (NaN where not ``have``).
    """
    F = len(log)
    have = np.array([u is not None for u in log], bool)
    idx = np.flatnonzero(have)
    if idx.size == 0:
        return have, np.full((F, 0), np.nan), np.full((F, 0, 0), np.nan)
    n = log[idx[0]].x_post.shape[0]
    ups = [log[i] for i in idx]
    xpr = np.array([u.x_prior for u in ups])
    Ppr = np.array([u.P_prior for u in ups])
    xpo = np.array([u.x_post for u in ups])
    Ppo = np.array([u.P_post for u in ups])
    eye = np.eye(n)
    A = np.array([eye if u.A is None else u.A for u in ups])
    start = np.array([u.A is None for u in ups], bool)
    # a frame without a state between two with one (cannot happen once the filter runs,
    # kept for safety): the link is broken there
    start[1:] |= np.diff(idx) != 1
    start[0] = True
    xs, Ps = rts_smooth(xpr, Ppr, xpo, Ppo, A, start)
    x_out = np.full((F, n), np.nan)
    P_out = np.full((F, n, n), np.nan)
    x_out[idx], P_out[idx] = xs, Ps
    return have, x_out, P_out

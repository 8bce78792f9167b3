"""The causal hip filter one event at a time in numba (private): :class:`HipStepFilter`,
the twin of :class:`legtrack.fusion.hip.HipFilter` (its NumPy reference, same API and
state) for the live engine, where each step is one call on preallocated arrays. The steps
are those of the forward pass of ``_hip_kernel._smooth``."""
from __future__ import annotations

import numpy as np
from numba import njit

from ._hip_kernel import _camera_update6, _predict6


@njit(cache=True, error_model="numpy")
def _predict(x, P, u, t, t_s, q, Pn):
    """``HipFilter.predict`` in place: ``x (6,)``, ``P (6, 6)`` to ``t_s`` (s) with the held
    input ``u (3,)``; ``t (1,)`` the state's time; ``Pn (6, 6)`` scratch."""
    dt = t_s - t[0]
    for k in range(3):
        x[k] = x[k] + dt * x[3 + k]
        x[k] += 0.5 * dt * dt * u[k]
        x[3 + k] += dt * u[k]
    _predict6(P, dt, q, Pn)
    t[0] = t_s


@njit(cache=True, error_model="numpy")
def _set_input(u, a):
    """``HipFilter.set_input``: ``u = a``, or zero when ``a`` is not finite."""
    fin = np.isfinite(a[0]) and np.isfinite(a[1]) and np.isfinite(a[2])
    for k in range(3):
        u[k] = a[k] if fin else 0.0


@njit(cache=True, error_model="numpy")
def _update(x, P, n_rej, p, cov, floor, gate, max_rejects, C, S, Si, K, yv, Rm, A, AP):
    """``HipFilter.update`` in place: a camera hip ``p (3,)``, covariance ``cov (3, 3)`` (NaN
    entries: 0); ``n_rej (1,)`` the rejections in a row. Returns whether it was accepted.
    The rest: scratch."""
    for i in range(3):
        for j in range(3):
            C[i, j] = cov[i, j] if np.isfinite(cov[i, j]) else 0.0
    accept, n_rej[0] = _camera_update6(x, P, p, C, floor, gate, n_rej[0], max_rejects, S, Si, K, yv, Rm, A, AP)
    return accept


class HipStepFilter:
    """:class:`~legtrack.fusion.hip.HipFilter` with each step one numba call (the same
    parameters, state ``x (6,)``, ``P (6, 6)``, ``t`` (s), ``u (3,)``, ``n_rej``, and
    methods; :meth:`predict` returns nothing). The arrays are updated in place."""

    def __init__(self, p0_m, t0_s: float, acc_psd_m2_s3: float, var_floor_m2: float, nis_gate: float = np.inf,
                 max_rejects: int = 5):
        self.x = np.zeros(6)
        self.x[:3] = p0_m
        self.P = np.eye(6)
        self._t = np.array([float(t0_s)])
        self.u = np.zeros(3)
        self.q = float(acc_psd_m2_s3)
        self.var_floor_m2 = float(var_floor_m2)
        self.nis_gate = float(nis_gate)
        self.max_rejects = int(max_rejects)
        self._n_rej = np.zeros(1, np.int64)
        self._Pn = np.empty((6, 6))
        self._scratch = (np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty((6, 3)), np.empty(3),
                         np.empty((3, 3)), np.empty((6, 6)), np.empty((6, 6)))

    @property
    def t(self) -> float:
        return float(self._t[0])

    @property
    def n_rej(self) -> int:
        return int(self._n_rej[0])

    def predict(self, t_s: float) -> None:
        """Propagate to ``t_s`` (s) with the held input."""
        _predict(self.x, self.P, self.u, self._t, float(t_s), self.q, self._Pn)

    def set_input(self, a_world_m_s2) -> None:
        """The hip acceleration ``(3,)`` from this IMU sample on (NaN: zero input)."""
        _set_input(self.u, np.asarray(a_world_m_s2, float))

    def update(self, p_world_hip_m, cov_m2) -> bool:
        """A camera hip ``(3,)`` with its covariance ``(3, 3)``; returns whether it was accepted."""
        return bool(_update(self.x, self.P, self._n_rej, np.asarray(p_world_hip_m, float),
                            np.asarray(cov_m2, float), self.var_floor_m2, self.nis_gate, self.max_rejects,
                            *self._scratch))

"""Marker depth from one camera (paper section 3.2): area model, distance model, Kalman fusion.

Area model
    A flat marker of area ``A`` (m^2) with unit normal ``n`` at ``P = Z r`` (``r = (x', y', 1)``)
    covers ``A |n . r| / Z^2`` of the normalised image plane, so
    ``Z = sqrt(A |n . r| / a)`` with ``a`` the measured area in normalised units
    (pixel area times :func:`~legtrack.camera.geometry.area_scale`). Facing the camera
    (``n = z_camera``) and without distortion this is the paper's ``Z = f sqrt(A / A_px)``.

Tilt from the blob's shape
    The marker plane (unit normal ``n``) maps to the normalised image, near the marker, by
    ``J = M / Z`` with ``M = [I2 | -(x', y')] [e1 e2]`` (``e1, e2`` the plane's axes), so
    ``det M = n . r`` and ``M M^T = G - b b^T`` with ``G = I2 + (x', y')(x', y')^T`` and
    ``b = [I2 | -(x', y')] n``. A marker whose own second-moment matrix is isotropic (a
    square: ``A / 12 I``, a disc: ``A / (4 pi) I``, any regular polygon) shows
    ``Sigma = k A / Z^2 (G - b b^T)``: ``k A / Z^2`` is the largest eigenvalue of
    ``G^-1 Sigma`` (``G - b b^T`` loses rank one direction only), hence
    ``|n . r| = sqrt(det Sigma) / lambda_max(G^-1 Sigma)`` whatever the shape constant ``k``
    (:func:`cos_tilt_from_moments`; facing the ray on the optical axis it is the ratio of
    the ellipse's axes). This needs no segment orientation, so it also covers a marker
    turned on the skin; motion blur elongates a blob too, so the tracker uses it only on
    sharp blobs (``DepthParams.tilt_source``).

Distance model
    Two markers at a known 3D distance ``D`` on rays ``r_i``, ``r_j`` satisfy
    ``|Z_i r_i - Z_j r_j| = D``. With the segment in a plane parallel to the image
    (``Z_i = Z_j``) this gives the paper's ``Z = D / |r_i - r_j|``; in general it fixes the
    segment's mean depth strongly and the depth *difference* only through its square
    (the sign of a tilt out of the image plane is not observable from the distance).

Fusion (:class:`DepthFilter`)
    A Kalman filter on ``x = [Z_hip, Z_knee, Z_ankle, dZ_hip/dt, dZ_knee/dt, dZ_ankle/dt,
    log s]`` (marker depths, m, m/s, and the log of a common area scale ``s`` =
    measured / true area) with a constant-velocity process model (``log s`` a slow random
    walk). Each frame it is updated, in one iterated-EKF step, with the distance equations
    (the paper's "system model": accurate, nearly exact constraints between neighbouring
    depths) and the area depths ``Z_area = Z / sqrt(s)`` (the paper's "measurement":
    independent per marker, noisier, and the only source of the sign of a depth
    difference). The scale ``s`` can absorb what biases all three markers' areas alike
    (rendering or compression spreading the edge, blur, a threshold, the lens) when the
    lengths are trusted (the distances then fix the absolute depth, so a common area bias
    does not leak into the depths; without ``s`` it would, through a spurious out-of-plane
    tilt that also satisfies the distance equations). By default the areas set the scale
    instead (``s`` pinned to 0.1 %) and the length errors ``b`` are estimated: with both
    loose the filter drifts along their common direction (see ``DepthParams``).
    Everything the filter did is inspectable: prior, posterior, innovation, its
    covariance and the NIS.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .._jit import inner


@dataclass(frozen=True)
class DepthParams:
    """Parameters of the depth estimation.

    Attributes
    ----------
    mode : str
        ``"fused"`` (Kalman filter of both models, default), ``"area"`` (area model only, per
        frame) or ``"distance"`` (the paper's in-plane distance model per segment, the hip
        marker taking the thigh's depth, the ankle the shank's; knee the mean).
    area_rel_sigma : float
        1 sigma of the relative error of a measured marker area (blur, noise, compression,
        tilt not modelled). The depth from it has half this relative error. Default 0.03.
    distance_sigma_m : float
        1 sigma of the frame-to-frame noise of a 3D marker-to-marker distance (skin motion).
        Default 0.006.
    depth_accel_sigma_m_s2 : float or (float, float, float)
        Process noise: 1 sigma of the depth acceleration of a marker, one for all
        three markers or one each (hip, knee, ankle), m/s^2. Default 4. It is the discrete
        white-noise-acceleration model, constant over each frame step
        (``Q = sigma^2 [dt^4/4, dt^3/2; dt^3/2, dt^2]``): its equivalent spectral density is
        ``sigma^2 dt``, so a value tuned at 30 frames/s (as the defaults are) means half the
        density at 60 frames/s, and a skipped frame's single step of ``2 dt`` gives twice the
        velocity variance of two steps.
    initial_velocity_sigma_m_s : float
        Default 0.5.
    iterations : int
        Iterated-EKF iterations per update. Default 4.
    tilt_correction : bool
        Correct the area model for the marker's tilt (``|n . r|``). Default True.
    tilt_source : str
        Where ``|n . r|`` comes from: ``"segment"`` (default) the marker normal taken as the
        segment's z axis of the previous frame's joints; ``"moments"`` the blob's own second
        moments (:func:`cos_tilt_from_moments`: any marker plane, also one turned on the
        skin), on blobs that are not motion-blurred (those keep ``"segment"``); ``"auto"``
        (default) the two blended by the blob's size: the moments' weight rises linearly
        from 0 at ``moments_side_px[0]`` to 1 at ``moments_side_px[1]`` (side = the square
        root of the measured area, pixels; blurred blobs: 0). The segment's normal carries
        the error of its estimated rotation (a few degrees: 2-7 % of ``|n . r|`` at
        0.95), the moments the blob's pixel and codec noise, which falls with its size.
        Measured (``bench/camera_accuracy.py``, clean, marker depth rms hip / knee / ankle,
        moments alone against the segment alone): wide tuning seed 105, 20 px, mp4v,
        running 0.9 / 1.4 / 1.8 cm against 2.5 / 2.6 / 2.5; seed 104, 14 px, lossless
        FFV1 0.8 / 0.6 / 0.4 against 4.7 / 7.0 / 4.6; seed 101, 7.5 px, mp4v 7.8 / 12.7 /
        9.1 against 5.2 / 8.4 / 7.4; the fixed scene (``variety="fixed"``, walk seed 1,
        13.6 px, mp4v, markers square to the camera) 2.8 / 3.1 / 1.7 (biased -2.5 cm: the
        codec's 4:2:0 chroma elongates a blob, and an elongated blob reads as tilted)
        against 1.2 / 1.3 / 1.1. The moments therefore count only from 14 px on.
    moments_side_px : tuple of float
        The ``"auto"`` blend's ramp (pixels). Default (14, 20).
    area_scale_log_sigma : float
        Initial 1 sigma of ``log s``, the common area scale (``"fused"`` only). Default 0.001:
        the measured sub-pixel areas set the absolute depth (they are unbiased to 0.1 % on
        the rendered frames standing, +0.2-0.5 % moving; the codec adds a frozen +-1 % per
        marker and pose) and correct the written lengths (``length_rel_sigma``). Not 0.01:
        ``s``, ``b`` and the depths then drift together
        along the common scale direction whenever the leg moves, because the distance
        equations' error is one-sided (``|d|`` grows with any error of the out-of-plane
        depth difference, whatever its sign): -0.3 to -0.5 cm on all three markers with
        exact areas and rays, ``log s`` -0.006 after 8 s of walking (docs/camera.md,
        "Depth bias"). 0.1 (and ``length_rel_sigma=0``) lets ``s`` absorb any common area
        bias and takes the depth scale from the lengths.
    area_scale_rw_per_sqrt_s : float
        Random walk of ``log s`` (1/sqrt(s)); 0 (default) freezes it.
    outlier_gate : float
        A marker whose area depth misses the fused solution by more than this many of its
        sigmas is dropped from the frame (a partly occluded or merged blob). Default 4.
    length_rel_sigma : float
        1 sigma of the relative error of the two marker distances written in
        ``session.toml`` (segment lengths measured on the subject): a constant error, not
        noise, kept in the state (``b_thigh``, ``b_shank``; true distance = ``D exp(b)``).
        Default 0.015 (1 cm error on a 42 cm segment is 2.4 %): the area model corrects a
        length error, and an area bias leaks into the depth (bounded by
        ``area_scale_log_sigma``). 0 trusts the lengths exactly, as the paper does. Only
        with ``s`` pinned (small ``area_scale_log_sigma``) are the lengths observable: with
        both free their common error and ``s`` trade off and the filter drifts along that
        direction (measured: -1.5 cm of common depth bias on clean walks). See
        docs/camera.md for the measured trade-off.
    length_rw_per_sqrt_s : float
        Random walk of ``b`` (1/sqrt(s)). Default 1e-4.
    """

    mode: str = "fused"
    area_rel_sigma: float = 0.03
    distance_sigma_m: float = 0.006
    depth_accel_sigma_m_s2: float = 4.0
    initial_velocity_sigma_m_s: float = 0.5
    iterations: int = 4
    tilt_correction: bool = True
    tilt_source: str = "auto"
    moments_side_px: tuple = (14.0, 20.0)
    area_scale_log_sigma: float = 0.001
    area_scale_rw_per_sqrt_s: float = 0.0
    outlier_gate: float = 4.0
    length_rel_sigma: float = 0.015
    length_rw_per_sqrt_s: float = 1e-4

    def __post_init__(self):
        if self.mode not in ("fused", "area", "distance"):
            raise ValueError(f"depth mode must be 'fused', 'area' or 'distance', got {self.mode!r}")
        if self.tilt_source not in ("segment", "moments", "auto"):
            raise ValueError(f"depth tilt_source must be 'segment', 'moments' or 'auto', got {self.tilt_source!r}")
        # measurement noises divide the fit's chi-square: zero would make the update singular
        for name in ("area_rel_sigma", "distance_sigma_m"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"depth {name} must be a finite number > 0, got {v!r}")


def cos_tilt_from_moments(cov_norm: np.ndarray, xy: np.ndarray, min_cos: float = 0.2) -> np.ndarray:
    """``|n . r|`` of flat markers from their blobs' second moments (module docstring, "Tilt
    from the blob's shape").

    Parameters
    ----------
    cov_norm : ndarray (N, 2, 2)
        Second central moments of each blob in undistorted normalised-image units
        (``J Sigma_px J^T``, ``J`` :func:`legtrack.camera.geometry.pixel_jacobian`).
    xy : ndarray (N, 2)
        The blobs' normalised image coordinates ``(x', y')``.
    min_cos : float
        Lower clip (a marker seen nearly edge-on).

    Returns
    -------
    ndarray (N,): ``sqrt(det Sigma) / lambda_max(G^-1 Sigma)``, ``G = I + xy xy^T``, clipped
    to ``[min_cos, |r|]`` (``|n . r| <= |r|``); NaN where ``Sigma`` is not finite or not
    positive definite.
    """
    C = np.ascontiguousarray(np.asarray(cov_norm, float).reshape(-1, 2, 2))
    p = np.ascontiguousarray(np.asarray(xy, float).reshape(-1, 2))
    return _cos_tilt_kernel(C, p, float(min_cos))


@njit(cache=True, error_model="numpy")
def _cos_tilt_kernel(C, p, min_cos):
    # cos_tilt_from_moments per blob (the same arithmetic, in the same order; NumPy's
    # division: x / 0 is inf or NaN, not an exception)
    n = C.shape[0]
    out = np.empty(n)
    for k in range(n):
        x, y = p[k, 0], p[k, 1]
        g00, g01, g11 = 1.0 + x * x, x * y, 1.0 + y * y
        c00, c01, c10, c11 = C[k, 0, 0], C[k, 0, 1], C[k, 1, 0], C[k, 1, 1]
        det_c = c00 * c11 - c01 * c10
        # eigenvalues of G^-1 C: roots of det(C - l G) = 0 (both symmetric, G positive definite)
        det_g = g00 * g11 - g01 ** 2
        tr = (g11 * c00 + g00 * c11 - 2.0 * g01 * c01) / det_g
        dt = det_c / det_g
        lam = 0.5 * (tr + np.sqrt(max(tr * tr - 4.0 * dt, 0.0)))
        c = np.sqrt(det_c) / lam if det_c >= 0 else np.nan
        r_len = np.sqrt(1.0 + (x * x + y * y))
        if not (np.isfinite(c) and det_c > 0 and lam > 0):
            out[k] = np.nan
        else:
            out[k] = min(max(c, min_cos), r_len)
    return out


def area_depth_m(area_norm: np.ndarray, marker_area_m2: float, cos_tilt=1.0) -> np.ndarray:
    """Area model: depth ``Z = sqrt(A |n . r| / a)`` (m) from the normalised-image area ``a``."""
    return np.sqrt(marker_area_m2 * np.asarray(cos_tilt, float) / np.asarray(area_norm, float))


def distance_depth_m(r_i: np.ndarray, r_j: np.ndarray, distance_m: float) -> float:
    """The paper's distance model: common depth of two markers on rays ``r_i``, ``r_j`` (3,) at distance D."""
    return float(distance_m / np.linalg.norm(np.asarray(r_i, float) - np.asarray(r_j, float)))


def depth_difference_m(r_i: np.ndarray, r_j: np.ndarray, z_i: float, distance_m: float):
    """Depths ``Z_j`` (0, 1 or 2 of them, ascending) with ``|z_i r_i - Z_j r_j| = D``, as a tuple."""
    r_i, r_j = np.asarray(r_i, float), np.asarray(r_j, float)
    p = z_i * r_i
    a = r_j @ r_j
    b = -2.0 * (p @ r_j)
    c = p @ p - distance_m ** 2
    disc = b * b - 4 * a * c
    if disc < 0:
        return ()
    s = np.sqrt(disc)
    return tuple(sorted(((-b - s) / (2 * a), (-b + s) / (2 * a))))


@dataclass
class DepthUpdate:
    """Diagnostics of one :meth:`DepthFilter.update`.

    Attributes
    ----------
    x_prior, x_post : ndarray (9,)
    P_prior, P_post : ndarray (9, 9)
    innovation : ndarray (k,)
        Measured minus predicted, for the stacked measurements (distances first, then areas).
    S : ndarray (k, k)
        Innovation covariance.
    nis : float
        Normalised innovation squared ``y^T S^-1 y``.
    kinds : tuple of str
        What each measurement is: ``"d_hk"``, ``"d_ka"``, ``"a_hip"``, ...
    rejected : tuple of int
        Markers dropped as outliers in this frame (see ``DepthParams.outlier_gate``).
    A : ndarray (9, 9) or None
        The linear map from the previous frame's posterior to this prior
        (``x_prior = A x_post_previous + c``): the constant-velocity step after any
        marker reset (:meth:`DepthFilter.reset_marker`); None at the filter's first frame.
        What the offline smoother (:mod:`legtrack.camera.smooth`) needs.
    """

    x_prior: np.ndarray
    x_post: np.ndarray
    P_prior: np.ndarray
    P_post: np.ndarray
    innovation: np.ndarray
    S: np.ndarray
    nis: float
    kinds: tuple
    rejected: tuple = ()
    A: np.ndarray | None = None


class DepthFilter:
    """Kalman fusion of the area and distance models for the three marker depths.

    Parameters
    ----------
    params : DepthParams
    pair_distance_m : (float, float)
        3D distances hip-knee marker and knee-ankle marker (m).

    Notes
    -----
    State ``x`` (9,) = depths (m), depth rates (m/s), ``log s``, ``b_thigh``, ``b_shank``;
    covariance ``P`` (9, 9).
    State save/restore: :meth:`get_state` / :meth:`set_state`.
    """

    NX = 9

    def __init__(self, params: DepthParams, pair_distance_m):
        self.p = params
        self.D = tuple(float(d) for d in pair_distance_m)
        self.x = None
        self.P = None
        self.t = None
        self._T = None  # the resets since the last update: x' = T x + u (rows of T zeroed)

    @property
    def area_scale(self) -> float:
        """Current estimate of the common area scale ``s`` (measured / true area)."""
        return float("nan") if self.x is None else float(np.exp(self.x[6]))

    def get_state(self) -> dict:
        return {"x": None if self.x is None else self.x.copy(), "P": None if self.P is None else self.P.copy(),
                "t": self.t}

    def set_state(self, s: dict) -> None:
        self.x = None if s["x"] is None else np.array(s["x"], float)
        self.P = None if s["P"] is None else np.array(s["P"], float)
        self.t = s["t"]

    def reset_marker(self, i: int, z_m: float, sigma_m: float) -> None:
        """Forget marker ``i``'s depth (after a gap): depth ``z_m`` +- ``sigma_m``, rate 0, uncorrelated."""
        if self.x is None:
            return
        if self._T is None:
            self._T = np.eye(self.NX)
        for k in (i, i + 3):
            self._T[k, :] = 0.0
            self.P[k, :] = 0.0
            self.P[:, k] = 0.0
        self.x[i], self.x[i + 3] = z_m, 0.0
        self.P[i, i] = sigma_m ** 2
        self.P[i + 3, i + 3] = self.p.initial_velocity_sigma_m_s ** 2

    def _init(self, z_area, ok):
        z0 = float(np.nanmedian(np.where(ok, z_area, np.nan)))
        self.x = np.zeros(self.NX)
        self.x[:3] = np.where(ok, z_area, z0)
        sd = np.where(ok, 0.1 * self.x[:3], 0.5)
        self.P = np.diag(np.r_[sd ** 2, np.full(3, self.p.initial_velocity_sigma_m_s ** 2),
                               self.p.area_scale_log_sigma ** 2, np.full(2, self.p.length_rel_sigma ** 2)])

    def predict(self, t_s: float) -> np.ndarray | None:
        """Constant-velocity prediction to time ``t_s`` (``log s``: random walk); returns the
        transition ``F`` (9, 9) applied, None when the time did not advance."""
        if self.t is None:
            self.t = t_s
            return None
        dt = float(t_s - self.t)
        self.t = t_s
        if dt <= 0:
            return None
        F, Q = self._transition(dt)
        self.x = F @ self.x
        self.P = F @ self.P @ F.T + Q
        return F

    def _transition(self, dt: float):
        """``F`` and ``Q`` for a step of ``dt`` seconds (the last pair is kept: frames are evenly spaced)."""
        cached = getattr(self, "_FQ", None)
        if cached is not None and cached[0] == dt:
            return cached[1], cached[2]
        tpl = getattr(self, "_FQ_templates", None)
        if tpl is None:  # unit patterns of F's and Q's blocks (scaled per step: the same numbers)
            I3 = np.eye(3)
            F1 = np.zeros((self.NX, self.NX))
            F1[:3, 3:6] = I3
            A, B, C = (np.zeros((self.NX, self.NX)) for _ in range(3))
            A[:3, :3] = I3
            B[:3, 3:6] = B[3:6, :3] = I3
            C[3:6, 3:6] = I3
            tpl = self._FQ_templates = (np.eye(self.NX), F1, A, B, C)
        E, F1, A, B, C = tpl
        F = E + dt * F1
        q = np.asarray(self.p.depth_accel_sigma_m_s2, float) ** 2
        if q.ndim == 0:
            Q = (q * dt ** 4 / 4) * A + (q * dt ** 3 / 2) * B + (q * dt ** 2) * C
        else:  # one per marker: the same blocks, scaled per marker
            qd = np.zeros(self.NX)
            qd[:3] = qd[3:6] = np.sqrt(q)
            S = np.outer(qd, qd)
            Q = S * ((dt ** 4 / 4) * A + (dt ** 3 / 2) * B + dt ** 2 * C)
        Q[6, 6] = self.p.area_scale_rw_per_sqrt_s ** 2 * dt
        if self.p.length_rel_sigma > 0:
            Q[7, 7] = Q[8, 8] = self.p.length_rw_per_sqrt_s ** 2 * dt
        self._FQ = (dt, F, Q)
        return F, Q

    def update(self, t_s: float, rays: np.ndarray, area_norm: np.ndarray, cos_tilt: np.ndarray,
               marker_area_m2: float, area_rel_sigma=None) -> DepthUpdate | None:
        """One frame: predict to ``t_s``, then update with what is visible.

        Parameters
        ----------
        t_s : float
        rays : ndarray (3, 3)
            ``(x', y', 1)`` per marker; NaN rows for missing markers.
        area_norm : ndarray (3,)
            Measured areas in normalised-image units (NaN if missing).
        cos_tilt : ndarray (3,)
            ``|n . r|`` per marker (1 = facing the camera).
        marker_area_m2 : float
        area_rel_sigma : ndarray (3,), optional
            Per-marker relative area sigma for this frame (default ``params.area_rel_sigma``).

        Returns
        -------
        DepthUpdate or None (nothing visible and no state yet).
        """
        self._area_sigma = (np.full(3, self.p.area_rel_sigma) if area_rel_sigma is None
                            else np.asarray(area_rel_sigma, float))
        ok = np.isfinite(area_norm) & np.all(np.isfinite(rays), axis=1)
        z_area = np.full(3, np.nan)
        z_area[ok] = area_depth_m(area_norm[ok], marker_area_m2, cos_tilt[ok])
        if self.x is None:
            if not ok.any():
                return None
            self._init(z_area, ok)
            self.t = t_s
            A = None
        else:
            F = self.predict(t_s)
            A = np.eye(self.NX) if F is None else F
            if self._T is not None:
                A = A @ self._T
        self._T = None
        x_prior, P_prior = self.x.copy(), self.P.copy()
        rejected = []
        while True:
            res = self._solve(x_prior, P_prior, rays, z_area, ok)
            if res is None:
                return DepthUpdate(x_prior, self.x.copy(), P_prior, self.P.copy(), np.zeros(0), np.zeros((0, 0)),
                                   float("nan"), (), tuple(rejected), A)
            x, P, y0, S0, kinds, z, R, h, _ = res
            if ok.sum() <= 1 or self._worst_area_residual(kinds, z, R, h) <= self.p.outlier_gate:
                break
            # inconsistent frame: drop the marker whose removal leaves the most consistent rest
            # (not simply the largest residual: a wrong blob's distance equations push the
            # others' residuals up too)
            # (chi-square of what is left plus a price per measurement dropped: removing the
            # knee drops three, the hip or the ankle two)
            best_m, best_v = -1, np.inf
            for m in np.flatnonzero(ok):
                ok2 = ok.copy()
                ok2[m] = False
                r2 = self._solve(x_prior, P_prior, rays, z_area, ok2)
                n_left = 0 if r2 is None else len(r2[4])
                v = (0.0 if r2 is None else r2[8]) + self.p.outlier_gate ** 2 * (len(kinds) - n_left)
                if v < best_v:
                    best_m, best_v = m, v
            ok = ok.copy()
            ok[best_m] = False
            rejected.append(int(best_m))
        self.x, self.P = x, P
        nis = float(_nis(y0, S0))
        return DepthUpdate(x_prior, self.x.copy(), P_prior, self.P.copy(), y0, S0, nis, tuple(kinds), tuple(rejected),
                           A)

    @staticmethod
    def _worst_area_residual(kinds, z, R, h) -> float:
        """Largest |area depth - fused| in sigmas (0 with a single measurement: nothing to compare)."""
        if len(kinds) <= 1:
            return 0.0
        v = [abs(z[m] - h[m]) / np.sqrt(R[m, m]) for m, kd in enumerate(kinds) if kd.startswith("a_")]
        return max(v) if v else 0.0

    def _solve(self, x_prior, P_prior, rays, z_area, ok):
        """The iterated-EKF update with the visible markers' measurements (compiled kernel)."""
        kinds, zs, Rs = [], [], []
        for k, (i, j) in enumerate(((0, 1), (1, 2))):
            if ok[i] and ok[j]:
                kinds.append(k)
                zs.append(self.D[k])
                Rs.append(self.p.distance_sigma_m ** 2)
        for i in range(3):
            if ok[i]:
                kinds.append(2 + i)
                zs.append(z_area[i])
                Rs.append((0.5 * self._area_sigma[i] * z_area[i]) ** 2)
        if not kinds:
            return None
        z = np.array(zs)
        xi, P, y0, S0, R, h_post, chi2 = _solve_kernel(
            np.ascontiguousarray(x_prior, float), np.ascontiguousarray(P_prior, float),
            np.where(np.isnan(rays), 0.0, rays), z, np.array(Rs), np.array(kinds, np.int64),
            int(self.p.iterations))
        return xi, P, y0, S0, tuple(_KINDS[k] for k in kinds), z, R, h_post, float(chi2)

    def _solve_reference(self, x_prior, P_prior, rays, z_area, ok):
        """NumPy version of :meth:`_solve` (readable; the tests compare the two)."""
        kinds, zs, Rs = [], [], []
        for k, (i, j) in enumerate(((0, 1), (1, 2))):
            if ok[i] and ok[j]:
                kinds.append(("d_hk", "d_ka")[k])
                zs.append(self.D[k])
                Rs.append(self.p.distance_sigma_m ** 2)
        for i in range(3):
            if ok[i]:
                kinds.append(("a_hip", "a_knee", "a_ankle")[i])
                zs.append(z_area[i])
                Rs.append((0.5 * self._area_sigma[i] * z_area[i]) ** 2)
        if not kinds:
            return None
        z = np.array(zs)
        R = np.diag(Rs)
        nx = self.NX

        def h_and_H(x):
            h = np.empty(len(kinds))
            H = np.zeros((len(kinds), nx))
            g = np.exp(-0.5 * x[6])
            for m, kd in enumerate(kinds):
                if kd.startswith("d_"):
                    i, j = (0, 1) if kd == "d_hk" else (1, 2)
                    k = 7 if kd == "d_hk" else 8
                    e = np.exp(-x[k])  # the true distance is D exp(b): compare |.| exp(-b) with D
                    dvec = x[i] * rays[i] - x[j] * rays[j]
                    n = np.linalg.norm(dvec)
                    h[m] = n * e
                    H[m, i] = e * (dvec @ rays[i]) / n
                    H[m, j] = -e * (dvec @ rays[j]) / n
                    H[m, k] = -n * e
                else:  # area depth Z / sqrt(s)
                    i = ("a_hip", "a_knee", "a_ankle").index(kd)
                    h[m] = x[i] * g
                    H[m, i] = g
                    H[m, 6] = -0.5 * x[i] * g
            return h, H

        xi = x_prior.copy()
        for _ in range(max(1, self.p.iterations)):
            h, H = h_and_H(xi)
            S = H @ P_prior @ H.T + R
            K = np.linalg.solve(S, H @ P_prior).T
            xi = x_prior + K @ (z - h - H @ (x_prior - xi))  # iterated EKF (Gauss-Newton) step
        h0, H0 = h_and_H(x_prior)
        y0 = z - h0
        S0 = H0 @ P_prior @ H0.T + R
        IKH = np.eye(nx) - K @ H
        P = IKH @ P_prior @ IKH.T + K @ R @ K.T  # Joseph form
        h_post, _ = h_and_H(xi)
        dx = xi - x_prior
        chi2 = float(np.sum((z - h_post) ** 2 / np.diag(R)) + dx @ np.linalg.lstsq(P_prior, dx, rcond=None)[0])
        return xi, P, y0, S0, tuple(kinds), z, R, h_post, chi2


def distance_model_depths(rays: np.ndarray, pair_distance_m) -> np.ndarray:
    """Per-frame paper distance model (3,): hip from the thigh, ankle from the shank, knee their mean."""
    z = np.full(3, np.nan)
    zt = zs = np.nan
    if np.all(np.isfinite(rays[[0, 1]])):
        zt = distance_depth_m(rays[0], rays[1], pair_distance_m[0])
    if np.all(np.isfinite(rays[[1, 2]])):
        zs = distance_depth_m(rays[1], rays[2], pair_distance_m[1])
    z[0] = zt
    z[2] = zs
    z[1] = np.nanmean([zt, zs]) if np.isfinite([zt, zs]).any() else np.nan
    return z


# ----------------------------------------------------------------------------------------
# The update's iterated-EKF solve, compiled (DepthFilter._solve_reference is the NumPy one).
# ----------------------------------------------------------------------------------------

_KINDS = ("d_hk", "d_ka", "a_hip", "a_knee", "a_ankle")


@inner()
def _h_and_H(x, rays, kinds):
    """Measurement function and Jacobian; ``kinds`` codes index :data:`_KINDS`."""
    nm = kinds.shape[0]
    h = np.empty(nm)
    H = np.zeros((nm, x.shape[0]))
    g = np.exp(-0.5 * x[6])
    for m in range(nm):
        kd = kinds[m]
        if kd < 2:
            i = kd
            j = kd + 1
            k = 7 + kd
            e = np.exp(-x[k])  # the true distance is D exp(b): compare |.| exp(-b) with D
            d0 = x[i] * rays[i, 0] - x[j] * rays[j, 0]
            d1 = x[i] * rays[i, 1] - x[j] * rays[j, 1]
            d2 = x[i] * rays[i, 2] - x[j] * rays[j, 2]
            n = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            h[m] = n * e
            H[m, i] = e * (d0 * rays[i, 0] + d1 * rays[i, 1] + d2 * rays[i, 2]) / n
            H[m, j] = -e * (d0 * rays[j, 0] + d1 * rays[j, 1] + d2 * rays[j, 2]) / n
            H[m, k] = -n * e
        else:  # area depth Z / sqrt(s)
            i = kd - 2
            h[m] = x[i] * g
            H[m, i] = g
            H[m, 6] = -0.5 * x[i] * g
    return h, H


@inner()
def _solve_in_place(A, B):
    """Solve ``A X = B`` for ``X`` (``A`` (n, n), ``B`` (n, m); both overwritten, ``X`` left
    in ``B``) by Gauss elimination with partial pivoting, written out (numba compiles a few
    loops instead of LAPACK's bindings). A pivot at round-off of the largest element (a
    singular ``A``) leaves its unknown 0 instead of dividing by it: a bounded least-squares
    answer, where LAPACK's ``lstsq`` gives the minimum-norm one."""
    n, m = B.shape
    tol = 0.0
    for i in range(n):
        for j in range(n):
            if abs(A[i, j]) > tol:
                tol = abs(A[i, j])
    tol *= n * 2.220446049250313e-16
    for c in range(n):
        p = c
        big = abs(A[c, c])
        for r in range(c + 1, n):
            if abs(A[r, c]) > big:
                p, big = r, abs(A[r, c])
        if big <= tol:
            continue
        if p != c:
            for j in range(n):
                A[c, j], A[p, j] = A[p, j], A[c, j]
            for j in range(m):
                B[c, j], B[p, j] = B[p, j], B[c, j]
        for r in range(c + 1, n):
            f = A[r, c] / A[c, c]
            if f != 0.0:
                for j in range(c + 1, n):
                    A[r, j] -= f * A[c, j]
                for j in range(m):
                    B[r, j] -= f * B[c, j]
    for c in range(n - 1, -1, -1):
        for j in range(m):
            v = B[c, j]
            for k in range(c + 1, n):
                v -= A[c, k] * B[k, j]
            B[c, j] = v / A[c, c] if abs(A[c, c]) > tol else 0.0


@inner()
def _sandwich(A, P, out):
    """``out = A P A^T`` (A (m, n), P (n, n), out (m, m)), loops."""
    m, n = A.shape
    AP = np.zeros((m, n))
    for i in range(m):
        for k in range(n):
            a = A[i, k]
            if a != 0.0:
                for j in range(n):
                    AP[i, j] += a * P[k, j]
    for i in range(m):
        for j in range(m):
            v = 0.0
            for k in range(n):
                v += AP[i, k] * A[j, k]
            out[i, j] = v
    return AP


@njit(cache=True)
def _solve_kernel(x_prior, P_prior, rays, z, Rdiag, kinds, iterations):
    """The iterated-EKF update: (x, P (Joseph form), innovation at the prior, its covariance,
    R, h at the posterior, chi-square of the fit). Small dense algebra written as loops."""
    nx = x_prior.shape[0]
    nm = z.shape[0]
    R = np.zeros((nm, nm))
    for m in range(nm):
        R[m, m] = Rdiag[m]
    xi = x_prior.copy()
    K = np.zeros((nx, nm))
    H = np.zeros((nm, nx))
    S = np.empty((nm, nm))
    for _ in range(max(1, iterations)):
        h, H = _h_and_H(xi, rays, kinds)
        HP = _sandwich(H, P_prior, S)
        for m in range(nm):
            S[m, m] += Rdiag[m]
        _solve_in_place(S, HP)          # HP becomes S^-1 H P = K^T
        for i in range(nx):
            for m in range(nm):
                K[i, m] = HP[m, i]
        innov = np.empty(nm)                     # z - h - H (x_prior - xi)
        for m in range(nm):
            v = 0.0
            for k in range(nx):
                v += H[m, k] * (x_prior[k] - xi[k])
            innov[m] = z[m] - h[m] - v
        xn = np.empty(nx)
        for i in range(nx):
            v = 0.0
            for m in range(nm):
                v += K[i, m] * innov[m]
            xn[i] = x_prior[i] + v
        xi = xn
    h0, H0 = _h_and_H(x_prior, rays, kinds)
    y0 = np.empty(nm)
    for m in range(nm):
        y0[m] = z[m] - h0[m]
    S0 = np.empty((nm, nm))
    _sandwich(H0, P_prior, S0)
    for m in range(nm):
        S0[m, m] += Rdiag[m]
    IKH = np.zeros((nx, nx))
    for i in range(nx):
        IKH[i, i] = 1.0
        for j in range(nx):
            v = 0.0
            for m in range(nm):
                v += K[i, m] * H[m, j]
            IKH[i, j] -= v
    P = np.empty((nx, nx))
    _sandwich(IKH, P_prior, P)                   # Joseph form: (I - KH) P (I - KH)^T + K R K^T
    for i in range(nx):
        for j in range(nx):
            v = 0.0
            for m in range(nm):
                v += K[i, m] * Rdiag[m] * K[j, m]
            P[i, j] += v
    h_post, _ = _h_and_H(xi, rays, kinds)
    dx = np.empty(nx)
    for i in range(nx):
        dx[i] = xi[i] - x_prior[i]
    # dx P_prior^-1 dx; states held fixed (a zero row and column of P_prior, e.g. the lengths
    # with length_rel_sigma = 0) are left out, as the least-squares (minimum-norm) solution does
    act = np.empty(nx, np.int64)
    na = 0
    for i in range(nx):
        if P_prior[i, i] != 0.0:
            act[na] = i
            na += 1
    A = np.empty((na, na))
    sol = np.empty((na, 1))
    for a in range(na):
        sol[a, 0] = dx[act[a]]
        for b in range(na):
            A[a, b] = P_prior[act[a], act[b]]
    _solve_in_place(A, sol)
    fit = 0.0
    for m in range(nm):
        fit += (z[m] - h_post[m]) ** 2 / Rdiag[m]
    prior = 0.0
    for a in range(na):
        prior += dx[act[a]] * sol[a, 0]
    return xi, P, y0, S0, R, h_post, fit + prior


@njit(cache=True)
def _nis(y, S):
    """Normalised innovation squared ``y^T S^-1 y`` (``y`` (m,), ``S`` (m, m)), by the same
    written-out elimination as the update."""
    m = y.shape[0]
    A = S.copy()
    b = np.empty((m, 1))
    for i in range(m):
        b[i, 0] = y[i]
    _solve_in_place(A, b)
    v = 0.0
    for i in range(m):
        v += y[i] * b[i, 0]
    return v

"""The body's lateral direction from the camera alone: the normal of the plane the legs swing in.

Three markers, two per segment, fix each segment's long axis ``x`` but not its rotation
about it; the marker offsets (mostly along the segment z axis, the knee's flexion axis) and
the markers' tilt (their plane is the segment's x-y plane) need that axis. Walking and
running, the knee's flexion axis is horizontal (within the few degrees of hip rotation and
pelvic obliquity) and perpendicular to the direction of progression, and both segments'
long axes swing in the sagittal plane. So, with the world's vertical known from
``q_world_camera``:

- the horizontal components of the segments' unit long axes (the shank's by default,
  ``LateralParams.segments``) vary, over a stride, along the
  direction of progression ``w``. In a horizontal basis of the optical axis made horizontal
  (``e1``, "depth") and ``e2 = down x e1`` (in the image plane), ``w = e2 + tan(psi) e1``
  with ``psi`` the camera's yaw from the side view, so the depth component is
  ``tan(psi)`` times the in-plane component: ``tan(psi)`` is the regression slope
  ``cov(h1, h2) / var(h2)`` (exponentially weighted over ``memory_s``; the covariance,
  not the second moment, so that a constant lean does not count). The in-plane component
  comes from the image alone (centroids: 0.1 px); the depth component carries the depth
  filter's error. Its zero-mean noise, uncorrelated with the swing, does not bias a
  regression slope (a principal axis would be pulled towards the depth direction: standing,
  the noise alone made one along it). Its systematic part does: the marker distances are
  fixed, so depths that are too far squeeze the long axes' depth component by an amount that
  moves with the swing, and the slope of the depth error on the in-image component (measured
  +0.27 and -0.45 on the smoothed shank axes of two simulated runs yawed 22-24 deg, 10-11 px
  markers) adds to ``tan(psi)``: the estimate is pulled towards 0 or past it (docs/camera.md,
  "Offline smoothing");
- the lateral direction is ``l = w x down`` (horizontal, perpendicular to ``w``), signed
  to point the way the segment z axis does: towards the camera when the lateral side faces
  it (a left leg; away from it for a right leg, whose z axis is the subject's left).

A camera pose whose optical axis is within 30 deg of the vertical is not a side view: the
lateral direction is then the optical axis. Until the swing is clear (the in-plane standard deviation at least ``min_swing`` and at
least the depth component's: else the depth noise dominates), and
whenever ``|psi|`` comes out above ``max_yaw_deg`` (the lateral side faces the camera:
the set-up's assumption), the lateral direction is the optical axis made horizontal
(signed as above).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..rotations import quat_to_matrix


@dataclass(frozen=True)
class LateralParams:
    """Parameters of :class:`LateralEstimator`.

    Attributes
    ----------
    memory_s : float
        Time constant of the exponentially weighted mean and covariance of the long axes'
        horizontal components, s. Default 4 (four strides walking).
    min_swing : float
        Smallest standard deviation of the in-plane horizontal component of the unit long
        axes (about the swing angle in rad) for the estimate to be used. Default 0.15
        (walking: 0.2-0.3).
    max_yaw_deg : float
        A larger estimated yaw from the side view is not used. Default 45.
    max_depth_ratio : float
        The estimate is used only while the depth component's standard deviation is at most
        this times the in-plane one's. Within ``max_yaw_deg`` (45) a swing moves the in-plane
        component more than the depth one; more depth scatter is the depth filter's noise
        (8 px markers at 3.6 m: 0.29 against a swing of 0.18), and the slope then came out
        -37 deg for a camera yawed 23 deg, and the markers were lost. Default 1.
    segments : tuple of str
        Whose long axes are regressed: ``("shank",)`` (default; the knee marker -> ankle
        marker direction) or ``("thigh", "shank")``. Pelvis and hip rotation turn the thigh's
        plane with the stride, so its axes move along a direction 5-10 deg off the knee's
        flexion axis (the simulator's 3D running, true marker positions: thigh -28.7 deg,
        shank -18.0 deg for a segment z axis at -18.7 deg), and on the wide tuning family
        the thigh's depth components, the noisier of the two on far markers, lost the
        markers where the shank alone did not (walk seed 132: ankle found in 62 % of the
        frames against 78 %, camera-only ankle 3D 23.3 against 7.1 cm; docs/camera.md).
    """

    memory_s: float = 4.0
    min_swing: float = 0.15
    max_yaw_deg: float = 45.0
    max_depth_ratio: float = 1.0
    segments: tuple = ("shank",)

    def __post_init__(self):
        segs = tuple(self.segments)
        if not segs or len(set(segs)) != len(segs) or not set(segs) <= {"thigh", "shank"}:
            raise ValueError(f"LateralParams.segments must be ('shank',), ('thigh',) or ('thigh', 'shank'), "
                             f"got {self.segments!r}")


class LateralEstimator:
    """Streaming estimate of the body's lateral direction in the camera frame (module docstring).

    Parameters
    ----------
    q_world_camera : array_like (4,)
        Camera orientation (world NED, z down).
    sign : float
        +1 when the segment z axis points along the optical axis in the side view (a right leg
        with its lateral side facing the camera), -1 otherwise.
    params : LateralParams
    """

    def __init__(self, q_world_camera, sign: float, params: LateralParams = LateralParams()):
        self.params = params
        self.sign = 1.0 if sign >= 0 else -1.0
        down = quat_to_matrix(np.asarray(q_world_camera, float)).T @ np.array([0.0, 0.0, 1.0])
        self.down_camera = down / np.linalg.norm(down)
        #: the optical axis is at least 30 deg from the vertical (a camera looking at the
        #: leg from the side); otherwise (a pose that is not a side view, e.g. the identity
        #: of a set-up without a calibrated pose) the lateral direction is the optical axis
        self.usable = abs(float(self.down_camera[2])) < math.cos(math.radians(30.0))
        if self.usable:
            e1 = np.array([0.0, 0.0, 1.0]) - float(self.down_camera[2]) * self.down_camera
            self.e1 = e1 / float(np.linalg.norm(e1))     # the optical axis made horizontal
        else:
            self.e1 = np.array([0.0, 0.0, 1.0])
        self.e2 = np.cross(self.down_camera, self.e1)
        self._e1f = tuple(float(c) for c in self.e1)
        self._e2f = tuple(float(c) for c in self.e2)
        self._lateral = None
        self._t = None
        self._w = 0.0
        self._mean = np.zeros(2)
        self._cov = np.zeros((2, 2))

    def get_state(self) -> dict:
        """A copy of what the estimator remembers."""
        return {"t": self._t, "w": self._w, "mean": self._mean.copy(), "cov": self._cov.copy()}

    def set_state(self, s: dict) -> None:
        """Restore :meth:`get_state`'s copy."""
        self._t, self._w = s["t"], float(s["w"])
        self._mean, self._cov = np.array(s["mean"], float), np.array(s["cov"], float)
        self._lateral = None

    def update(self, t_s: float, x_axes_camera) -> None:
        """Add the unit long axes (camera frame, each (3,)) of the segments seen at ``t_s``."""
        xs = list(x_axes_camera)
        if not xs or not self.usable:
            return
        a = 1.0 if self._t is None else 1.0 - math.exp(-max(t_s - self._t, 0.0) / self.params.memory_s)
        self._t = t_s
        # (scalar arithmetic: this runs once a frame, NumPy's per-call cost dominates 2-vectors)
        e1, e2 = self._e1f, self._e2f
        w = self._w
        m0, m1 = float(self._mean[0]), float(self._mean[1])
        c00, c01, c11 = float(self._cov[0, 0]), float(self._cov[0, 1]), float(self._cov[1, 1])
        a_k = a / len(xs)
        for x in xs:
            x0, x1, x2 = (float(c) for c in x)
            n = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
            if not n > 0:
                continue
            h0 = (x0 * e1[0] + x1 * e1[1] + x2 * e1[2]) / n
            h1 = (x0 * e2[0] + x1 * e2[1] + x2 * e2[2]) / n
            w = (1.0 - a_k) * w + a_k
            g = a_k / w
            d0, d1 = h0 - m0, h1 - m1
            m0, m1 = m0 + g * d0, m1 + g * d1
            c00 = (1.0 - g) * (c00 + g * d0 * d0)
            c01 = (1.0 - g) * (c01 + g * d0 * d1)
            c11 = (1.0 - g) * (c11 + g * d1 * d1)
        self._w = w
        self._mean = np.array([m0, m1])
        self._cov = np.array([[c00, c01], [c01, c11]])
        self._lateral = None

    def swing(self) -> tuple[float, float]:
        """Standard deviations ``(in-plane, depth)`` of the long axes' horizontal components."""
        return float(np.sqrt(max(self._cov[1, 1], 0.0))), float(np.sqrt(max(self._cov[0, 0], 0.0)))

    def yaw_rad(self) -> float:
        """The camera's estimated yaw from the side view (rad), NaN until the swing is clear."""
        in_plane, depth = self.swing()
        if self._t is None or not in_plane >= self.params.min_swing or depth > self.params.max_depth_ratio * in_plane:
            return float("nan")
        psi = math.atan(self._cov[0, 1] / self._cov[1, 1])
        return psi if abs(psi) <= math.radians(self.params.max_yaw_deg) else float("nan")

    def lateral_camera(self) -> np.ndarray:
        """The lateral direction (3,), unit, camera frame, signed like the segment z axis."""
        if self._lateral is None:
            self._lateral = self._lateral_now()
        return self._lateral.copy()

    def _lateral_now(self) -> np.ndarray:
        return self.lateral_for_yaw(self.yaw_rad())

    def lateral_for_yaw(self, psi_rad: float) -> np.ndarray:
        """The lateral direction (3,), unit, camera frame, for a yaw ``psi_rad`` from the side
        view (the optical axis made horizontal, signed, when ``psi_rad`` is NaN)."""
        if not np.isfinite(psi_rad):
            return self.sign * self.e1
        # (scalar arithmetic, once a frame: NumPy's per-call cost dominates 3-vectors)
        tp = math.tan(psi_rad)
        e1, e2 = self._e1f, self._e2f
        w0, w1, w2 = e2[0] + tp * e1[0], e2[1] + tp * e1[1], e2[2] + tp * e1[2]  # progression (either sign)
        d0, d1, d2 = (float(c) for c in self.down_camera)
        l0, l1, l2 = w1 * d2 - w2 * d1, w2 * d0 - w0 * d2, w0 * d1 - w1 * d0    # w x down
        n = math.sqrt(l0 * l0 + l1 * l1 + l2 * l2)
        l0, l1, l2 = l0 / n, l1 / n, l2 / n
        s = 1.0 if (l0 * e1[0] + l1 * e1[1] + l2 * e1[2]) * self.sign >= 0 else -1.0
        return np.array([s * l0, s * l1, s * l2])

    def session_yaw_rad(self, x_axes_camera: np.ndarray, max_split_deg: float) -> tuple[float, dict]:
        """The yaw from the side view from a whole recording at once (offline).

        Parameters
        ----------
        x_axes_camera : ndarray (N, 3)
            The segments' long axes (camera frame) over the recording, in time order; rows
            with NaN are left out.
        max_split_deg : float
            The two halves of the recording, each regressed alone, must agree within this
            (deg): a slope that the depth noise makes moves between them.

        Returns
        -------
        psi : float
            Yaw, rad; NaN when the swing is not clear (``min_swing``, ``max_depth_ratio``),
            the yaw is above ``max_yaw_deg``, the halves disagree, or the view is no side view.
        info : dict
            ``in_plane``, ``depth`` (standard deviations of the horizontal components),
            ``psi_halves_deg``.
        """
        x = np.asarray(x_axes_camera, float).reshape(-1, 3)
        x = x[np.all(np.isfinite(x), axis=1)]
        info = {"in_plane": float("nan"), "depth": float("nan"), "psi_halves_deg": (float("nan"), float("nan"))}
        if not self.usable or x.shape[0] < 20:
            return float("nan"), info
        x = x / np.linalg.norm(x, axis=1, keepdims=True)
        h1, h2 = x @ self.e1, x @ self.e2

        def slope(a, b):
            b0 = b - b.mean()
            return float(np.sum((a - a.mean()) * b0) / max(np.sum(b0 * b0), 1e-300))

        sd2, sd1 = float(np.std(h2)), float(np.std(h1))
        half = x.shape[0] // 2
        halves = tuple(math.degrees(math.atan(slope(h1[sl], h2[sl]))) for sl in (slice(0, half), slice(half, None)))
        info = {"in_plane": sd2, "depth": sd1, "psi_halves_deg": halves}
        if not sd2 >= self.params.min_swing or sd1 > self.params.max_depth_ratio * sd2:
            return float("nan"), info
        psi = math.atan(slope(h1, h2))
        if abs(psi) > math.radians(self.params.max_yaw_deg) or not abs(halves[0] - halves[1]) <= max_split_deg:
            return float("nan"), info
        return psi, info

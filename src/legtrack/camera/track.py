"""Camera-only tracking: detection -> identification -> depth -> joint centres, frame by frame.

:class:`CameraTracker` is the streaming object (one BGR frame at a time, constant memory);
:func:`track_camera` streams a session's video through it and returns a :class:`CameraTrack`
(all frames), which writes ``joints_camera.csv`` and ``camera_detections.csv``.
"""
from __future__ import annotations

import contextlib
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError, UsageError
from ..io.csvio import format_table
from ..io.model import CameraConfig, MarkersConfig, Session, Subject
from ..io.video import READ_AHEAD_FRAMES, VideoReader
from ..io.results import write_joints_csv
from ..types import CameraJoints
from . import frame_kernels as fk
from . import geometry as geo
from .depth import DepthFilter, DepthParams, area_depth_m, cos_tilt_from_moments, distance_model_depths
from .detect import Blobs, DetectParams, MarkerDetector
from .identify import AT_BORDER, MARKERS, REJECTED_SHAPE, IdentifyParams, MarkerIdentifier, MarkerPrediction
from .lateral import LateralEstimator, LateralParams
from .smooth import smooth_depth_log

SEG_OF = {"hip": "thigh", "knee": "thigh", "ankle": "shank"}


_EYE3 = np.eye(3)
_ZERO3 = np.zeros(3)
_DIAG_110 = np.diag([1.0, 1.0, 0.0])


def _median(values) -> float:
    """``np.median`` of a few numbers (NaN if one is NaN), without NumPy's per-call cost."""
    v = sorted(float(x) for x in values)
    if any(x != x for x in v):
        return float("nan")
    h = len(v) // 2
    return v[h] if len(v) % 2 else (v[h - 1] + v[h]) / 2.0


@dataclass(frozen=True)
class CameraParams:
    """All parameters of camera-only tracking.

    Attributes
    ----------
    detect : DetectParams
        ``detect.color`` is overridden by the session's ``[markers] color``.
    identify : IdentifyParams
    depth : DepthParams
    area_source : str
        ``"subpixel"`` (contrast-normalised coverage, default) or ``"thresholded"`` (the
        plain count of thresholded pixels, the paper's measurement; for comparison).
    lateral_faces_camera : bool
        The leg's lateral side (markers) faces the camera. Default True.
    centroid_sigma_px : float
        1 sigma of a centroid, pixels (for the joint covariance). Default 0.3.
    offset_sigma_m : float
        1 sigma of a marker offset (placement, skin), per axis, metres. Default 0.005.
    velocity_smoothing : float
        Weight of the newest frame-to-frame velocity in the 2D prediction (0-1). Default 0.7.
    depth_reset_after_frames : int
        A marker back after this many missing frames restarts its depth (the coasted
        constant-velocity depth is not trusted) at the median depth of the markers seen
        all along, +- ``depth_reset_sigma_m``, or from its own area when none is; a
        marker's expected area is predicted from its depth extrapolated over at most this
        many frame periods since it was last seen. Default 3.
    depth_reset_sigma_m : float
        Default 0.15 m (the spread of the leg's marker depths).
    blur_plateau_correction : bool
        A motion-blurred blob (elongation above ``sharp_elongation``) whose plateau is below
        the same marker's plateau when sharp has its area scaled by their ratio. Default True.
    sharp_elongation : float
        Default 1.08.
    plateau_memory : float
        Weight of the newest sharp frame in the remembered plateau (EMA). Default 0.1.
    blur_min_speed_frac : float
        An elongated blob counts as motion-blurred only if its marker moved at least this
        fraction of its side per frame (a slow elongated blob is a partly hidden marker).
        Default 0.3.
    area_sigma_per_elongation : float
        Added to the relative area sigma per unit of elongation above 1 (blurred blobs
        count less). Default 0.1.
    return_min_area_ratio : float
        A marker back after a gap (``depth_reset_after_frames``) with no neighbour in view
        (hip and ankle: the knee; knee: hip and ankle), i.e. no distance equation to check
        it, whose area is below this fraction of the area it would have at the depth of
        the markers seen all along, is held back as ``rejected_shape`` in that frame: a
        marker coming out from behind an occluder is partly hidden first, and its too
        small area would put it far behind the leg (measured: +45 cm for a hip 30 %
        hidden while the knee was still missing). Default 0.85 (a marker 8.5 % farther
        than the median of the others); 0 disables.
    search_window : bool
        Track the markers in windows around their predicted positions (one per marker)
        instead of searching the whole frame, when every marker has a prediction and an expected size
        (seen in the previous frame, or lost for at most ``identify.max_missing_frames``
        frames). Each marker's window covers its continuity gate (for a lost marker its
        stale gate, ``stale_gate_sigmas`` sigmas, growing with the frames since the loss)
        plus the largest blob the size and shape tests accept (windows that overlap are
        searched as their bounding box); the frame's threshold still comes from the whole
        frame. A frame is searched whole again when a blob outside the windows could have
        changed the answer (``Assignment.local``: only through the refund
        of a missing marker, bounded per hypothesis), so the result equals a whole-frame
        search (only ``n_blobs`` counts the window's candidates). Default True.
    full_search_every_frames : int
        The whole frame is searched at least once in this many frames (nothing new is
        missed for long). Default 15 (twice a second at 30 frames/s).
    window_margin_px : float
        Added around each marker's gate, pixels (the detector's measurement margin and the
        window's interior band). Default 24.
    max_window_fraction : float
        Windows larger in all than this fraction of the frame are not worth it: the whole
        frame is searched. Default 0.6.
    lateral_source : str
        The segments' z axis (for the marker offsets and the markers' tilt): ``"motion"``
        (default) the body's lateral direction, the normal of the plane the shank swings in
        with the world's vertical from ``q_world_camera``
        (:class:`~legtrack.camera.lateral.LateralEstimator`), made orthogonal to each
        segment's long axis; ``"optical_axis"`` the optical axis made orthogonal to it (the
        lateral estimator's fallback while the swing is not clear). A camera yawed from the
        side view by ``psi`` makes the optical axis ``psi`` off the markers' normal: the
        tilt ``|n . r|`` is then ``1 / cos(psi)`` too large (+9 % at 24 deg, a depth 4.5 %
        too far: 10-20 cm at 2-4 m) and a 3-8 cm marker offset is applied ``sin(psi)``
        (40 %) off across the image. The default corrects the offsets (``tilt_from_lateral``
        False): wide tuning walk seed 112 (yawed 20.5 deg) camera-only 2D 1.31 / 1.15 /
        1.32 -> 0.91 / 0.43 / 0.60 cm; with the tilt as well, 3D 2.6 / 2.5 / 2.7 -> 1.1 /
        1.0 / 1.4 cm (docs/camera.md, "Yawed cameras").
    lateral : LateralParams
        The lateral estimator's settings (used with ``lateral_source="motion"``).
    tilt_from_lateral : bool
        With ``lateral_source="motion"``, take the markers' tilt ``|n . r|`` from the lateral
        direction too (True), or from the optical-axis frame (False, default: the lateral
        direction moves the joints, i.e. the marker offsets, only). True corrects the tilt of
        a yawed camera (``1 / cos(psi)``) but closes a loop: the lateral direction comes from
        the depths, the depths from the tilt; on far 8 px markers it ran away and the tracker
        lost the markers (docs/camera.md, "Yawed cameras").
    border_px : float or None
        A marker whose blob reaches within this many pixels of the image border is left
        out of the frame (status ``at_border``): a marker cut by the border (entering or
        leaving the view) has its centroid pulled inwards and its area too small, which
        puts it far behind the leg (measured on the overground walks of the tuning family:
        the camera hip up to 13 cm off at the view's edge). The blob's extent is its
        centroid +- ``sqrt(3 var)`` along each image axis (a square's half side; a cut
        marker's centroid and extent shrink together, so its extent still reaches the
        edge). Default 1.0; None keeps every blob.
    smooth_depth : bool
        Batch tracking (:func:`track_camera`) only: after the last frame, a Rauch-Tung-Striebel
        backward pass over the depth filter's stored states (:mod:`legtrack.camera.smooth`)
        gives every frame's marker depths, the joints and their covariances from the frames
        before and after it (``depth.mode = "fused"``). The streaming tracker
        (:class:`CameraTracker`, ``legtrack live``) stays causal. Default True
        (docs/camera.md, "Offline smoothing").
    offline_tilt : bool
        With ``smooth_depth`` and ``lateral_source="motion"``: after the smoothing, the
        camera's yaw from the side view is estimated from the whole recording at once
        (:meth:`~legtrack.camera.lateral.LateralEstimator.session_yaw_rad`, the shank's
        smoothed long axes), and, when that estimate is clear, the depth filter is run
        again over the frames' stored measurements with the markers' tilt ``|n . r|``
        from the lateral direction of that yaw (the segment z axis of each frame's own
        smoothed markers; the blob moments' share as before), then smoothed. The causal
        loop of ``tilt_from_lateral`` (lateral from the depths, depths from the tilt) is
        not closed: the identification, the statuses and the yaw come from the first
        pass. Default True (docs/camera.md, "Offline smoothing").
    offline_tilt_max_split_deg : float
        The offline yaw is used only when the two halves of the recording give yaws within
        this many degrees of each other. Default 4.
    offline_tilt_min_side_px : float
        The offline tilt is used only when the markers' median side over the recording (the
        square root of the measured area) is at least this, pixels. Smaller blobs through
        4:2:0 chroma are measured several per cent too large, which the yaw's tilt error
        (``1 / cos(psi)``, the other way) happened to offset: removing only the tilt made
        those depths worse (wide tuning runs 113, 7.2 px measured, and 101, 7.9 px: knee
        depth 27.1 -> 28.0 and 7.3 -> 8.9 cm; run 133, 8.3 px: 11.3 -> 7.8 cm). Default 8.1,
        between the two.
    offline_tilt_iterations : int
        Passes of the offline tilt: after each, the yaw is estimated again from the
        re-run's smoothed shank axes, and the filter re-run with it, until the yaw moves
        less than 0.5 deg, the new estimate is not clear (the last clear one is kept), or
        this many passes ran. Depths that are systematically too far pull the yaw towards
        0 (``legtrack.camera.lateral``); a pass with less of the yaw's tilt error moves it
        back part of the way on some recordings and away on others (wide tuning family: no
        consistent gain). Default 1 (docs/camera.md, "Offline smoothing").
    offline_tilt_nis_check : bool
        The offline tilt's yaw is kept only when the re-run filter's total normalised
        innovation squared with it is below that with its negative and with the optical
        axis (no yaw): a yaw of the wrong sign, or one the measurements do not support, is
        left out. It rejected right-signed yaws that lowered the depth error on the wide
        tuning family. Default False (docs/camera.md, "Offline smoothing").
    offline_lateral_joints : bool
        With the offline tilt in use, the marker offsets (the joints) are applied with its
        lateral direction too, instead of the causal estimate of each frame. Default True
        (wide tuning family, 10 clean sessions, camera-only 2D median hip / knee / ankle
        1.21 / 0.94 / 0.91 -> 0.87 / 0.90 / 0.74 cm; docs/camera.md, "Offline smoothing").
    offline_tilt_moments : bool
        With ``offline_tilt``: the offline re-run of the depth filter (made whether or not
        the yaw is clear) takes each sharp blob's ``|n . r|`` as the inverse-variance blend
        of its moments' (:func:`legtrack.camera.depth.cos_tilt_from_moments`) and the
        segment frame's, whatever the blob's size: the moments' weight is
        ``sigma_seg^2 / (sigma_seg^2 + sigma_mom^2)``, ``sigma_mom`` the moments' own
        frame-to-frame scatter over the recording (per marker, from second differences),
        ``sigma_seg`` = ``offline_segment_tilt_sigma``. The segment frame cannot see the
        segment's rotation about its long axis (hip rotation, a camera yawed from the side
        view), the moments can. Default False: it lowers the wide tuning family's clean
        depth medians (4.29 / 6.37 / 4.61 -> 2.48 / 1.91 / 1.96 cm), but the moments'
        ``|n . r| = sqrt(lambda_min / lambda_max)`` is biased low by any anisotropy the codec
        adds, most where the marker faces the camera, and that bias does not show in the
        frame-to-frame scatter: on the fixed scene's mp4v blobs the depths went 0.56 / 0.87 /
        1.09 -> 1.61 / 2.25 / 1.50 cm (docs/camera.md, "Depth error by term").
    offline_segment_tilt_sigma : float
        1 sigma of the segment frame's ``|n . r|`` (its error over a recording: 1-7 % on
        the wide tuning family's clean sessions, median 3 %). Default 0.04.
    offline_depth_accel_sigma_m_s2 : float or tuple of float
        The offline re-run's process noise per marker (hip, knee, ankle; m/s^2; one value
        for all three is broadcast; applied where the re-run is made): the knee
        and ankle swing (running: +-0.3-0.5 m at 1.4 strides/s, 20-40 m/s^2 peak), the hip
        does not; the forward pass keeps ``depth.depth_accel_sigma_m_s2`` (its predictions
        feed the identification). Default (4, 15, 15), chosen on the wide tuning family
        against (4, 25, 25) and (4, 4, 4) (docs/camera.md, "Depth error by term").
    """

    detect: DetectParams = field(default_factory=DetectParams)
    identify: IdentifyParams = field(default_factory=IdentifyParams)
    depth: DepthParams = field(default_factory=DepthParams)
    area_source: str = "subpixel"
    lateral_faces_camera: bool = True
    centroid_sigma_px: float = 0.3
    offset_sigma_m: float = 0.005
    velocity_smoothing: float = 0.7
    depth_reset_after_frames: int = 3
    depth_reset_sigma_m: float = 0.15
    blur_plateau_correction: bool = True
    sharp_elongation: float = 1.08
    plateau_memory: float = 0.1
    blur_min_speed_frac: float = 0.3
    area_sigma_per_elongation: float = 0.1
    return_min_area_ratio: float = 0.85
    search_window: bool = True
    full_search_every_frames: int = 15
    window_margin_px: float = 24.0
    max_window_fraction: float = 0.6
    lateral_source: str = "motion"
    lateral: LateralParams = field(default_factory=LateralParams)
    border_px: float | None = 1.0
    tilt_from_lateral: bool = False
    smooth_depth: bool = True
    offline_tilt: bool = True
    offline_tilt_max_split_deg: float = 4.0
    offline_tilt_min_side_px: float = 8.1
    offline_tilt_iterations: int = 1
    offline_tilt_nis_check: bool = False
    offline_lateral_joints: bool = True
    offline_tilt_moments: bool = False
    offline_segment_tilt_sigma: float = 0.04
    offline_depth_accel_sigma_m_s2: tuple = (4.0, 15.0, 15.0)

    @classmethod
    def paper(cls) -> "CameraParams":
        """Closest to the paper's camera system: thresholded pixel count (half contrast), no tilt
        correction, no area-scale state (the area model taken at face value), the written
        lengths trusted, fused with the distance model by the Kalman filter. Identification
        and offsets as the default."""
        return cls(area_source="thresholded",
                   depth=DepthParams(tilt_correction=False, area_scale_log_sigma=1e-6, area_scale_rw_per_sqrt_s=0.0,
                                     length_rel_sigma=0.0))

    def __post_init__(self):
        if self.area_source not in ("subpixel", "thresholded"):
            raise ValueError(f"area_source must be 'subpixel' or 'thresholded', got {self.area_source!r}")
        if self.lateral_source not in ("motion", "optical_axis"):
            raise ValueError(f"lateral_source must be 'motion' or 'optical_axis', got {self.lateral_source!r}")


@dataclass
class FrameResult:
    """One frame's camera result.

    Attributes
    ----------
    t_s : float
    status : tuple of 3 str
        ``"ok"`` or the reason the marker is missing.
    uv_px : ndarray (3, 2)
        Measured centroids (distorted image), NaN if missing.
    area_px, thresholded_px, contrast_dn, elongation : ndarray (3,)
    depth_m, depth_sigma_m : ndarray (3,)
        Marker depth along the optical axis (NaN if missing) and its filter 1 sigma.
    p_camera_markers_m, p_camera_joints_m : ndarray (3, 3)
    cov_camera_joints_m2 : ndarray (3, 3, 3)
    cov_depth_m2 : ndarray (3, 3)
        Covariance of the three joints' depths (camera z), m^2: the depth filter's marker
        depth covariance plus the offset variance on the diagonal (equal to
        ``cov_camera_joints_m2[m, 2, 2]``); NaN rows/columns for missing joints.
    blobs : Blobs
        Every candidate of the frame (incl. merged pieces and unassigned blobs).
    blob_of_marker : tuple of 3 int
        Index into ``blobs`` per marker, -1 if missing.
    nis : float
        Depth-filter normalised innovation squared (NaN when not updated).
    """

    t_s: float
    status: tuple
    uv_px: np.ndarray
    area_px: np.ndarray
    thresholded_px: np.ndarray
    contrast_dn: np.ndarray
    elongation: np.ndarray
    depth_m: np.ndarray
    depth_sigma_m: np.ndarray
    p_camera_markers_m: np.ndarray
    p_camera_joints_m: np.ndarray
    cov_camera_joints_m2: np.ndarray
    blobs: Blobs
    blob_of_marker: tuple
    nis: float
    cov_depth_m2: np.ndarray = field(default_factory=lambda: np.full((3, 3), np.nan))


def blob_at_border(blobs: Blobs, idx, width_px: int, height_px: int, border_px: float) -> np.ndarray:
    """(k,) bool: the blobs ``idx`` reach within ``border_px`` of the image border.

    A blob's extent is its centroid +- ``sqrt(3 var)`` along u and v (``var`` its second
    central moment: a square of side ``s`` has ``s^2 / 12``, so the extent is its half side);
    the image spans ``-0.5 .. W - 0.5`` (pixel centres at integers).
    """
    idx = np.asarray(idx, int)
    u, v = blobs.u_px[idx], blobs.v_px[idx]
    hu = np.sqrt(3.0 * np.maximum(blobs.cov_px2[idx, 0, 0], 0.0))
    hv = np.sqrt(3.0 * np.maximum(blobs.cov_px2[idx, 1, 1], 0.0))
    gap = np.minimum.reduce([u - hu + 0.5, v - hv + 0.5, width_px - 0.5 - (u + hu), height_px - 0.5 - (v + hv)])
    return gap < border_px


_NAN333 = np.full((3, 3, 3), np.nan)
_NAN33 = np.full((3, 3), np.nan)


def joint_covariances(have, depth_m, depth_sigma_m, rays, cov_filter_m2, has_filter, f_px: float,
                      centroid_sigma_px: float, offset_sigma_m: float):
    """The joints' covariances of F frames (vectorised; one frame is F = 1).

    Parameters
    ----------
    have : ndarray (F, 3) bool
        The joint has a depth.
    depth_m, depth_sigma_m : ndarray (F, 3)
        Marker depth and its 1 sigma, m.
    rays : ndarray (F, 3, 3)
        ``(x', y', 1)`` per marker.
    cov_filter_m2 : ndarray (F, 3, 3) or None
        The depth filter's marker-depth covariance where ``has_filter`` (F,) (else, and when
        None, the depth sigmas' squares on the diagonal).
    f_px, centroid_sigma_px, offset_sigma_m : float
        See :class:`CameraParams`.

    Returns
    -------
    cov : ndarray (F, 3, 3, 3)
        Per joint: the depth variance along its ray, the centroid's lateral variance
        (``(Z sigma_px / f)^2`` on x and y) and the offset variance on the diagonal, m^2; NaN
        for joints without a depth.
    cov_z : ndarray (F, 3, 3)
        Joint-depth covariance (the filter's, cross-correlated, plus the offsets' variance on
        the diagonal), NaN rows and columns for joints without a depth.
    """
    have = np.asarray(have, bool)
    F = have.shape[0]
    cov = np.full((F, 3, 3, 3), np.nan)
    if have.any():
        r = rays[have]
        lat = (depth_m[have] * centroid_sigma_px / f_px) ** 2
        c = (depth_sigma_m[have] ** 2)[:, None, None] * (r[:, :, None] * r[:, None, :]) \
            + lat[:, None, None] * _DIAG_110
        c += offset_sigma_m ** 2 * _EYE3
        cov[have] = c
    sd2 = np.where(have, depth_sigma_m, 0.0) ** 2
    cov_z = sd2[:, :, None] * _EYE3
    if cov_filter_m2 is not None and np.any(has_filter):
        cov_z[has_filter] = cov_filter_m2[has_filter]
    cov_z = cov_z + offset_sigma_m ** 2 * _EYE3
    cov_z[np.broadcast_to(~have[:, :, None], cov_z.shape)] = np.nan
    cov_z[np.broadcast_to(~have[:, None, :], cov_z.shape)] = np.nan
    return cov, cov_z


class CameraTracker:
    """Streaming camera-only tracker.

    Parameters
    ----------
    camera : CameraConfig
    markers : MarkersConfig
    subject : Subject
    params : CameraParams
    compiled : bool
        Run the per-frame arithmetic on the three markers in the compiled kernels of
        :mod:`legtrack.camera.frame_kernels` (default) or in the readable NumPy steps (the same
        results within 1e-9 px and m; the tests compare them).

    Examples
    --------
    >>> tr = CameraTracker(cfg.camera, cfg.markers, cfg.subject)      # doctest: +SKIP
    >>> res = tr.process(frame_bgr, t_s)                               # doctest: +SKIP
    """

    def __init__(self, camera: CameraConfig, markers: MarkersConfig, subject: Subject,
                 params: CameraParams = CameraParams(), compiled: bool = True):
        import dataclasses
        self.compiled = compiled
        self.cam, self.markers, self.subject = camera, markers, subject
        dp = dataclasses.replace(params.detect, color=markers.color)
        self.params = dataclasses.replace(params, detect=dp)
        self.detector = MarkerDetector(dp)
        self.f_px = float(np.sqrt(camera.fx_px * camera.fy_px))
        self.marker_area_m2 = float(markers.side_m ** 2)
        self.pair_distance_m = geo.marker_pair_distances_m(markers, subject)
        self.identifier = MarkerIdentifier(params.identify, self.f_px, self.marker_area_m2, self.pair_distance_m,
                                           (camera.width_px, camera.height_px))
        self.depth = DepthFilter(params.depth, self.pair_distance_m)
        # per marker: last centroid (px; valid where _has_last), image velocity (px/s), its last
        # change (px/frame), when last seen (s, NaN before the first sighting), frames missing
        self._last_uv = np.full((3, 2), np.nan)
        self._has_last = np.zeros(3, np.bool_)
        self._vel = np.zeros((3, 2))
        self._acc = np.zeros(3)
        self._last_t = np.full(3, np.nan)
        self._n_missing = np.zeros(3, np.int64)
        self._R = None  # segment -> R_camera_segment from the last frame
        sign = 1.0 if (subject.side == "right") == params.lateral_faces_camera else -1.0
        self.lateral = LateralEstimator(camera.q_world_camera, sign, params.lateral)
        self._plateau_ref = np.full(3, np.nan)  # each marker's contrast when sharp (EMA; NaN: none yet)
        self._since_full = 0  # frames since the last whole-frame search
        self._k_gate = math.sqrt(params.identify.missing_cost)
        # the marker offsets and the optical axis' sign, as geometry.joints_kernel takes them
        self._offsets = geo.marker_offsets(markers) + (1.0 if (subject.side == "right") == params.lateral_faces_camera
                                                       else -1.0,)
        dpp = params.depth
        # the compiled steps' parameters as arrays (frame_kernels)
        self._measure_prm = np.array([params.sharp_elongation, params.plateau_memory, params.blur_min_speed_frac,
                                      float(params.blur_plateau_correction), params.area_sigma_per_elongation,
                                      dpp.area_rel_sigma], float)
        self._tilt_source = ("segment", "moments", "auto").index(dpp.tilt_source)
        self._R_arr = np.zeros((2, 3, 3))  # self._R as the kernels take it (thigh, shank)
        self._intrinsics = geo.intrinsics(camera)
        #: Per frame, ``(DepthUpdate or None, the lateral direction the joints used or None,
        #: the update's inputs or None)`` while a list (the batch tracker's record for the
        #: offline smoother; the inputs ``(t_s, rays, area_norm, area_sigma, c_mom, w_seg,
        #: resets, cos_moments)``: the tilt was ``c_mom + w_seg |n . r|``, the markers the filter
        #: rejected have a NaN area, ``resets`` lists ``(marker, the steady markers)``,
        #: ``cos_moments`` the blobs' own ``|n . r|`` from their moments whatever their size
        #: (NaN when blurred or missing)); None keeps nothing (streaming).
        self.depth_log = None
        #: The offline tilt's record and its yaw ``(psi_rad, info)`` (``CameraParams.offline_tilt``).
        self.depth_log_refined = None
        self.offline_yaw = None
        #: Frames searched in a window, of which with a marker lost in the previous frame, and
        #: windowed frames searched whole again (diagnostics).
        self.n_window_frames = 0
        self.n_window_frames_lost = 0
        self.n_window_retries = 0

    # -- state ----------------------------------------------------------------------------
    def get_state(self) -> dict:
        """Everything the tracker remembers between frames (a copy; see :meth:`set_state`)."""
        import copy
        return copy.deepcopy({"last_uv": self._last_uv, "has_last": self._has_last, "vel": self._vel,
                              "acc": self._acc, "last_t": self._last_t, "n_missing": self._n_missing, "R": self._R,
                              "plateau_ref": self._plateau_ref, "since_full": self._since_full,
                              "depth": self.depth.get_state(), "lateral": self.lateral.get_state()})

    def set_state(self, state: dict) -> None:
        """Restore a state from :meth:`get_state` (a run split in two equals one run)."""
        import copy
        s = copy.deepcopy(state)
        self._last_uv, self._has_last, self._vel, self._acc = s["last_uv"], s["has_last"], s["vel"], s["acc"]
        self._last_t, self._n_missing = s["last_t"], s["n_missing"]
        self._set_R(s["R"])
        self._plateau_ref = s["plateau_ref"]
        self._since_full = s.get("since_full", 0)
        self.depth.set_state(s["depth"])
        if "lateral" in s:
            self.lateral.set_state(s["lateral"])

    def _set_R(self, R) -> None:
        """The segment frames of the last frame with a segment seen (dict or None)."""
        self._R = R
        if R is not None:
            self._R_arr = np.ascontiguousarray(np.stack([R["thigh"], R["shank"]]), dtype=float)

    # -- 2D prediction ------------------------------------------------------------------
    def _predictions(self, t_s: float):
        preds = []
        zs = None
        scale = 1.0
        if self.depth.x is not None:
            # each marker's depth is extrapolated with the filter's velocity no further than
            # the horizon after which a coasted depth is not trusted, counted from the
            # marker's last sighting: the filter coasts through seconds without a marker,
            # and its depths, metres off, would predict areas that reject the return
            t_d = t_s if self.depth.t is None else self.depth.t
            horizon = self.params.depth_reset_after_frames / self.cam.fps
            x = self.depth.x
            zs = []
            for m in range(3):
                lt = float(self._last_t[m])
                since = t_d if lt != lt else lt
                ahead = min(t_s - since, horizon) - (t_d - since)
                zs.append(float(x[m]) + ahead * float(x[m + 3]))
            scale = self.depth.area_scale
        loose = None  # size of a marker whose depth has coasted: from the leg's seen markers, loosely
        if zs is not None:
            seen = [zs[m] for m in range(3) if self._n_missing[m] == 0 and math.isfinite(zs[m]) and zs[m] > 0]
            zl = _median(seen) if seen else _median(zs)
            if math.isfinite(zl) and zl > 0:
                loose = scale * self.f_px ** 2 * self.marker_area_m2 / zl ** 2
        fps_dt = 1.0 / self.cam.fps
        ip = self.params.identify
        for m in range(3):
            n_missing = int(self._n_missing[m])
            coasted = n_missing >= self.params.depth_reset_after_frames
            if not self._has_last[m]:
                preds.append(MarkerPrediction(None, n_missing, loose, 0.0, ip.area_log_sigma_coasted))
                continue
            dt = t_s - float(self._last_t[m])
            vu, vv = float(self._vel[m, 0]), float(self._vel[m, 1])
            uv = np.array([float(self._last_uv[m, 0]) + vu * dt, float(self._last_uv[m, 1]) + vv * dt])
            area, sa = None, None
            if coasted:
                area, sa = loose, ip.area_log_sigma_coasted
            elif zs is not None and math.isfinite(zs[m]) and zs[m] > 0:
                area = scale * self.f_px ** 2 * self.marker_area_m2 / zs[m] ** 2
            speed = math.sqrt(vu * vu + vv * vv) * fps_dt
            preds.append(MarkerPrediction(uv, n_missing, area, speed, sa, float(self._acc[m])))
        return preds

    def _update_tracks(self, t_s: float, uv: np.ndarray):
        a = self.params.velocity_smoothing
        max_missing = self.params.identify.max_missing_frames
        for m in range(3):
            u, v = float(uv[m, 0]), float(uv[m, 1])
            if math.isfinite(u) and math.isfinite(v):
                if self._has_last[m] and self._n_missing[m] <= max_missing:
                    dt = t_s - float(self._last_t[m])
                    if dt > 0:
                        nu, nv = (u - float(self._last_uv[m, 0])) / dt, (v - float(self._last_uv[m, 1])) / dt
                        ou, ov = float(self._vel[m, 0]), float(self._vel[m, 1])
                        du, dv = nu - ou, nv - ov
                        self._acc[m] = math.sqrt(du * du + dv * dv) / self.cam.fps
                        if self._n_missing[m] == 0:
                            nu, nv = a * nu + (1 - a) * ou, a * nv + (1 - a) * ov
                        self._vel[m, 0], self._vel[m, 1] = nu, nv
                else:
                    self._vel[m] = 0.0
                    self._acc[m] = 0.0
                self._last_uv[m, 0], self._last_uv[m, 1] = u, v
                self._has_last[m] = True
                self._last_t[m] = t_s
                self._n_missing[m] = 0
            else:
                self._n_missing[m] += 1
                if self._n_missing[m] > max_missing:
                    self._has_last[m] = False
                    self._last_uv[m] = np.nan

    def search_window(self, preds) -> list | None:
        """The windows ``(u0, v0, u1, v1)`` (pixels), one per marker, to search given the
        predictions, or None when the whole frame must be searched (see
        ``CameraParams.search_window``)."""
        p = self.params
        if not p.search_window or self._since_full + 1 >= p.full_search_every_frames:
            return None
        W, H = self.cam.width_px, self.cam.height_px
        ip = p.identify
        k_gate = self._k_gate
        wins = []
        total = 0
        for pr in preds:
            if pr.uv_px is None or pr.area_px is None or pr.n_missing > ip.max_missing_frames:
                return None  # a marker that may be acquired anywhere: the whole frame
            pu, pv = float(pr.uv_px[0]), float(pr.uv_px[1])
            if not (math.isfinite(pu) and math.isfinite(pv)):
                return None
            sig = ip.gate_px + ip.gate_speed_frac * pr.speed_px + ip.gate_accel_frac * pr.accel_px
            side = math.sqrt(max(pr.area_px, 1.0))
            if pr.n_missing == 0:
                reach = k_gate * sig
            else:
                # a marker lost for n frames takes no blob beyond its stale gate, which grows
                # with n; a looser expected size (coasted depth) admits larger blobs
                reach = ip.stale_gate_sigmas * (sig + ip.gate_growth_px * pr.n_missing)
                sa = ip.area_log_sigma_tracked if pr.area_log_sigma is None else pr.area_log_sigma
                side *= math.exp(0.5 * k_gate * max(sa - ip.area_log_sigma_tracked, 0.0))
            # a candidate's centroid lies within the gate; its pixels (the largest, most
            # elongated blob the size and shape tests accept) within ~1.5 sides + the blur
            r = reach + 1.5 * side * (ip.max_elongation / 2.5) + pr.speed_px + p.window_margin_px
            u0, v0 = max(math.floor(pu - r), 0), max(math.floor(pv - r), 0)
            u1, v1 = min(math.ceil(pu + r) + 1, W), min(math.ceil(pv + r) + 1, H)
            if u1 <= u0 or v1 <= v0:
                return None
            wins.append((u0, v0, u1, v1))
            total += (u1 - u0) * (v1 - v0)
        if total > p.max_window_fraction * W * H:
            return None
        return wins

    def _detect_and_assign(self, frame_bgr: np.ndarray, preds, half=None):
        """Blobs and their assignment: in the predicted window when that gives the whole-frame
        answer (see ``CameraParams.search_window``), else from the whole frame."""
        win = self.search_window(preds)
        if win is not None:
            blobs = self.detector.detect(frame_bgr, win, half)
            asg = self.identifier.assign(blobs, preds)
            if asg.local:
                self._since_full += 1
                self.n_window_frames += 1
                self.n_window_frames_lost += any(pr.n_missing > 0 for pr in preds)
                return asg
            self.n_window_retries += 1
        self._since_full = 0
        return self.identifier.assign(self.detector.detect(frame_bgr, None, half), preds)

    @staticmethod
    def _along_motion(cov_px2: np.ndarray, vel: np.ndarray, min_cos: float = 0.7) -> bool:
        """The blob's long axis is along the image velocity (|cos| >= ``min_cos``)."""
        w, v = np.linalg.eigh(cov_px2)
        n = np.linalg.norm(vel)
        return bool(n > 0 and abs(v[:, 1] @ vel) / n >= min_cos)

    # -- one frame ----------------------------------------------------------------------
    def process(self, frame_bgr: np.ndarray, t_s: float, half=None) -> FrameResult:
        """Track one frame (BGR uint8, (H, W, 3)) taken at session time ``t_s`` (s); ``half`` the
        frame's ``self.detector.half_frame(frame_bgr)`` when already computed (the same result)."""
        r, rays, cov_filter = self._process(frame_bgr, t_s, half)
        have = np.isfinite(r.depth_m)[None]
        cov, cov_z = joint_covariances(have, r.depth_m[None], r.depth_sigma_m[None], rays[None],
                                       None if cov_filter is None else cov_filter[None],
                                       np.array([cov_filter is not None]), self.f_px, self.params.centroid_sigma_px,
                                       self.params.offset_sigma_m)
        r.cov_camera_joints_m2, r.cov_depth_m2 = cov[0], cov_z[0]
        return r

    def _process(self, frame_bgr: np.ndarray, t_s: float, half=None):
        """:meth:`process` without the joints' covariances: ``(result with NaN covariances, rays
        (3, 3), the depth filter's marker-depth covariance (3, 3) or None)``, what
        :func:`joint_covariances` needs (:func:`track_camera` computes them after the loop)."""
        p = self.params
        preds = self._predictions(t_s)
        asg = self._detect_and_assign(frame_bgr, preds, half)
        cand = asg.candidates
        idx = np.array(asg.blob, np.int64)
        if self.compiled:
            out, flags = fk.measure_markers(
                cand.u_px, cand.v_px, cand.area_px, cand.n_thresholded_px, cand.contrast_dn, cand.cov_px2, idx,
                float(self.cam.width_px), float(self.cam.height_px),
                float("nan") if p.border_px is None else float(p.border_px), p.area_source == "subpixel", t_s,
                float(self.cam.fps), self._last_uv, self._has_last, self._n_missing, self._last_t, self._vel,
                self._plateau_ref, self._measure_prm)
            ok, at_border, blurred = flags[:, 0] == 1, flags[:, 1] == 1, flags[:, 2] == 1
            uv = out[:, :2].copy()
            area_px, thr_px, contrast, elong, a_meas, area_sig = (out[:, k].copy() for k in range(2, 8))
        else:
            ok, at_border, blurred, uv, area_px, thr_px, contrast, elong, a_meas, area_sig = \
                self._measure_reference(cand, idx, t_s)
        rays = np.full((3, 3), np.nan)
        J = np.zeros((3, 2, 2))
        n_ok = int(ok.sum())
        if n_ok:
            xy, J[ok] = geo.undistort_with_jacobian(uv[ok], self.cam, 1.0, self._intrinsics)
            rays[ok, :2] = xy
            rays[ok, 2] = 1.0
        if self.compiled:
            cov_blob = np.zeros((3, 2, 2))
            if n_ok:
                cov_blob[ok] = cand.cov_px2[idx[ok]]
            lo, hi = p.depth.moments_side_px
            area_norm, cos_tilt, c_mom, w_seg = fk.tilt_and_area(ok, blurred, a_meas, area_px, rays, J, cov_blob, self._R_arr,
                                                   self._R is not None, self._offsets[1], p.depth.tilt_correction,
                                                   self._tilt_source, float(lo), float(hi))
        else:
            area_norm, cos_tilt, c_mom, w_seg = self._tilt_reference(cand, idx, ok, blurred, a_meas, area_px, rays, J)
        nan3 = np.full(3, np.nan)
        depth = nan3.copy()
        depth_sd = nan3.copy()
        cov_z = None
        nis = float("nan")
        upd = None
        status = list(asg.reason)
        for m in np.flatnonzero(at_border):
            status[m] = AT_BORDER
        resets = []
        if p.depth.mode == "fused":
            if self.depth.x is not None:
                back = [m for m in range(3) if ok[m] and self._n_missing[m] >= p.depth_reset_after_frames]
                steady = [m for m in range(3) if ok[m] and m not in back]
                for m in back:  # back after a gap: forget the coasted depth
                    if steady:  # near the depth of the leg's markers seen all along (not its own area:
                        # a partly hidden marker would then agree with itself)
                        z0 = _median(self.depth.x[steady])
                        a_exp = self.depth.area_scale * self.marker_area_m2 * cos_tilt[m] / z0 ** 2
                        alone = not any(ok[k] for k in ((1,), (0, 2), (1,))[m])
                        if alone and area_norm[m] < p.return_min_area_ratio * a_exp:  # still partly hidden
                            ok[m] = False
                            status[m] = REJECTED_SHAPE
                            for arr in (uv, area_px, thr_px, contrast, elong, rays, area_norm):
                                arr[m] = np.nan
                            continue
                        self.depth.reset_marker(m, z0, p.depth_reset_sigma_m)
                        resets.append((m, tuple(steady)))
                    else:
                        z0 = float(area_depth_m(area_norm[m], self.marker_area_m2, cos_tilt[m]))
                        self.depth.reset_marker(m, z0 * np.sqrt(self.depth.area_scale), 0.1 * z0)
                        resets.append((m, ()))
            inputs = None if self.depth_log is None else (t_s, rays.copy(), area_norm.copy(), area_sig.copy(),
                                                          c_mom, w_seg, resets,
                                                          self._moments_cos(ok, blurred, rays, J, cand, idx))
            upd = self.depth.update(t_s, rays, area_norm, cos_tilt, self.marker_area_m2, area_sig)
            for m in (upd.rejected if upd is not None else ()):
                ok[m] = False
                status[m] = REJECTED_SHAPE
                for arr in (uv, area_px, thr_px, contrast, elong, rays, area_norm):
                    arr[m] = np.nan
            if upd is not None:
                depth = np.where(ok, self.depth.x[:3], np.nan)
                depth_sd = np.where(ok, np.sqrt(np.diag(self.depth.P)[:3]), np.nan)
                cov_z = self.depth.P[:3, :3].copy()
                nis = upd.nis
        else:
            za = np.full(3, np.nan)
            za[ok] = area_depth_m(area_norm[ok], self.marker_area_m2, cos_tilt[ok])
            if p.depth.mode == "area":
                depth = za
                depth_sd = 0.5 * p.depth.area_rel_sigma * za
            else:
                depth = distance_model_depths(rays, self.pair_distance_m)
                depth = np.where(ok, np.where(np.isfinite(depth), depth, za), np.nan)
                depth_sd = depth * p.depth.distance_sigma_m / np.array([self.pair_distance_m[0],
                                                                        np.mean(self.pair_distance_m),
                                                                        self.pair_distance_m[1]])
        pm = depth[:, None] * rays
        off, seg, s_axis = self._offsets
        lateral_used = None
        if p.lateral_source == "motion":
            lateral_used = self.lateral.lateral_camera()
            pj, Rs = geo.joints_kernel(pm, off, seg, s_axis, True, lateral_used, 2)
            if not p.tilt_from_lateral:
                # the next frame's tilt (and the lateral estimator's input) from the optical-axis
                # frame: the lateral direction then moves the joints only, never the depths
                _, Rs = geo.joints_kernel(pm, off, seg, s_axis, False, _ZERO3, 2)
        else:
            pj, Rs = geo.joints_kernel(pm, off, seg, s_axis, False, _ZERO3, 2)
        have = ok & np.isfinite(depth)
        if (ok[0] and ok[1]) or (ok[1] and ok[2]):
            self._R = {"thigh": Rs[0], "shank": Rs[1]}
            self._R_arr = Rs
            self.lateral.update(t_s, [Rs[k][:, 0] for k, seg_name in ((0, "thigh"), (1, "shank"))
                                      if seg_name in p.lateral.segments and have[k] and have[k + 1]])
        if self.depth_log is not None:
            if upd is not None and upd.rejected:
                inputs[2][list(upd.rejected)] = np.nan   # the filter's inputs, less what it rejected
            self.depth_log.append((upd if p.depth.mode == "fused" else None, lateral_used,
                                   inputs if p.depth.mode == "fused" else None))
        self._update_tracks(t_s, uv)
        blob_of = tuple(int(idx[m]) if ok[m] else -1 for m in range(3))
        # (have == isfinite(depth): depth is NaN wherever a marker is not ok)
        return (FrameResult(t_s, tuple(status), uv, area_px, thr_px, contrast, elong, depth, depth_sd, pm, pj,
                            _NAN333, cand, blob_of, nis, _NAN33), rays, cov_z)

    # -- the NumPy reference of the compiled steps (CameraTracker(..., compiled=False)) -------
    def _measure_reference(self, cand: Blobs, idx: np.ndarray, t_s: float):
        """:func:`legtrack.camera.frame_kernels.measure_markers` in NumPy (updates the plateaus)."""
        p = self.params
        ok = idx >= 0
        nan3 = np.full(3, np.nan)
        uv = np.full((3, 2), np.nan)
        area_px, thr_px, contrast, elong = nan3.copy(), nan3.copy(), nan3.copy(), nan3.copy()
        if ok.any():
            sel = idx[ok]
            uv[ok, 0], uv[ok, 1] = cand.u_px[sel], cand.v_px[sel]
            area_px[ok] = cand.area_px[sel]
            thr_px[ok] = cand.n_thresholded_px[sel]
            contrast[ok] = cand.contrast_dn[sel]
            elong[ok] = cand.elongation[sel]
        at_border = np.zeros(3, bool)
        if p.border_px is not None and ok.any():
            at_border[ok] = blob_at_border(cand, idx[ok], self.cam.width_px, self.cam.height_px, p.border_px)
            for m in np.flatnonzero(at_border):
                ok[m] = False
                for arr in (uv, area_px, thr_px, contrast, elong):
                    arr[m] = np.nan
        a_meas = (area_px if p.area_source == "subpixel" else thr_px).copy()
        area_sig = np.full(3, p.depth.area_rel_sigma)
        blurred = np.zeros(3, bool)
        for m in range(3):
            if not ok[m] or p.area_source != "subpixel":
                continue
            # motion over the last frame interval, ending at this frame
            if self._has_last[m] and self._n_missing[m] == 0 and t_s > self._last_t[m]:
                vel = (uv[m] - self._last_uv[m]) / (t_s - self._last_t[m])
            else:
                vel = self._vel[m]
            speed_px = float(np.linalg.norm(vel)) / self.cam.fps
            if elong[m] <= p.sharp_elongation:  # a sharp marker: remember its plateau
                ref = self._plateau_ref[m]
                self._plateau_ref[m] = contrast[m] if np.isnan(ref) else \
                    (1 - p.plateau_memory) * ref + p.plateau_memory * contrast[m]
            elif speed_px >= p.blur_min_speed_frac * np.sqrt(max(area_px[m], 1.0)) and \
                    self._along_motion(cand.cov_px2[idx[m]], vel):
                # (elongated along its motion AND fast: motion blur, not a partly hidden
                # marker nor one touching something)
                blurred[m] = True
                # motion blur longer than the plateau: the blob's own plateau is too low and
                # its area too large; use the plateau of the same marker when it was sharp
                ref = self._plateau_ref[m]
                if p.blur_plateau_correction and not np.isnan(ref) and contrast[m] < ref:
                    a_meas[m] *= contrast[m] / ref
                area_sig[m] += p.area_sigma_per_elongation * (elong[m] - 1.0)
        return ok, at_border, blurred, uv, area_px, thr_px, contrast, elong, a_meas, area_sig

    @staticmethod
    def _moments_cos(ok, blurred, rays, J, cand: Blobs, idx) -> np.ndarray:
        """Each sharp blob's ``|n . r|`` from its second moments (3,), NaN where missing or
        motion-blurred (the offline tilt's input, :func:`legtrack.camera.depth.cos_tilt_from_moments`)."""
        out = np.full(3, np.nan)
        sharp = np.flatnonzero(ok & ~np.asarray(blurred, bool))
        if sharp.shape[0]:
            Js = J[sharp]
            cov_n = Js @ cand.cov_px2[idx[sharp]] @ np.swapaxes(Js, 1, 2)
            out[sharp] = cos_tilt_from_moments(cov_n, rays[sharp, :2])
        return out

    def _tilt_reference(self, cand: Blobs, idx, ok, blurred, a_meas, area_px, rays, J):
        """:func:`legtrack.camera.frame_kernels.tilt_and_area` in NumPy."""
        p = self.params
        area_norm = np.full(3, np.nan)
        if ok.any():
            area_norm[ok] = a_meas[ok] * geo.jacobian_area(J[ok])
        cos_tilt = np.ones(3)
        c_mom, w_seg = np.zeros(3), np.ones(3)  # cos_tilt = c_mom + w_seg * (the segment's |n . r|)
        if p.depth.tilt_correction and self._R is not None:
            for m, name in enumerate(MARKERS):
                if ok[m]:
                    n = self._R[self.markers.placement(name).segment][:, 2]
                    cos_tilt[m] = max(abs(float(n @ rays[m])), 0.2)
        if p.depth.tilt_correction and p.depth.tilt_source != "segment" and ok.any():
            sharp = np.flatnonzero(ok & ~blurred)
            if p.depth.tilt_source == "auto":
                lo, hi = p.depth.moments_side_px
                wm = np.clip((np.sqrt(np.maximum(area_px, 0.0)) - lo) / max(hi - lo, 1e-9), 0.0, 1.0)
                if self._R is None:
                    wm[:] = 1.0
                sharp = sharp[wm[sharp] > 0]
            else:
                wm = np.ones(3)
            if sharp.shape[0]:
                Js = J[sharp]
                cov_n = Js @ cand.cov_px2[idx[sharp]] @ np.swapaxes(Js, 1, 2)
                cm = cos_tilt_from_moments(cov_n, rays[sharp, :2])
                for k, m in enumerate(sharp):
                    if np.isfinite(cm[k]):
                        cos_tilt[m] = float(wm[m] * cm[k] + (1.0 - wm[m]) * cos_tilt[m])
                        c_mom[m], w_seg[m] = wm[m] * cm[k], 1.0 - wm[m]
        return area_norm, cos_tilt, c_mom, w_seg

# ----------------------------------------------------------------------------------------
# Batch
# ----------------------------------------------------------------------------------------

DETECTION_COLUMNS = ("frame", "time_s", "marker", "status", "u_px", "v_px", "area_px", "thresholded_px",
                     "contrast_dn", "elongation", "depth_m", "n_blobs")


@dataclass
class CameraTrack:
    """Camera-only tracking of a whole session (F frames).

    Attributes
    ----------
    frame_times_s : ndarray (F,)
    p_camera_joints_m, p_world_joints_m, p_camera_markers_m : ndarray (F, 3, 3)
        Joint centres (camera, world NED) and marker centres (camera); NaN where missing.
    cov_camera_joints_m2 : ndarray (F, 3, 3, 3)
    uv_px : ndarray (F, 3, 2)
    cov_depth_m2 : ndarray (F, 3, 3) or None
        Joint-depth covariance across the three joints (see :class:`FrameResult`).
    area_px, thresholded_px, contrast_dn, elongation, depth_m, depth_sigma_m : ndarray (F, 3)
    status : ndarray (F, 3) of str
        ``"ok"``, ``"not_found"``, ``"ambiguous"``, ``"rejected_shape"`` or ``"out_of_view"``.
    n_blobs : ndarray (F,) int
        Candidate blobs in the frame (assigned or not).
    nis : ndarray (F,)
    camera : CameraConfig
    """

    frame_times_s: np.ndarray
    p_camera_joints_m: np.ndarray
    p_world_joints_m: np.ndarray
    p_camera_markers_m: np.ndarray
    cov_camera_joints_m2: np.ndarray
    uv_px: np.ndarray
    area_px: np.ndarray
    thresholded_px: np.ndarray
    contrast_dn: np.ndarray
    elongation: np.ndarray
    depth_m: np.ndarray
    depth_sigma_m: np.ndarray
    status: np.ndarray
    n_blobs: np.ndarray
    nis: np.ndarray
    camera: CameraConfig
    cov_depth_m2: np.ndarray | None = None

    @property
    def valid(self) -> np.ndarray:
        """(F, 3) bool: the joint has an estimate."""
        return np.all(np.isfinite(self.p_camera_joints_m), axis=-1)

    def to_camera_joints(self) -> CameraJoints:
        """The camera -> fusion measurement (camera frame, with covariances)."""
        return CameraJoints(self.frame_times_s.copy(), self.p_camera_joints_m.copy(), self.p_camera_markers_m.copy(),
                            self.cov_camera_joints_m2.copy(), self.uv_px.copy(),
                            None if self.cov_depth_m2 is None else self.cov_depth_m2.copy())

    def write(self, out_dir) -> None:
        """Write ``joints_camera.csv`` (world frame, frame times) and ``camera_detections.csv`` atomically."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        write_joints_csv(out / "joints_camera.csv", self.frame_times_s, self.p_world_joints_m)
        write_detections_csv(out / "camera_detections.csv", self)


def write_detections_csv(path, tr: CameraTrack) -> None:
    """``camera_detections.csv``: one row per frame and marker (columns :data:`DETECTION_COLUMNS`)."""
    path = Path(path)
    F, M = len(tr.frame_times_s), len(MARKERS)
    # the numeric cells of each row (frame, marker): %.6g, empty when not finite
    cells = np.stack([tr.uv_px[..., 0], tr.uv_px[..., 1], tr.area_px, tr.thresholded_px, tr.contrast_dn,
                      tr.elongation, tr.depth_m], axis=-1).reshape(F * M, 7)
    num = format_table(cells, "%.6g", ",", "")
    times = format_table(np.asarray(tr.frame_times_s, float).reshape(F, 1), "%.9g", ",")
    n_blobs = [str(int(b)) for b in tr.n_blobs]
    lines = [",".join(DETECTION_COLUMNS)]
    for f in range(F):
        for m, name in enumerate(MARKERS):
            lines.append(f"{f},{times[f]},{name},{tr.status[f, m]},{num[f * M + m]},{n_blobs[f]}")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
        fh.write("\n".join(lines) + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def read_detections_csv(path) -> dict:
    """Read ``camera_detections.csv`` back: dict of column -> ndarray (strings for marker/status)."""
    import csv
    path = Path(path)
    if not path.is_file():
        raise InputError(str(path), "", "missing file")
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    if not rows or tuple(rows[0]) != DETECTION_COLUMNS:
        raise InputError(str(path), "line 1", f"expected the header {','.join(DETECTION_COLUMNS)}")
    cols = list(zip(*rows[1:])) if len(rows) > 1 else [()] * len(DETECTION_COLUMNS)
    out = {}
    for name, c in zip(DETECTION_COLUMNS, cols):
        if name in ("marker", "status"):
            out[name] = np.array(c, dtype=object)
        else:
            out[name] = np.array([float(x) if x != "" else np.nan for x in c])
    return out


def iter_video_frames(session: Session, expected: int | None = None, read_ahead: int = 0, prepare=None,
                      decode_threads: int | None = None):
    """Yield ``(index, frame_bgr)`` from the session's video, one at a time (flat memory).

    ``read_ahead`` frames are decoded ahead by a reader thread, which also calls ``prepare``
    on each frame (then ``(index, frame_bgr, prepare(frame_bgr))`` are yielded; see
    :class:`legtrack.io.video.VideoReader`); ``decode_threads``: FFmpeg's decoding threads
    (None: OpenCV's default).

    Raises
    ------
    InputError
        The video is missing or unreadable, a frame has the wrong size, or the number of
        decoded frames differs from ``expected`` (frames.csv), naming the frame.
    """
    cam = session.config.camera
    with VideoReader(session.video_path, (cam.width_px, cam.height_px), expected, read_ahead,
                     what="video file (named by key camera.file in session.toml)", size_from="session.toml",
                     count_from="frames.csv", prepare=prepare, decode_threads=decode_threads) as video:
        yield from video.frames()


def track_camera(session: Session, params: CameraParams = CameraParams(), progress: bool = False) -> CameraTrack:
    """Camera-only tracking of a session (streams the video; memory stays flat in the frame count).

    A reader thread decodes the video a few frames ahead and computes each frame's
    :meth:`~legtrack.camera.detect.MarkerDetector.half_frame` (the whole-frame part of the
    detection) beside the decoding, on the second core; the tracking thread searches the
    markers' windows in it. The results equal :meth:`CameraTracker.process` frame by frame.

    Parameters
    ----------
    session : legtrack.io.Session
        Needs ``[camera]`` and ``[markers]``.
    params : CameraParams
    progress : bool
        Show a tqdm progress bar on stderr.

    Returns
    -------
    CameraTrack

    Raises
    ------
    InputError
        No camera section, or a missing/corrupt/truncated video (the file and the frame).
    """
    cols, tracker = track_frames(session, params, progress)
    return finish_track(cols, tracker, params)


def track_frames(session: Session, params: CameraParams = CameraParams(), progress: bool = False):
    """:func:`track_camera`'s forward pass: every frame through a :class:`CameraTracker` that
    keeps the depth filter's record (``depth_log``) when ``params.smooth_depth``.

    Returns
    -------
    cols : dict of lists
        The per-frame results, for :func:`finish_track`.
    tracker : CameraTracker
    """
    cfg = session.config
    if cfg.camera is None or cfg.markers is None:
        raise UsageError(f"session {session.root}: no [camera] section, camera-only tracking is impossible")
    cam = cfg.camera
    times = session.frame_times_s
    expected = None if times is None or cam.frames is None else len(times)
    tracker = CameraTracker(cam, cfg.markers, cfg.subject, params)
    if params.smooth_depth and params.depth.mode == "fused":
        tracker.depth_log = []
    cols = {k: [] for k in ("t", "status", "uv", "area", "thr", "con", "elo", "dep", "dsd", "pm", "pj", "nb", "nis",
                            "rays", "covf", "hasf")}
    # decoding and each frame's half-resolution colour difference and threshold (the
    # whole-frame part of the detection) overlap tracking, on the reader thread. FFmpeg's own
    # threads are left at OpenCV's default: with one, the reader thread (decoding and the half
    # frame, 1.4-2.0 ms a frame on a loaded 2-core machine) paced the whole stage
    it = iter_video_frames(session, expected, read_ahead=READ_AHEAD_FRAMES, prepare=tracker.detector.half_frame)
    if progress:
        from tqdm import tqdm
        it = tqdm(it, total=expected, desc="camera", unit="frame")
    with opencv_threads(1):
        for i, frame, half in it:
            t = float(times[i]) if expected is not None else cam.t0_s + i / cam.fps
            r, rays, cov_filter = tracker._process(frame, t, half)
            for k, v in (("t", t), ("status", r.status), ("uv", r.uv_px), ("area", r.area_px),
                         ("thr", r.thresholded_px), ("con", r.contrast_dn), ("elo", r.elongation), ("dep", r.depth_m),
                         ("dsd", r.depth_sigma_m), ("pm", r.p_camera_markers_m), ("pj", r.p_camera_joints_m),
                         ("nb", len(r.blobs)), ("nis", r.nis), ("rays", rays),
                         ("covf", _NAN33 if cov_filter is None else cov_filter), ("hasf", cov_filter is not None)):
                cols[k].append(v)
    return cols, tracker


@contextlib.contextmanager
def opencv_threads(n: int):
    """OpenCV's own worker threads (``cv2.setNumThreads``) limited to ``n`` while the block
    runs, restored after (the setting is the process's).

    The per-frame OpenCV calls of the camera stage (resizes, thresholds, closings and labelling
    of images of 0.01-0.3 megapixels) gain nothing from OpenCV's pool: with its default of one
    thread per core, its workers wait actively between calls and cost 0.3-0.4 ms of CPU a frame
    on 640x480 video for the same results (``docs/benchmarks.md``). FFmpeg's decoding threads
    are set apart (:class:`~legtrack.io.video.VideoReader`'s ``decode_threads``) and unaffected.
    """
    import cv2
    before = cv2.getNumThreads()
    cv2.setNumThreads(int(n))
    try:
        yield
    finally:
        cv2.setNumThreads(before)


def finish_track(cols: dict, tracker: CameraTracker, params: CameraParams | None = None) -> CameraTrack:
    """The :class:`CameraTrack` of :func:`track_frames`' results, smoothed offline when
    ``params.smooth_depth`` (``params``: the tracker's own when None; its offline settings,
    ``smooth_depth`` and ``offline_tilt*``, may differ from the forward pass' as long as
    the forward pass kept its record). ``cols`` is left unchanged."""
    params = tracker.params if params is None else params
    cam = tracker.cam
    if params.smooth_depth and params.depth.mode == "fused" and tracker.depth_log is not None:
        cols = {k: list(v) for k, v in cols.items()}
        _smooth_columns(cols, tracker, params)
    pj = np.array(cols["pj"]).reshape(-1, 3, 3)
    depth, depth_sd = np.array(cols["dep"]).reshape(-1, 3), np.array(cols["dsd"]).reshape(-1, 3)
    # the covariances of all frames at once (nothing of them feeds the next frame)
    cov, cov_z = joint_covariances(np.isfinite(depth), depth, depth_sd, np.array(cols["rays"]).reshape(-1, 3, 3),
                                   np.array(cols["covf"]).reshape(-1, 3, 3), np.array(cols["hasf"], bool),
                                   tracker.f_px, params.centroid_sigma_px, params.offset_sigma_m)
    return CameraTrack(np.array(cols["t"]), pj, geo.camera_to_world(pj, cam), np.array(cols["pm"]).reshape(-1, 3, 3),
                       cov, np.array(cols["uv"]).reshape(-1, 3, 2), np.array(cols["area"]).reshape(-1, 3),
                       np.array(cols["thr"]).reshape(-1, 3), np.array(cols["con"]).reshape(-1, 3),
                       np.array(cols["elo"]).reshape(-1, 3), depth, depth_sd,
                       np.array(cols["status"], dtype=object).reshape(-1, 3), np.array(cols["nb"], int),
                       np.array(cols["nis"], float), cam, cov_z)


def _smooth_columns(cols: dict, tracker: CameraTracker, p: CameraParams) -> None:
    """Replace the per-frame depths, markers, joints and covariances in ``cols`` (lists, one
    entry per frame, as :func:`track_camera` collects them) by those of the depth filter's
    smoothed states (:func:`legtrack.camera.smooth.smooth_depth_log`); the frames' statuses,
    centroids and areas stay."""
    log = tracker.depth_log
    have, xs, Ps = smooth_depth_log([u for u, _, _ in log])
    off, seg, s_axis = tracker._offsets
    lateral_all = None
    if p.offline_tilt and p.lateral_source == "motion" and have.any():
        tracker.depth_log_refined = None
        lateral_all = _offline_tilt(cols, tracker, have, xs, p)
        if tracker.depth_log_refined is not None:   # the yaw's tilt, or the moments' alone
            have, xs, Ps = smooth_depth_log(tracker.depth_log_refined)
    for i in np.flatnonzero(have):
        dep = cols["dep"][i]
        ok = np.isfinite(dep)
        if not ok.any():
            continue
        rays = cols["rays"][i]
        depth = np.where(ok, xs[i, :3], np.nan)
        depth_sd = np.where(ok, np.sqrt(np.maximum(np.diag(Ps[i])[:3], 0.0)), np.nan)
        pm = depth[:, None] * rays
        lat = lateral_all if lateral_all is not None and p.offline_lateral_joints else log[i][1]
        if lat is None:
            pj, _ = geo.joints_kernel(pm, off, seg, s_axis, False, _ZERO3, 2)
        else:
            pj, _ = geo.joints_kernel(pm, off, seg, s_axis, True, lat, 2)
        cols["dep"][i], cols["dsd"][i], cols["pm"][i], cols["pj"][i] = depth, depth_sd, pm, pj
        cols["covf"][i], cols["hasf"][i] = Ps[i, :3, :3].copy(), True


def _smoothed_markers(cols: dict, xs: np.ndarray, i: int) -> np.ndarray:
    """Frame ``i``'s marker centres (3, 3) at the smoothed depths ``xs[i, :3]`` (NaN if missing)."""
    ok = np.isfinite(cols["dep"][i])
    return np.where(ok[:, None], cols["rays"][i] * xs[i, :3, None], np.nan)


def _offline_tilt(cols: dict, tracker: CameraTracker, have: np.ndarray, xs: np.ndarray, p: CameraParams):
    """The offline tilt (``CameraParams.offline_tilt``): the recording's yaw from the smoothed
    shank axes; when it is clear, the depth filter run again over the stored measurements with
    the tilt from the lateral direction of that yaw, its record left in
    ``tracker.depth_log_refined``. Returns the lateral direction (3,) used, or None (the yaw
    is not clear: the tilt stays on the optical-axis frame, and the depth filter runs again
    only for the moments' tilt, ``CameraParams.offline_tilt_moments``)."""
    log = tracker.depth_log
    F = len(log)

    def markers_and_yaw(have, xs):
        pms = [(_smoothed_markers(cols, xs, i) if have[i] else np.full((3, 3), np.nan)) for i in range(F)]
        axes = []
        for pm in pms:
            for seg_name, (a, b) in (("thigh", (0, 1)), ("shank", (1, 2))):
                if seg_name in p.lateral.segments:
                    axes.append(pm[a] - pm[b])
        psi, info = tracker.lateral.session_yaw_rad(np.array(axes).reshape(-1, 3), p.offline_tilt_max_split_deg)
        return pms, psi, info

    pms, psi, info = markers_and_yaw(have, xs)
    area = np.array(cols["area"], float)
    info["side_px"] = float(np.sqrt(np.nanmedian(area))) if np.isfinite(area).any() else float("nan")
    info["psi_passes_deg"] = [math.degrees(psi)]
    tracker.offline_yaw = (psi, info)
    if not np.isfinite(psi) or not info["side_px"] >= p.offline_tilt_min_side_px:
        if p.offline_tilt_moments:  # the moments' tilt on the optical-axis frame's
            tracker.depth_log_refined = _refilter(cols, tracker, pms, None, p)
        return None
    for k in range(max(int(p.offline_tilt_iterations), 1)):
        lat = tracker.lateral.lateral_for_yaw(psi)
        refined = _refilter(cols, tracker, pms, lat, p)
        if k + 1 >= p.offline_tilt_iterations:
            break
        have2, xs2, _ = smooth_depth_log(refined)
        pms2, psi2, _ = markers_and_yaw(have2, xs2)
        info["psi_passes_deg"].append(math.degrees(psi2))
        if not np.isfinite(psi2) or abs(psi2 - psi) < math.radians(0.5):
            break
        pms, psi = pms2, psi2
    if p.offline_tilt_nis_check:
        def total_nis(log_):
            return float(sum(u.nis for u in log_ if u is not None and np.isfinite(u.nis)))
        nis = {"yaw": total_nis(refined)}
        for name, cand in (("negative", -psi), ("optical_axis", float("nan"))):
            nis[name] = total_nis(_refilter(cols, tracker, pms, tracker.lateral.lateral_for_yaw(cand), p))
        info["nis"] = nis
        if not nis["yaw"] < min(nis["negative"], nis["optical_axis"]):
            info["nis_rejected"] = True
            tracker.offline_yaw = (float("nan"), info)
            if p.offline_tilt_moments:
                tracker.depth_log_refined = _refilter(cols, tracker, pms, None, p)
            return None
    tracker.offline_yaw = (psi, info)
    tracker.depth_log_refined = refined
    return lat


def moments_weights(cos_moments: np.ndarray, segment_sigma: float, min_samples: int = 20) -> np.ndarray:
    """The moments' weight in the offline tilt per marker (``CameraParams.offline_tilt_moments``).

    Parameters
    ----------
    cos_moments : ndarray (F, 3)
        Each frame's ``|n . r|`` from the blob moments (NaN where missing or blurred).
    segment_sigma : float
        1 sigma of the segment frame's ``|n . r|``.
    min_samples : int
        Fewer runs of three consecutive frames with moments than this give weight 0.

    Returns
    -------
    ndarray (3,): ``segment_sigma^2 / (segment_sigma^2 + sigma_mom^2)``, ``sigma_mom`` the
    robust scatter of the second differences over ``sqrt(6)`` (white noise ``sigma`` has
    second differences of ``sqrt(6) sigma``).
    """
    c = np.asarray(cos_moments, float).reshape(-1, 3)
    w = np.zeros(3)
    if c.shape[0] < 3:
        return w
    d2 = c[2:] - 2.0 * c[1:-1] + c[:-2]
    for m in range(3):
        v = d2[np.isfinite(d2[:, m]), m]
        if v.shape[0] >= min_samples:
            sd = 1.4826 * float(np.median(np.abs(v))) / math.sqrt(6.0)
            w[m] = segment_sigma ** 2 / (segment_sigma ** 2 + sd ** 2)
    return w


def _refilter(cols: dict, tracker: CameraTracker, pms: list, lat: np.ndarray | None, p: CameraParams,
              inputs: list | None = None, tilts: np.ndarray | None = None,
              pair_distances_m: np.ndarray | None = None) -> list:
    """The depth filter run again over the forward pass's stored measurements with the tilt
    ``|n . r|`` from the lateral direction ``lat`` (3,; None: the optical-axis frame) and each
    frame's markers ``pms[i]`` (3, 3), blended with the blob moments' when
    ``p.offline_tilt_moments``, and the offline process noise; returns its per-frame record
    (as ``tracker.depth_log``'s first entries). ``inputs`` (per frame, as the record's),
    ``tilts`` (F, 3) and ``pair_distances_m`` (F, 2), when given, are used instead of the
    record's measurements, the computed tilts and the written distances (the error budget's
    substitutions, ``bench/camera_depth_terms.py``)."""
    import dataclasses
    log = tracker.depth_log
    F = len(log)
    off, seg, s_axis = tracker._offsets
    dp = dataclasses.replace(p.depth, outlier_gate=float("inf"),
                             depth_accel_sigma_m_s2=tuple(float(v) for v in np.broadcast_to(
                                 np.asarray(p.offline_depth_accel_sigma_m_s2, float), (3,))))
    w_mom = np.zeros(3)
    if p.offline_tilt_moments and p.depth.tilt_correction:
        w_mom = moments_weights(np.array([np.full(3, np.nan) if u[2] is None else u[2][7] for u in log]),
                                p.offline_segment_tilt_sigma)
    if inputs is None:
        inputs = [u[2] for u in log]
    filt = DepthFilter(dp, tracker.pair_distance_m)
    A_m2 = tracker.marker_area_m2
    seg_of = [0 if tracker.markers.placement(name).segment == "thigh" else 1 for name in MARKERS]
    refined = []
    for i in range(F):
        inp = inputs[i]
        if inp is None or log[i][0] is None:
            refined.append(None)
            continue
        t_s, rays, area_norm, area_sig, c_mom, w_seg, resets, cos_mom = inp
        ok = np.isfinite(area_norm) & np.all(np.isfinite(rays), axis=1)
        cos_tilt = np.ones(3)
        if pair_distances_m is not None and np.all(np.isfinite(pair_distances_m[i])):
            filt.D = (float(pair_distances_m[i][0]), float(pair_distances_m[i][1]))
        if tilts is not None:
            cos_tilt = np.where(ok, tilts[i], 1.0)
        elif p.depth.tilt_correction and ok.any():
            _, Rs = geo.joints_kernel(pms[i] if np.isfinite(pms[i]).any() else np.where(ok[:, None], rays, np.nan),
                                      off, seg, s_axis, lat is not None, _ZERO3 if lat is None else lat, 2)
            for m in np.flatnonzero(ok):
                c_seg = max(abs(float(Rs[seg_of[m]][:, 2] @ rays[m])), 0.2)
                if w_mom[m] > 0 and np.isfinite(cos_mom[m]):
                    cos_tilt[m] = w_mom[m] * cos_mom[m] + (1.0 - w_mom[m]) * c_seg
                else:
                    cos_tilt[m] = c_mom[m] + w_seg[m] * c_seg
        if filt.x is not None:
            for m, steady in resets:
                if not ok[m]:
                    continue
                if steady:
                    filt.reset_marker(m, _median(filt.x[list(steady)]), p.depth_reset_sigma_m)
                else:
                    z0 = float(area_depth_m(area_norm[m], A_m2, cos_tilt[m]))
                    filt.reset_marker(m, z0 * np.sqrt(filt.area_scale), 0.1 * z0)
        refined.append(filt.update(t_s, rays, area_norm, cos_tilt, A_m2, area_sig))
    return refined

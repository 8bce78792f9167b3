"""Parameters and geometry of the hybrid EKF (paper section 5).

Two frozen structures, kept apart as in VQF: :class:`FusionParams` (tuning: noise
densities, measurement variances, gates; units in every name) and
:class:`FusionGeometry` (what the session says about the set-up: mountings, lever
arms, lengths, gravity, earth field, camera pose).

State layout (paper eq. 5), per segment ``s`` (0 = thigh / upper leg, 1 = shank / lower
leg), offset ``10 s``::

    [w_x, w_y, w_z,  b_x, b_y, b_z,  q_w, q_x, q_y, q_z]
     rate (rad/s)    gyro bias (rad/s) q_world_sensor (unit quaternion)

The quaternion in the state is the SENSOR orientation ``q_world_sensor`` (so the gyro
rates, the bias and the gradient-descent measurement live in the sensor frame, as in
the paper); the segment orientation is ``q_world_segment = q_world_sensor *
conj(q_segment_sensor)``. See ``docs/model.md``.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..constants import EARTH_FIELD_NED_UT, GRAVITY_M_S2, STANDARD_GRAVITY_M_S2
from ..rotations import quat_conj, quat_rotate, quat_to_matrix

__all__ = ["FusionParams", "FusionGeometry", "STANDARD_GRAVITY_M_S2"]

#: The paper's printed ``Q`` bias entry: the spectral density of ``W`` in eq. 3 (rad^2/s^3 . s^2).
PAPER_BIAS_W_PSD = 0.045
#: The paper's printed ``R2`` (a knee velocity variance, (m/s)^2) ...
PAPER_KNEE_VAR_VEL = 1e-4
#: ... and what paper() uses for the acceleration form: the measured residual variance of
#: measurement 2 on clean simulated walking, (m/s^2)^2 (docs/model.md, section 8).
PAPER_KNEE_VAR_ACC_M2_S4 = 0.06


def _t(v) -> tuple:
    return tuple(float(x) for x in v)


@dataclass(frozen=True)
class FusionParams:
    """Tuning of the hybrid EKF. Every field carries its unit; see ``docs/model.md``.

    Attributes
    ----------
    rate_psd_rad2_s3 : float
        Power spectral density of the white angular acceleration driving the rate
        states (``dw/dt = n_w``, a random walk), (rad/s^2)^2/Hz = rad^2/s^3. The paper
        prints 0 (which freezes the rate states); 0 is allowed but will not track.
    bias_psd_rad2_s3 : float
        PSD of the white noise ``n_b`` driving the bias (``db/dt = -b/tau + n_b``),
        rad^2/s^3. The paper's eq. 3 is ``db/dt = -T b + T W`` with ``T = I / tau`` and its
        eq. 23 uses ``L Q L^T`` with ``L = df/dW = T``, so ``n_b = T W`` and this PSD is
        ``q_W / tau^2``, ``q_W`` the paper's printed ``Q`` bias entry (0.045, the density of
        ``W``). The stationary bias standard deviation is ``sqrt(bias_psd tau / 2) =
        sqrt(q_W / (2 tau))``.
    bias_tau_s : float
        Bias time constant ``tau`` of paper eq. 3, eq. 4 (s), the same on the three axes.
    quat_psd_1_s : float
        PSD of white noise added directly to the quaternion derivative (1/s), projected
        onto the unit sphere's tangent; the paper prints 0.
    gyr_var_rad2_s2 : tuple of 2 tuples of 3 floats
        Gyro measurement variance per axis, (rad/s)^2, for (thigh, shank): paper ``R_w``.
    quat_var : tuple of 2 tuples of 4 floats
        Variance of the gradient-descent quaternion measurement per component
        (dimensionless), for (thigh, shank): paper ``R_q``.
    acc_gate_m_s2 : float
        Paper eq. 14: the quaternion part of measurement 1 is switched off when
        ``| |a| - g | >`` this (m/s^2). The paper's 0.2 is read as 0.2 m/s^2 (see model.md).
    quat_nis_gate : float
        NIS gate of measurement 1: when the NIS of ``[gyro, q_nabla]`` exceeds this value
        the quaternion part is dropped for that sample and the gyro part used alone
        (``inf``: the paper, no such gate). In ``gd_step`` mode the quaternion innovation is
        one step of length ~``mu`` whatever the error, so this is in effect a RATE gate
        (NIS ~ ``mu^2 / (P_qq + R_q)``; with the defaults it shuts above |w| ~ 2.8 rad/s);
        see docs/model.md, section 4. The innovation has 6 effective dof, not 7.
    gd_alpha : float
        ``alpha`` of eq. 11 (dimensionless, > 1): gradient step ``mu = alpha |q_dot| dt``.
    qnabla_mode : str
        How the quaternion measurement of eq. 12 is made: ``"gd_step"`` (the paper: one
        gradient-descent step, eq. 9, from the filter's prior at the sample time) or
        ``"triad"`` (the full static solution of the sample: gravity matched exactly,
        heading from the magnetometer; independent of the prior). See docs/model.md.
    gd_min_rate_rad_s : float
        Floor on ``|w|`` in ``mu`` (rad/s) so that the measurement still pulls at rest
        (``mu = alpha max(|w|, floor) dt / 2``); 0 is the paper's eq. 11 exactly.
    knee_var_m2_s4 : float
        Variance per axis of the knee-acceleration constraint (measurement 2), (m/s^2)^2.
    knee_var_fusion_m2_s4 : float or None
        ... used instead in fusion mode (camera present), (m/s^2)^2; ``None`` = the same as
        ``knee_var_m2_s4``. The knee residual is not white: lever-arm (mounting position)
        and mounting-angle errors make it a slowly varying BIAS that 100 samples a second
        of an "independent" ``R2`` average into a confident, wrong relative orientation
        (lab running: ~3 deg on the thigh's flexion axis). With the camera observing both
        segment vectors, measurement 2 can be weighted less; that fixes lab running's thigh
        but costs hip depth on lab walking (the figures: docs/model.md, section 7). The
        default, 1.0, weights it MORE than the IMU-only mode's 3: chosen on the tuning
        family (``bench/fusion_tuning.py``, docs/benchmarks.md) with the camera floor and
        the joint refinement below. See :meth:`for_mode`.
    camera_fixed_var_m2 : float or None
        When set, measurement 3 uses ``R3 = diag(this)`` per vector component (the
        paper's ``1e-8``) and ignores the camera's covariance; m^2.
    camera_cov_scale : float
        Otherwise ``R3`` is ``camera_cov_scale`` times the covariance propagated from the
        ``CameraJoints`` joint covariances, ...
    camera_depth_correlation : float
        Correlation coefficient (0..1) assumed between the DEPTH errors of any two joints
        of a frame (a tracker whose depths share a scale state has correlated depths;
        joint-difference vectors then have a smaller depth variance). 0 = independent.
    camera_depth_cov : bool
        When the camera gives ``CameraJoints.cov_depth_m2`` (the joint covariance of the
        three joints' depths), build the joints' cross-covariances from it (each depth error
        mapped along its joint's ray, ``a_i = p_i / p_i,z``); this replaces
        ``camera_depth_correlation``. False: ignore it.
    camera_var_floor_m2 : float
        ... plus this isotropic variance per vector (model error: segment length,
        marker placement, skin motion), m^2.
    camera_nis_gate : float
        A camera update whose NIS exceeds this is rejected (chi-square value;
        ``inf`` disables the gate) ...
    camera_max_rejects : int
        ... unless this many consecutive frames were rejected before it: then it is
        accepted (the filter re-anchors on the camera instead of drifting away).
    hip_nis_gate : float
        The same gate (3 dof) for the camera hips in the hip smoother (with the same
        ``camera_max_rejects`` rule).
    hip_mode : str
        Hip from the camera: ``"smoothed"`` (camera hips fused with the thigh IMU's
        acceleration, RTS smoother; :mod:`legtrack.fusion.hip`) or ``"interpolated"``
        (the per-frame camera hip interpolated linearly, as the paper) or ``"filtered"``
        (the smoother's forward pass alone: causal, the hip of ``legtrack live``).
    hip_chain_var_m2 : float or None
        The per-frame hip combines the hip marker with the knee and ankle markers carried
        back along the fused chain, each carried segment adding this variance (m^2);
        ``None`` = the hip marker alone.
    hip_reprojection : bool
        Fusion mode: the per-frame hip is the least-squares hip that reprojects the detected
        marker centroids (``CameraJoints.uv_px``) through the fused chain (orientations,
        lengths, marker offsets), with the camera's hip depth above as a weak prior
        (:mod:`legtrack.fusion.reprojection`, docs/model.md, "Hip from the reprojection").
        False: the camera's hip (or its chain combination above) as it is.
    camera_depth_from_imu : str
        Fusion mode: ``"markers"`` (default): before the filter, the IMU-only mode is run and
        each detected marker's depth is replaced by the depth the reprojection through that
        chain gives it (:func:`legtrack.fusion.reprojection.camera_with_chain_depths`): the
        camera's segment vectors then have the chain's scale, not the marker areas' (a
        common area-depth error of 2 % tilts the fused segments by ~11 deg out of the image
        plane). Costs an IMU-only run. ``"scale"``: one factor per frame instead (the
        camera's own depth differences kept). ``"off"``: the camera's depths as they are
        (needed with ``camera_tilt_sigma0_rad > 0``: the chain depths are placed with the
        written camera pose). docs/model.md, section 7a.
    camera_joint_offsets_from_chain : bool
        With chain depths: each camera joint is its marker minus the marker's offset turned
        by the IMU-only chain's segment orientation (the IMUs know the segment's lateral
        axis), instead of the camera's own removal, which takes that axis from the image
        (the optical axis: a camera yawed by ``psi`` from the side view moves a joint by
        the offset times ``sin psi`` across the image). docs/model.md, section 7a.
    camera_chain_depth_var_m2 : float
        Variance added to each chain-depth joint along its ray (and to the joint-depth
        covariance), m^2; 0 (default) keeps the camera's own covariance.
    camera_depth_tilt_from_gravity : bool
        With chain depths: before the depths are placed, each segment's mounting tilt about
        its y axis (the long axis turned towards or away from a side camera, which the
        camera sees only in depth) is taken from the accelerometer's gravity over the still
        standing start (the segment's long axis is "up" there) and the IMU-only chain turned
        by it; no still window, no turn. docs/model.md, section 7a.
    camera_depth_prepass : str or None
        With chain depths: ``"scale"`` or ``"off"`` first runs the fusion once with that
        ``camera_depth_from_imu`` (camera depth differences as measured, so the mounting
        states, and the camera-pose states when on, see the IMU-only chain's out-of-plane
        errors), then places the depths with the IMU-only chain turned by that run's final
        mounting estimate and with the camera pose it estimated; the final run uses those
        depths. Costs one more fusion run. None: the IMU-only chain and the written pose.
        docs/model.md, section 7a.
    camera_depth_prepass_gain : float
        The fraction of the first run's mounting correction applied to the IMU-only chain
        (1 = all of it; less shrinks it towards the written mounting).
    camera_chain_depth_sd_scale : float
        With ``camera_depth_prepass``: each placed joint's depth gets the variance of the
        chain's depth there from the first run's mounting and camera-pose standard
        deviations (carried along the chain), times this factor squared; 0 = not added.
    hip_centroid_sigma_px : float
        1 sigma of a marker centroid in the reprojection, pixels (> 0: the centroid
        covariance is inverted).
    hip_reprojection_chain_var_m2 : float
        3D variance added per segment carried from the hip to a marker in the reprojection
        (orientation and length errors of the fused chain), m^2.
    hip_offset_var_m2 : float
        3D variance of a marker's offset (placement, skin motion) in the reprojection, m^2.
    hip_depth_prior_sigma_m : float
        1 sigma of the camera's hip depth as the reprojection's prior, m. Default 1 m: the
        area depth of a frame with one marker in view (a leg entering or leaving the
        view) is often decimetres off, so such a frame gives the hip's ray, not its depth,
        and with two markers or more the chain's known separations alone fix the depth.
    hip_depth_gate : float
        A reprojection hip whose camera depth differs from the camera's own hip depth by more
        than this fraction of it is dropped, from the hip smoother and from the chain depths
        (:func:`legtrack.fusion.reprojection.depth_outliers`). Default 0.2: two markers
        labelled as another pair scale the depth by ~2 or ~0.5, while on the tuning family
        the frames whose labels are right stay within 0.11 of the camera's depth
        (docs/model.md, section 7c); inf = no gate.
    hip_depth_scale_sigma : float
        Fusion mode, batch: prior sd of the relative scale error of the reprojection hips'
        depths (the written segment lengths and marker offsets scale the chain's separations,
        hence the depth). The camera's own (smoothed) hip depths over the session estimate it
        against ``hip_camera_depth_scale_sigma``, and the reprojection hips are scaled about
        the camera centre by the posterior mean (:mod:`legtrack.fusion.hip_scale`,
        docs/model.md section 7e). 0 (default) = not done: on the wide tuning scenes the
        camera's area depths carry session scale errors of 1-2.4 %, as large as the written
        subject model's, and the correction costs three of the four clean ones 2-4 cm at the
        knee (with 0.02 / 0.005); on fixed side views (area depths within 0.2 %) 0.02 wins 17
        of 20 lab comparisons against 11.
    hip_camera_depth_scale_sigma : float
        Prior sd of the relative scale error of the camera's own hip depths over a session
        (the marker area's common error). Default 0.005 (fixed side views: within 0.2 % on
        the tuning family).
    hip_acc_psd_m2_s3 : float
        PSD of the error of the IMU-derived hip acceleration, (m/s^2)^2/Hz. Default 0.03:
        chosen on the tuning family's clean sessions, whose reprojection hips it follows
        more closely than 0.002 did (``bench/clean_fusion_budget.py``, docs/model.md,
        section 7b).
    hip_var_floor_m2 : float
        Isotropic variance added to each camera hip, m^2.
    joint_refine_var_m2 : float or None
        Fusion mode: the chain's joints ``joint_refine_joints`` (where orientation errors
        add up along the chain) are combined with the camera's
        (:func:`legtrack.fusion.chain.refine_joints_with_camera`), the chain weighted
        with this isotropic variance (m^2); ``None`` = no refinement (the paper).
    joint_refine_joints : tuple of int
        Which joints are refined (1 = knee, 2 = ankle).
    mount_sigma0_rad : float
        Fusion mode: the IMU mounting (``q_segment_sensor`` in ``session.toml``) is
        corrected by two extra states per segment, the small rotation of the segment's
        long axis about the segment's y and z axes as seen from the sensor (rad;
        docs/model.md, "Mounting states"); this is their prior standard deviation (rad).
        0 = off (the mounting as written, the paper). Only the camera observes them
        (measurement 3), so :meth:`for_mode` turns them off in the other modes.
    mount_psd_rad2_s : float
        PSD of the random walk of the mounting states (rad^2/s): soft tissue moves the
        sensor slowly relative to the bone; 0 = constant.
    camera_tilt_sigma0_rad : float
        Fusion mode: the camera's written orientation (``q_world_camera`` in
        ``session.toml``) is corrected by three extra states, the small rotation
        ``delta`` (world frame, rad) with ``R_world_camera = R(delta) R_world_camera_written``
        (docs/model.md, "Camera-pose states"); this is the prior standard deviation of its
        two tilt components (about north and east; the IMUs' gravity makes them observable).
        0 = off (default: the pose as written, the paper); :meth:`for_mode` turns them off
        in the other modes. 0.02 (1.1 deg, a careful calibration's error) when the written
        pose may be a degree or two off: on an exact pose the states cost accuracy (their
        estimate wanders by a few tenths of a degree, which moves the camera's hip by
        ~1 cm per 0.2 deg at 3 m; docs/model.md, "Camera-pose states").
    camera_heading_sigma0_rad : float
        ... and of its heading component (about down). The heading is observable only
        through the IMUs' magnetometer heading: a magnetic disturbance biases it, so keep
        this small unless the field is trusted; 0 = the heading as written.
    camera_pose_psd_rad2_s : float
        PSD of the random walk of the camera-pose states (rad^2/s); 0 = constant.
    camera_pose_from_image : str
        Fusion mode, the batch estimate of the written camera orientation's error from the
        markers' reprojection through the IMU-only chain (:mod:`legtrack.fusion.camera_pose`,
        docs/model.md, "The batch estimate"): ``"off"`` (default: not estimated, the pose used
        as written), ``"report"`` (estimated and reported in ``diagnostics["camera_pose"]``
        and ``run.json``, the pose used as written: a diagnostic, not a calibration),
        ``"target"`` (applied before the chain depths and the hip, the camera turned about the
        standing hip, which stays where the written pose puts it: the error a calibration
        against a target where the subject stands leaves), ``"camera"`` (applied, turned about
        the camera's centre: the written position kept). Off by default (it
        would double fusion mode's time and report an error it cannot separate from the
        chain's): the estimate is precise (its block sd 0.1-0.8 deg) but carries the
        IMU-only chain's world-fixed orientation error and the marker offsets' error one for
        one, 0.1-14 deg on the tuning family's lab sessions.
    camera_pose_from_image_axes : tuple of int
        With ``"target"`` or ``"camera"``: which components of the estimate (camera axes:
        0 pitch about the horizontal image axis, 1 heading about the vertical one, 2 roll
        about the optical axis) are applied.
    camera_pose_from_image_max_rad : float
        ... and a component larger than this (rad) is not applied: a calibration is not that
        far off, the chain is (default 0.035, 2 deg).
    init_rate_var_rad2_s2, init_bias_var_rad2_s2, init_quat_var : float
        Initial covariance (paper eq. 21: ``P0 = R_{0,1}``; the bias is not in ``R1``).
    imu_gap_s : float
        Faults (docs/model.md, "Faults and filter health"): a segment whose last usable
        sample is older than this (s) is being bridged by prediction alone (flagged); the
        knee constraint is not used next to such a gap.
    imu_gap_reset_s : float
        At a segment's first sample after a gap longer than this (s) the segment is
        re-initialised from that sample (accelerometer and magnetometer, as a health
        recovery) instead of trusting a prediction over the whole gap.
    mag_norm_tol : float
        A magnetometer sample whose norm differs from ``|magnetic_field_uT|`` by more than
        this fraction is rejected (a local field); ``inf`` disables the check.
    mag_dip_tol_deg : float
        ... and one whose angle to the measured gravity differs from the world's
        (``90 deg + dip``) by more than this (deg), checked only on samples with
        ``| |a| - g | <= mag_dip_acc_tol_m_s2`` and ``|w| <= mag_dip_gyr_tol_rad_s``
        (quasi-static: the accelerometer shows gravity; in motion an accelerometer of norm
        ``g`` still tilts by up to 60 deg on simulated walking).
    imu_orientation : str
        What measurement 1's quaternion is: ``"gd"`` (``qnabla_mode``: the paper's
        gradient-descent step, or the static TRIAD solution of the raw sample) or ``"split"``
        (the IMU's own split-filter orientation, :mod:`legtrack.imu.split`: inclination from
        the acceleration low-passed in an almost inertial frame, heading from the
        magnetometer with disturbance rejection, rest and motion gyro bias; computed causally
        per IMU from the screened samples, never gated by eq. 14, with variance
        ``split_quat_var`` per component; the gyro enters with the split filter's bias removed).
        See :func:`legtrack.fusion.screening.measurement1_inputs`.
    imu_orientation_fusion : str or None
        ... used instead in fusion mode; ``None`` = ``imu_orientation``. Default ``"gd"``: with
        the camera the gradient-descent step's weak pull lets the camera and the mounting states
        correct the orientation, and the split filter's confident heading (a floor disturbance
        bends it) did not help there (docs/orientation.md).
    split_quat_var : float
        Variance of each component of the split filter's quaternion in measurement 1
        (imu mode). Default 1e-4.
    split_quat_var_fusion : float or None
        ... used instead in fusion mode (the camera corrects the orientation too), ``None`` =
        ``split_quat_var``. Default 1e-2. (On 12 simulated tuning sessions, seeds 100-111:
        imu mode knee / ankle mean 1.34 / 3.01 cm with 1e-4, 1.53 / 2.99 with 1e-2; fusion
        mode 0.491 / 0.515 with 1e-4, 0.479 / 0.486 with 1e-2; the gradient-descent step:
        imu 3.53 / 6.89, fusion 0.480 / 0.491. docs/orientation.md.)
    mag_dip_acc_tol_m_s2, mag_dip_gyr_tol_rad_s : float
    camera_lost_s : float
        Output rows farther than this (s) from the last accepted camera frame are flagged
        ``camera_lost`` (fusion mode). A camera frame with a segment vector after at least
        this long without one is the camera's return (below).
    camera_lost_orientation : str
        Fusion mode, while the camera is lost (from ``camera_lost_s`` after its last frame with a
        segment vector to the next one): ``"split"`` (default): measurement 1's gradient-descent
        step pulls towards each IMU's split-filter orientation (:mod:`legtrack.imu.split`)
        carried with its offset to the fused orientation over the last
        ``camera_lost_window_s`` with the camera (:mod:`legtrack.fusion.lost_camera`);
        ``"gd"``: the raw samples as with the camera (the paper). docs/model.md, "Without the
        camera".
    camera_lost_window_s : float
        The window before the loss over which that offset is averaged (s). Default 2.0
        (two to four strides).
    camera_lost_offset_tau_s : float
        The carried offset decays with this time constant (s) through the loss; ``inf``
        (default): held.
    camera_lost_return_offset : bool
        Offline, a loss the camera comes back from gets a second pass: the offset is
        measured again from the first pass over ``camera_lost_window_s`` ending
        ``camera_lost_return_delay_s + camera_lost_window_s`` after the return (the camera
        there all along), and the carried offset moves linearly from the one before the
        loss to that one through the loss, so the orientation meets the returning camera
        where the camera then holds it (docs/model.md, "The camera's return"). The fusion
        runs twice when the camera is lost somewhere. Default True.
    camera_lost_return_delay_s : float
        See ``camera_lost_return_offset`` (s, finite, >= 0). Default 2.0 (the heading is still settling
        in the first seconds after a return).
    camera_lost_every : int
        Only every this-many-th IMU sample of the loss gets the carried orientation as
        measurement 1's quaternion, the others the gyro part alone (the pull weighted
        ``1 / this``). Default 4 (chosen on the tuning seeds 11-14 from 1, 4 and 10:
        docs/model.md, "Without the camera").
    camera_return_rotation_rate_rad_s : float
        At the camera's return after a loss of ``T`` seconds each segment's orientation
        covariance is widened by an isotropic rotation of variance ``(this * T)^2`` (rad^2
        per axis; :mod:`legtrack.fusion.reacquire`): without the camera the orientation
        drifts by degrees while the filter's standard deviation stays below one, and an
        overconfident orientation hands part of the returning camera's innovation to the
        mounting states. Default 0.00175 rad/s (0.1 deg/s: the drift left with
        ``camera_lost_orientation = "split"``; chosen on simulated lab walking and running in
        place, seeds 11-14 of ``bench/gait_hip.py``'s design, from 0, 0.1, 0.3 and 0.6 deg/s;
        with ``"gd"`` the orientation drifts more and 0.0105, 0.6 deg/s, was the choice;
        docs/model.md, "The camera's return");
        0 = off (the paper).
    camera_return_max_rad : float
        The widening's standard deviation is at most this (rad): without the camera the tilt
        is held by gravity and the heading by the magnetometer, so the drift levels off
        rather than growing with the loss's length, and a quaternion variance near 1 would
        make the returning frame's linearised update and its gate meaningless. Default
        0.1745 (10 deg: a loss of 100 s at the default rate).
    health_chol_every : int
        Filter health: a Cholesky test of ``P`` (plus ``1e-9 I``) every this many events
        (the cheap checks, finite state, unit quaternions and a non-negative diagonal, run
        after every event); 0 disables it.
    health_nis_window : int
        Length of the sliding window (samples) of each segment's measurement-1 NIS ...
    health_nis_max : float
        ... whose mean NIS per degree of freedom above this counts as a filter failure
        (the segment is re-initialised); ``inf`` disables it.
    """

    rate_psd_rad2_s3: float = 10.0
    bias_psd_rad2_s3: float = 1e-7
    bias_tau_s: float = 1000.0
    quat_psd_1_s: float = 1e-6
    gyr_var_rad2_s2: tuple = ((3e-5, 3e-5, 3e-5), (3e-5, 3e-5, 3e-5))
    quat_var: tuple = ((1e-3, 1e-3, 1e-3, 1e-3), (1e-3, 1e-3, 1e-3, 1e-3))
    acc_gate_m_s2: float = 0.2
    quat_nis_gate: float = 20.0
    gd_alpha: float = 10.0
    qnabla_mode: str = "gd_step"
    gd_min_rate_rad_s: float = 0.05
    knee_var_m2_s4: float = 3.0
    knee_var_fusion_m2_s4: float | None = 1.0
    camera_fixed_var_m2: float | None = None
    camera_cov_scale: float = 1.0
    camera_depth_correlation: float = 0.0
    camera_depth_cov: bool = True
    camera_var_floor_m2: float = 3e-4
    camera_nis_gate: float = 50.0
    camera_max_rejects: int = 5
    hip_nis_gate: float = 30.0
    hip_mode: str = "smoothed"
    hip_chain_var_m2: float | None = 1e-4
    hip_reprojection: bool = True
    camera_depth_from_imu: str = "markers"
    camera_joint_offsets_from_chain: bool = True
    camera_chain_depth_var_m2: float = 0.0
    camera_depth_tilt_from_gravity: bool = True
    camera_depth_prepass: str | None = None
    camera_depth_prepass_gain: float = 1.0
    camera_chain_depth_sd_scale: float = 0.0
    hip_centroid_sigma_px: float = 0.3
    hip_reprojection_chain_var_m2: float = 1e-6
    hip_offset_var_m2: float = 2.5e-5
    hip_depth_prior_sigma_m: float = 1.0
    hip_depth_gate: float = 0.2
    hip_depth_scale_sigma: float = 0.0
    hip_camera_depth_scale_sigma: float = 0.005
    hip_acc_psd_m2_s3: float = 0.03
    hip_var_floor_m2: float = 1e-6
    joint_refine_var_m2: float | None = 3e-6
    joint_refine_joints: tuple = (1, 2)
    mount_sigma0_rad: float = 0.087
    mount_psd_rad2_s: float = 1e-6
    camera_tilt_sigma0_rad: float = 0.0
    camera_heading_sigma0_rad: float = 0.02
    camera_pose_psd_rad2_s: float = 0.0
    camera_pose_from_image: str = "off"
    camera_pose_from_image_axes: tuple = (0, 1, 2)
    camera_pose_from_image_max_rad: float = 0.035
    init_rate_var_rad2_s2: float = 1e-2
    init_bias_var_rad2_s2: float = 4e-4
    init_quat_var: float = 1e-2
    imu_gap_s: float = 0.1
    imu_gap_reset_s: float = 1.0
    mag_norm_tol: float = 0.2
    mag_dip_tol_deg: float = 15.0
    mag_dip_acc_tol_m_s2: float = 0.2
    mag_dip_gyr_tol_rad_s: float = 0.3
    imu_orientation: str = "split"
    imu_orientation_fusion: str | None = "gd"
    split_quat_var: float = 1e-4
    split_quat_var_fusion: float | None = 1e-2
    camera_lost_s: float = 0.5
    camera_lost_orientation: str = "split"
    camera_lost_window_s: float = 2.0
    camera_lost_offset_tau_s: float = float("inf")
    camera_lost_return_offset: bool = True
    camera_lost_return_delay_s: float = 2.0
    camera_lost_every: int = 4
    camera_return_rotation_rate_rad_s: float = 0.00175
    camera_return_max_rad: float = 0.1745
    health_chol_every: int = 100
    health_nis_window: int = 100
    health_nis_max: float = 100.0

    def __post_init__(self):
        object.__setattr__(self, "gyr_var_rad2_s2", tuple(_t(v) for v in self.gyr_var_rad2_s2))
        object.__setattr__(self, "quat_var", tuple(_t(v) for v in self.quat_var))
        if len(self.gyr_var_rad2_s2) != 2 or any(len(v) != 3 for v in self.gyr_var_rad2_s2):
            raise ValueError("gyr_var_rad2_s2 must be 2 x 3 (thigh, shank) x (x, y, z)")
        if len(self.quat_var) != 2 or any(len(v) != 4 for v in self.quat_var):
            raise ValueError("quat_var must be 2 x 4 (thigh, shank) x (w, x, y, z)")
        for name in ("bias_tau_s", "acc_gate_m_s2", "gd_alpha", "knee_var_m2_s4", "camera_cov_scale", "hip_depth_gate",
                     "hip_centroid_sigma_px"):
            if not getattr(self, name) > 0:
                raise ValueError(f"FusionParams.{name} must be > 0, got {getattr(self, name)}")
        for name in ("rate_psd_rad2_s3", "bias_psd_rad2_s3", "quat_psd_1_s", "camera_var_floor_m2", "gd_min_rate_rad_s",
                     "mount_sigma0_rad", "mount_psd_rad2_s", "camera_tilt_sigma0_rad",
                     "camera_heading_sigma0_rad", "camera_pose_psd_rad2_s",
                     "hip_reprojection_chain_var_m2", "hip_offset_var_m2", "hip_depth_prior_sigma_m",
                     "camera_chain_depth_var_m2", "camera_return_rotation_rate_rad_s", "camera_return_max_rad",
                     "camera_chain_depth_sd_scale",
                     "camera_depth_prepass_gain", "camera_pose_from_image_max_rad", "hip_depth_scale_sigma",
                     "hip_camera_depth_scale_sigma"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"FusionParams.{name} must be >= 0, got {getattr(self, name)}")
        if not isinstance(self.camera_lost_return_offset, (bool, np.bool_)):
            raise ValueError(f"FusionParams.camera_lost_return_offset must be true or false, "
                             f"got {self.camera_lost_return_offset!r}")
        if not (isinstance(self.camera_lost_return_delay_s, (int, float, np.integer, np.floating))
                and not isinstance(self.camera_lost_return_delay_s, bool)
                and np.isfinite(self.camera_lost_return_delay_s) and self.camera_lost_return_delay_s >= 0):
            raise ValueError(f"FusionParams.camera_lost_return_delay_s must be a finite number >= 0 (s), "
                             f"got {self.camera_lost_return_delay_s!r}")
        if self.imu_orientation not in ("gd", "split"):
            raise ValueError(f"FusionParams.imu_orientation must be 'gd' or 'split', got {self.imu_orientation!r}")
        if self.imu_orientation_fusion not in (None, "gd", "split"):
            raise ValueError(f"FusionParams.imu_orientation_fusion must be 'gd', 'split' or None, "
                             f"got {self.imu_orientation_fusion!r}")
        if not self.split_quat_var > 0:
            raise ValueError(f"FusionParams.split_quat_var must be > 0, got {self.split_quat_var}")
        if self.split_quat_var_fusion is not None and not self.split_quat_var_fusion > 0:
            raise ValueError(f"FusionParams.split_quat_var_fusion must be > 0 or None, got {self.split_quat_var_fusion}")
        if self.camera_lost_orientation not in ("split", "gd"):
            raise ValueError(f"FusionParams.camera_lost_orientation must be 'split' or 'gd', "
                             f"got {self.camera_lost_orientation!r}")
        if self.camera_depth_from_imu not in ("markers", "scale", "off"):
            raise ValueError(f"FusionParams.camera_depth_from_imu must be 'markers', 'scale' or 'off', "
                             f"got {self.camera_depth_from_imu!r}")
        if self.camera_depth_prepass not in (None, "scale", "off"):
            raise ValueError(f"FusionParams.camera_depth_prepass must be 'scale', 'off' or None, "
                             f"got {self.camera_depth_prepass!r}")
        if self.camera_pose_from_image not in ("off", "report", "target", "camera"):
            raise ValueError(f"FusionParams.camera_pose_from_image must be 'off', 'report', 'target' or 'camera', "
                             f"got {self.camera_pose_from_image!r}")
        object.__setattr__(self, "camera_pose_from_image_axes", tuple(int(a) for a in self.camera_pose_from_image_axes))
        if any(a not in (0, 1, 2) for a in self.camera_pose_from_image_axes):
            raise ValueError(f"FusionParams.camera_pose_from_image_axes must be a subset of (0, 1, 2), "
                             f"got {self.camera_pose_from_image_axes}")
        if self.hip_mode not in ("smoothed", "interpolated", "filtered"):
            raise ValueError(f"FusionParams.hip_mode must be 'smoothed', 'interpolated' or 'filtered', "
                             f"got {self.hip_mode!r}")
        if self.qnabla_mode not in ("gd_step", "triad"):
            raise ValueError(f"FusionParams.qnabla_mode must be 'gd_step' or 'triad', got {self.qnabla_mode!r}")
        for name in ("imu_gap_s", "imu_gap_reset_s", "mag_norm_tol", "mag_dip_tol_deg", "mag_dip_acc_tol_m_s2", "mag_dip_gyr_tol_rad_s",
                     "camera_lost_s", "camera_lost_window_s", "camera_lost_offset_tau_s",
                     "health_nis_max"):
            if not getattr(self, name) > 0:
                raise ValueError(f"FusionParams.{name} must be > 0, got {getattr(self, name)}")
        if isinstance(self.camera_lost_every, bool) or not isinstance(self.camera_lost_every, (int, np.integer)) \
                or self.camera_lost_every < 1:
            raise ValueError(f"FusionParams.camera_lost_every must be an integer >= 1, got {self.camera_lost_every!r}")
        if self.health_chol_every < 0 or self.health_nis_window < 1:
            raise ValueError("FusionParams.health_chol_every must be >= 0 and health_nis_window >= 1")
        if not 0.0 <= self.camera_depth_correlation < 1.0:
            raise ValueError(f"FusionParams.camera_depth_correlation must be in [0, 1), "
                             f"got {self.camera_depth_correlation}")
        object.__setattr__(self, "joint_refine_joints", tuple(int(j) for j in self.joint_refine_joints))
        if any(j not in (1, 2) for j in self.joint_refine_joints):
            raise ValueError(f"FusionParams.joint_refine_joints must be a subset of (1, 2), got {self.joint_refine_joints}")
        if self.knee_var_fusion_m2_s4 is not None and not self.knee_var_fusion_m2_s4 > 0:
            raise ValueError(f"FusionParams.knee_var_fusion_m2_s4 must be > 0 or None, got {self.knee_var_fusion_m2_s4}")
        if min(min(v) for v in self.gyr_var_rad2_s2 + self.quat_var) <= 0:
            raise ValueError("measurement-1 variances must be > 0")

    @classmethod
    def default(cls) -> "FusionParams":
        """The tuned preset (tuned on simulated clean and lab sessions; see docs/model.md)."""
        return cls()

    @classmethod
    def paper(cls) -> "FusionParams":
        """The paper's Q and R as printed (eq. 28, eq. 29, eq. 30, eq. 31).

        ``Q = diag[0 (rates), 0.045 (bias), 0 (quaternion)]`` per segment, ``R1`` the 14
        printed values (thigh: w 3, q 4; shank: w 3, q 4), ``R3 = 1e-8`` per component, the
        gate at 0.2 (read as m/s^2). Not printed by the paper, chosen here: ``tau = 200 s``,
        ``alpha = 10``, the initial bias variance. With zero rate noise the rate states
        freeze (see docs/model.md): this preset is for comparison.

        Two printed numbers cannot be used as printed (docs/model.md, section 8):

        * the bias ``Q`` entry 0.045 is the density of the paper's ``W`` (eq. 3,
          ``db/dt = -T b + T W``, ``L = T`` in eq. 23), so the noise driving ``db/dt`` has
          density ``0.045 / tau^2`` (``bias_psd_rad2_s3``); used directly it would give a
          stationary bias spread of ``sqrt(0.045 tau / 2) = 2.1 rad/s`` instead of
          ``sqrt(0.045 / (2 tau)) = 0.011 rad/s``;
        * ``R2 = 1e-4`` is a knee VELOCITY variance (the paper's eq. 15); our measurement 2
          is the knee ACCELERATION, whose residual variance on clean simulated walking is
          0.02-0.07 (m/s^2)^2 per axis (0.055 mean), so ``knee_var_m2_s4 = 0.06``.
          1e-4 as is would be ~600x too tight.

        The paper has no innovation (rate) gate on measurement 1: ``quat_nis_gate = inf``
        (the default 20 would, with the frozen rates, drop the quaternion part of 99 % of the
        samples).
        Its frozen rates make measurement 1 inconsistent by construction (NIS per dof in
        the hundreds), so the NIS-window health check is off (``health_nis_max = inf``);
        the other health checks stay.
        """
        r1 = 1e-3 * np.array([0.134, 0.167, 0.035, 0.005, 0.007, 0.002, 0.019,
                              0.185, 0.029, 0.057, 0.014, 0.004, 0.014, 0.004])
        tau_s, q_w = 200.0, PAPER_BIAS_W_PSD
        return cls(imu_orientation="gd", imu_orientation_fusion=None, rate_psd_rad2_s3=0.0, bias_psd_rad2_s3=q_w / tau_s ** 2, bias_tau_s=tau_s, quat_psd_1_s=0.0,
                   gyr_var_rad2_s2=(r1[0:3], r1[7:10]), quat_var=(r1[3:7], r1[10:14]),
                   acc_gate_m_s2=0.2, gd_alpha=10.0, gd_min_rate_rad_s=0.0, knee_var_m2_s4=PAPER_KNEE_VAR_ACC_M2_S4,
                   camera_fixed_var_m2=1e-8, camera_nis_gate=float("inf"), hip_nis_gate=float("inf"),
                   quat_nis_gate=float("inf"),
                   knee_var_fusion_m2_s4=None, hip_mode="interpolated", hip_reprojection=False,
                   camera_depth_from_imu="off", joint_refine_var_m2=None,
                   mount_sigma0_rad=0.0, mount_psd_rad2_s=0.0, camera_tilt_sigma0_rad=0.0,
                   camera_heading_sigma0_rad=0.0, camera_pose_psd_rad2_s=0.0, camera_pose_from_image="off",
                   camera_return_rotation_rate_rad_s=0.0, camera_lost_orientation="gd", init_rate_var_rad2_s2=float(r1[0]), init_bias_var_rad2_s2=1e-4,
                   init_quat_var=float(r1[3]), health_nis_max=float("inf"))

    def for_mode(self, mode: str) -> "FusionParams":
        """The parameters the filter runs with in ``mode`` (``"fusion"``: ``knee_var_m2_s4``
        replaced by ``knee_var_fusion_m2_s4``, ``split_quat_var`` by ``split_quat_var_fusion`` and
        ``imu_orientation`` by ``imu_orientation_fusion`` when those are set; other modes: the mounting
        and the camera-pose states off, ``mount_sigma0_rad = camera_tilt_sigma0_rad = 0``,
        since nothing but the camera observes them).
        :func:`legtrack.fusion.run_fusion` applies this; a streaming
        :class:`~legtrack.fusion.HybridEKF` fed camera vectors should be given
        ``params.for_mode("fusion")``."""
        if mode == "fusion":
            p = self
            if self.knee_var_fusion_m2_s4 is not None:
                p = replace(p, knee_var_m2_s4=self.knee_var_fusion_m2_s4)
            if self.split_quat_var_fusion is not None:
                p = replace(p, split_quat_var=self.split_quat_var_fusion)
            if self.imu_orientation_fusion is not None:
                p = replace(p, imu_orientation=self.imu_orientation_fusion)
            return p
        if self.mount_sigma0_rad > 0 or self.camera_tilt_sigma0_rad > 0:
            return replace(self, mount_sigma0_rad=0.0, camera_tilt_sigma0_rad=0.0)
        return self

    def with_(self, **kw) -> "FusionParams":
        """A copy with some fields replaced."""
        return replace(self, **kw)


@dataclass(frozen=True)
class FusionGeometry:
    """The set-up as the session describes it (all SI; frames in the names).

    Attributes
    ----------
    q_segment_sensor : ndarray (2, 4)
        Mounting of the (thigh, shank) IMU: maps sensor-frame vectors to the segment frame.
    p_sensor_knee_m : ndarray (2, 3)
        Knee joint centre in each sensor's frame (the paper's lever arm ``r``), m.
    length_m : ndarray (2,)
        Thigh (hip -> knee) and shank (knee -> ankle) lengths, m.
    gravity_m_s2 : float
    field_world_uT : ndarray (3,)
        Earth magnetic field in the world (NED) frame (only its direction is used).
    q_world_camera : ndarray (4,) or None
    p_world_camera_m : ndarray (3,) or None
    """

    q_segment_sensor: np.ndarray = field(default_factory=lambda: np.tile([1.0, 0.0, 0.0, 0.0], (2, 1)))
    p_sensor_knee_m: np.ndarray = field(default_factory=lambda: np.array([[-0.20, 0.0, 0.06], [0.21, 0.0, 0.06]]))
    length_m: np.ndarray = field(default_factory=lambda: np.array([0.42, 0.43]))
    gravity_m_s2: float = GRAVITY_M_S2
    field_world_uT: np.ndarray = field(default_factory=EARTH_FIELD_NED_UT.copy)
    q_world_camera: np.ndarray | None = None
    p_world_camera_m: np.ndarray | None = None

    def __post_init__(self):
        for name, shape in (("q_segment_sensor", (2, 4)), ("p_sensor_knee_m", (2, 3)), ("length_m", (2,)),
                            ("field_world_uT", (3,))):
            a = np.array(getattr(self, name), dtype=float)
            if a.shape != shape:
                raise ValueError(f"FusionGeometry.{name} must have shape {shape}, got {a.shape}")
            object.__setattr__(self, name, a)
        q = self.q_segment_sensor / np.linalg.norm(self.q_segment_sensor, axis=1, keepdims=True)
        object.__setattr__(self, "q_segment_sensor", q)
        for name, n in (("q_world_camera", 4), ("p_world_camera_m", 3)):
            v = getattr(self, name)
            if v is not None:
                v = np.array(v, dtype=float).reshape(n)
                if n == 4:
                    v = v / np.linalg.norm(v)
                object.__setattr__(self, name, v)

    @classmethod
    def from_session(cls, session) -> "FusionGeometry":
        """Geometry of a :class:`legtrack.io.Session` (its ``session.toml``)."""
        cfg = session.config
        imus = [cfg.imus["thigh"], cfg.imus["shank"]]
        cam = cfg.camera
        return cls(q_segment_sensor=np.array([i.q_segment_sensor for i in imus], float),
                   p_sensor_knee_m=np.array([i.p_sensor_knee_m for i in imus], float),
                   length_m=np.array([cfg.subject.thigh_length_m, cfg.subject.shank_length_m], float),
                   gravity_m_s2=float(cfg.world.gravity_m_s2),
                   field_world_uT=np.asarray(cfg.world.magnetic_field_uT, float),
                   q_world_camera=None if cam is None else np.asarray(cam.q_world_camera, float),
                   p_world_camera_m=None if cam is None else np.asarray(cam.p_world_camera_m, float))

    def segment_axis_sensor_m(self) -> np.ndarray:
        """``(2, 3)``: the vector proximal -> distal joint, ``[-L, 0, 0]`` in the segment frame,
        expressed in each SENSOR frame (``R_sensor_segment [-L, 0, 0]``), m."""
        v = np.zeros((2, 3))
        v[:, 0] = -self.length_m
        return quat_rotate(quat_conj(self.q_segment_sensor), v)

    def segment_frame_sensor_m(self) -> np.ndarray:
        """``(2, 3, 3)``: ``A_s = -L_s R_sensor_segment``, the map from a unit direction in the
        written segment frame to the proximal -> distal vector in the sensor frame, m
        (``A_s [1, 0, 0] = segment_axis_sensor_m()[s]``; the mounting states turn the unit
        direction, docs/model.md, "Mounting states")."""
        return -self.length_m[:, None, None] * quat_to_matrix(quat_conj(self.q_segment_sensor))

"""Simulator parameters: one frozen dataclass, two presets (``clean``, ``lab``).

Every error magnitude is a field with its unit in the name; ``docs/simulator.md`` gives
the source of each default. ``simulate_session(..., **overrides)`` replaces fields by name.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from ..errors import UsageError

SCENARIOS = ("walk", "run", "static")
REALISMS = ("clean", "lab")


@dataclass(frozen=True)
class SimParams:
    """Everything the simulator needs besides scenario, seed and duration.

    Subject and motion
    ------------------
    thigh_length_m, shank_length_m : true segment lengths (hip->knee, knee->ankle).
    side : instrumented leg, ``"right"`` or ``"left"`` (a left leg is the mirror image).
    heading_deg : direction the subject faces, from north towards east (deg).
    hip_height_m : standing hip joint centre height above the floor (world z = 0 is the floor).
    static_s : standing still before the motion starts (s).
    ramp_s : the motion's amplitude ramps from standing to full over this time (s).
    walk_speed_scale : cadence multiplier of the real stride (1 = 1.2 s stride as recorded).
    walk_surge : keep the within-stride fore-aft pelvis surge (treadmill) instead of none.
    overground_speed_m_s : 0 walks in place (treadmill kinematics: the stance foot slides back
        with the belt); > 0 walks overground along the heading at this mean speed (m/s,
        typically 0.8-1.6): the pelvis advances and the cadence is scaled so that the stride
        length stays the recorded one and the stance foot stays (nearly) planted
        (``walk_speed_scale`` is then replaced by ``overground_speed_m_s / natural speed``,
        docs/simulator.md, "Overground walking"). Walking only.
    run_step_rate_hz : steps per second running in place (2 steps per stride).
    run_hip_flexion_deg, run_knee_flexion_deg : peak flexion while running in place.
    run_bounce_m : vertical pelvis oscillation amplitude (half peak-to-peak) while running.
    sway_m : standing postural sway amplitude of the hip (m), slow.
    stride_time_cv, stride_amp_cv : stride-to-stride variability: relative std of the cadence
        and of the motion amplitude (slow smooth modulations).
    pelvis_3d : the pelvis also lists (obliquity) and rotates (walking: the recorded
        ``pelvis_list`` and ``pelvis_rotation``, scaled by ``pelvis_list_scale`` and
        ``pelvis_rotation_scale``; running: ``run_pelvis_list_deg``, ``run_pelvis_rotation_deg``),
        and the hip joint centre moves with the whole pelvis rotation (tilt included) about
        the pelvis origin. Off: the pelvis only tilts and the hip follows the pelvis
        translation (the sagittal pelvis).
    hip_adduction_scale, hip_rotation_scale : walking: the recorded hip ab/adduction and
        rotation about their stride mean are scaled by these (1 = as recorded).
    run_hip_adduction_deg, run_hip_rotation_deg, run_pelvis_tilt_deg : running amplitudes of
        hip ab/adduction and rotation (once a stride) and pelvis tilt (twice a stride).
    run_pelvis_list_deg, run_pelvis_rotation_deg : running pelvis obliquity and rotation
        amplitudes (once a stride; with ``pelvis_3d``).
    gyr_scale_error, acc_scale_error : per-axis relative scale-factor error (1-sigma).
    truth_rate_hz : rate of the high-rate ground truth in ``truth.npz``.

    IMU (MTx class, per sensor, 1-sigma unless stated)
    --------------------------------------------------
    imu_rate_hz, imu_offset_max_s (first-sample offset, uniform), imu_jitter_s (uniform +-).
    gyr_noise_rad_s_sqrt_hz : white-noise density; sample sigma = density * sqrt(rate / 2).
    gyr_bias_rad_s : constant bias (per axis). gyr_bias_rw_rad_s_sqrt_s : bias random walk.
    acc_noise_m_s2_sqrt_hz, acc_bias_m_s2 : accelerometer noise density and constant bias.
    mag_noise_uT : magnetometer white noise per sample.
    mag_disturbance_uT : magnetic disturbance (steel floor) magnitude at the standing shank sensor.
    mag_local_uT : a strong local source (a steel object or a force plate, a permanent
        dipole; 0 = none): its field at the standing shank sensor when it arrives after the
        start (``mag_local_window_s``), else its field 0.25 m above it, capped so that the
        standing start's field turns by at most 1 deg (uT).
    mag_local_position_m : where it is, in the heading frame (x forward, y right, z down)
        from the standing shank sensor's floor point (m).
    mag_local_direction : (3,) direction of its moment, world (NED).
    mag_local_window_s : (start, end) session times over which it is there (brought in and
        taken away with 1 s smooth ramps).
    misalignment_deg : unreported mounting rotation (per axis) of each IMU.
    mounting : ``"nominal"`` (the true mounting is the written one, identity, times the
        ``misalignment_deg`` rotation) or ``"random"`` (each IMU's true mounting drawn
        uniformly over all rotations; ``session.toml`` still says the identity; the written
        lever arm ``p_sensor_knee_m`` is in the true sensor frame, as a lab measures it).
    mount_position_error_m : error of the written lever arm ``p_sensor_knee_m`` (per axis).
    sta_thigh_deg, sta_shank_deg : soft-tissue artefact rotation amplitude of the sensor.
    sta_position_m : soft-tissue artefact displacement amplitude of the sensor.
    impact_shank_m_s2, impact_thigh_m_s2 : peak acceleration of the soft-tissue shock after
        each foot strike (a damped oscillation of the sensor on the skin, axial); 0 = off.
    impact_freq_shank_hz, impact_freq_thigh_hz, impact_decay_s : its frequency and decay.
    acc_range_m_s2, gyr_range_rad_s : saturation (+-), written to ``session.toml``.
    mag_range_uT : magnetometer saturation (+-), not written (the spec has no key).
    adc_bits : each channel is quantised to ``2 * range / 2**adc_bits`` (0 = no quantisation).

    Camera and markers
    ------------------
    camera_distance_m : camera optical centre to the hip joint centre, lateral (m).
    camera_height_m : camera height above the floor (m).
    camera_tilt_deg, camera_roll_deg : known (written) camera attitude: pitch about the camera
        x axis (positive: the optical axis turns up) and roll about the optical axis (deg).
    camera_yaw_deg : the camera stands this far round the subject from the side view, about
        the vertical, positive towards the subject's front (deg); it still looks at the aim point.
    camera_pose_error_rotvec_deg : (3,) the written camera pose's calibration error, a rotation
        (camera frame, deg) of the whole camera about the standing leg's centre (the
        calibration target), so the target reprojects where it is seen.
    camera_range_error_m : the written camera position also moves this far along the line of
        sight to the standing leg's centre (m; positive: nearer).
    video_codec : ``"mp4v"`` (``video.mp4``), ``"MJPG"`` (``video.avi``) or ``"FFV1"`` (lossless,
        ``video.mkv``).
    frame_drop_rate : probability that a frame is never delivered (missing from the video and
        from ``frames.csv``, whose times then jump by 2/fps); none during the standing start.
    camera_time_offset_s : unreported camera-IMU synchronisation error: each frame's true
        mid-exposure time minus its ``frames.csv`` time (s).
    camera_clock_offset_s, camera_clock_drift_ppm : the camera's own clock: ``frames.csv``
        and ``t0_s`` are written on it, ``t_camera = offset + t_session * (1 + 1e-6 * drift)``
        (spec, section Clocks); ``[camera] clock`` is then ``"unknown"`` (``"session"`` when
        both are 0), or ``"own"`` with the true values when ``clock_declared``.
    clock_declared : write ``clock = "own"`` with the true offsets and drifts.
    fps, width_px, height_px, fx_px, fy_px, cx_px, cy_px, distortion : intrinsics (OpenCV).
    exposure_s : exposure (motion blur); blur_subframes : sub-frames averaged per frame.
    pixel_noise_dn : Gaussian pixel noise (8-bit digital numbers).
    lighting_drift : relative amplitude of the slow global illumination change.
    vignetting : relative brightness loss at the image corners.
    marker_side_m : square marker edge.
    marker_offset_hip_m, marker_offset_knee_m, marker_offset_ankle_m : nominal marker
        offsets from their joint (segment frame of a right leg; mirrored for a left leg).
    knee_marker_segment : the segment the knee marker rides on, ``"thigh"`` or ``"shank"``.
    marker_placement_error_m : true offset minus written offset (per axis, 1-sigma).
    skin_hip_m, skin_knee_m, skin_ankle_m : marker skin-motion amplitude (m).
    dropouts : marker dropout bursts on/off; dropout_rate_hz : bursts per marker per second;
        dropout_mean_frames : mean burst length (frames).
    arm_occluder : draw the swinging hand (occludes the hip marker at times).
    distractor : a green object in the background.
    background : ``"plain"`` (default: a wall with panels, a tiled floor, one poster) or
        ``"textured"`` (bricks, posters, shelves, wooden floor, fine texture; a new scene
        per seed; see :func:`~legtrack.simulate.render.make_textured_background`).
    marker_loss_s : ``((start_s, end_s), ...)`` intervals over which every marker is hidden
        (covered: not drawn in the video, ``not_visible_reason`` = marker_loss in the truth).
    camera_look_ahead_m : the camera's aim point is this far ahead of the standing hip along
        the heading (overground walking: the middle of the walk); the camera stays lateral.
    length_error_m : maximum error of the written segment lengths (uniform +-).

    Reference (optical system)
    --------------------------
    reference_rate_hz, reference_noise_m, reference_gap_rate_hz (gaps per joint per second),
    reference_gap_mean_s, reference_heading_deg (its frame's rotation about vertical).
    reference_clock_offset_s, reference_clock_drift_ppm : the reference's own clock, as for
        the camera.
    """

    # subject and motion
    thigh_length_m: float = 0.42
    shank_length_m: float = 0.43
    side: str = "right"
    heading_deg: float = 20.0
    hip_height_m: float = 0.92
    static_s: float = 3.0
    ramp_s: float = 1.0
    walk_speed_scale: float = 1.0
    walk_surge: bool = True
    overground_speed_m_s: float = 0.0
    run_step_rate_hz: float = 2.8
    run_hip_flexion_deg: float = 70.0
    run_knee_flexion_deg: float = 110.0
    run_bounce_m: float = 0.03
    run_hip_adduction_deg: float = 3.0
    run_hip_rotation_deg: float = 4.0
    run_pelvis_tilt_deg: float = 2.0
    run_pelvis_list_deg: float = 4.0
    run_pelvis_rotation_deg: float = 6.0
    pelvis_3d: bool = False
    pelvis_list_scale: float = 1.0
    pelvis_rotation_scale: float = 1.0
    hip_adduction_scale: float = 1.0
    hip_rotation_scale: float = 1.0
    sway_m: float = 0.0
    stride_time_cv: float = 0.0
    stride_amp_cv: float = 0.0
    truth_rate_hz: float = 1000.0
    gait_file: str | None = None

    # IMU
    imu_rate_hz: float = 100.0
    imu_offset_max_s: float = 0.005
    imu_jitter_s: float = 0.0002
    gyr_noise_rad_s_sqrt_hz: float = 1.745e-3    # 0.1 deg/s/sqrt(Hz), MTx 1200 deg/s
    gyr_bias_rad_s: float = 0.005
    gyr_bias_rw_rad_s_sqrt_s: float = 1e-4
    gyr_scale_error: float = 0.0
    acc_scale_error: float = 0.0
    acc_noise_m_s2_sqrt_hz: float = 0.004        # MTx 18 g option
    acc_bias_m_s2: float = 0.02
    mag_noise_uT: float = 0.05
    mag_disturbance_uT: float = 0.0
    mag_local_uT: float = 0.0
    mag_local_position_m: tuple = (0.6, 0.0, -0.05)
    mag_local_direction: tuple = (0.0, 0.0, 1.0)
    mag_local_window_s: tuple = (-1e9, 1e9)
    misalignment_deg: float = 0.0
    mounting: str = "nominal"
    mount_position_error_m: float = 0.0
    sta_thigh_deg: float = 0.0
    sta_shank_deg: float = 0.0
    sta_position_m: float = 0.0
    impact_shank_m_s2: float = 0.0               # foot-strike shock peak at the shank sensor (off)
    impact_thigh_m_s2: float = 0.0
    impact_freq_shank_hz: float = 20.0
    impact_freq_thigh_hz: float = 12.0
    impact_decay_s: float = 0.03
    acc_range_m_s2: float = 180.0                 # MTx 18 g option
    gyr_range_rad_s: float = 20.94                # 1200 deg/s (MTx default)
    mag_range_uT: float = 75.0                    # 750 mGauss
    adc_bits: int = 16                            # quantisation of each channel over +-range (0: off)

    # camera
    camera_distance_m: float = 2.2
    camera_height_m: float = 0.55
    camera_tilt_deg: float = 2.0
    camera_roll_deg: float = 0.5
    camera_yaw_deg: float = 0.0
    camera_pose_error_rotvec_deg: tuple = (0.0, 0.0, 0.0)
    camera_range_error_m: float = 0.0
    video_codec: str = "mp4v"
    frame_drop_rate: float = 0.0                 # probability that a frame is missing (off)
    camera_time_offset_s: float = 0.0            # true exposure time - frames.csv time (unreported)
    camera_clock_offset_s: float = 0.0
    camera_clock_drift_ppm: float = 0.0
    clock_declared: bool = False
    fps: float = 30.0
    width_px: int = 640
    height_px: int = 480
    fx_px: float = 600.0
    fy_px: float = 600.0
    cx_px: float = 319.5
    cy_px: float = 239.5
    distortion: tuple = (-0.08, 0.02, 0.0, 0.0, 0.0)
    exposure_s: float = 0.004
    blur_subframes: int = 3
    pixel_noise_dn: float = 1.0
    lighting_drift: float = 0.0
    vignetting: float = 0.15
    marker_side_m: float = 0.05
    marker_offset_hip_m: tuple = (0.0, 0.0, -0.07)
    marker_offset_knee_m: tuple = (0.0, 0.0, -0.05)
    marker_offset_ankle_m: tuple = (0.0, 0.0, -0.04)
    knee_marker_segment: str = "thigh"
    marker_placement_error_m: float = 0.0
    skin_hip_m: float = 0.001
    skin_knee_m: float = 0.002
    skin_ankle_m: float = 0.001
    dropouts: bool = False
    dropout_rate_hz: float = 0.05
    dropout_mean_frames: float = 4.0
    arm_occluder: bool = False
    distractor: bool = False
    background: str = "plain"
    marker_loss_s: tuple = ()
    camera_look_ahead_m: float = 0.0
    length_error_m: float = 0.0

    # reference
    reference_rate_hz: float = 100.0
    reference_noise_m: float = 0.0003
    reference_gap_rate_hz: float = 0.02
    reference_gap_mean_s: float = 0.1
    reference_heading_deg: float = 35.0
    reference_clock_offset_s: float = 0.0
    reference_clock_drift_ppm: float = 0.0

    def camera_session_time_s(self, t_camera_s):
        """Camera-clock times -> the session times they name (spec, section Clocks)."""
        return (t_camera_s - self.camera_clock_offset_s) / (1.0 + 1e-6 * self.camera_clock_drift_ppm)

    def camera_true_time_s(self, t_camera_s):
        """Camera-clock times of frames -> the session times the camera really saw
        (the clock model plus the unreported ``camera_time_offset_s``)."""
        return self.camera_session_time_s(t_camera_s) + self.camera_time_offset_s

    def reference_session_time_s(self, t_reference_s):
        """Reference-clock times -> session times."""
        return (t_reference_s - self.reference_clock_offset_s) / (1.0 + 1e-6 * self.reference_clock_drift_ppm)

    def replace(self, **kw) -> "SimParams":
        """A copy with fields replaced; unknown names raise :class:`UsageError`."""
        names = {f.name for f in dataclasses.fields(self)}
        bad = sorted(set(kw) - names)
        if bad:
            raise UsageError(f"unknown simulator parameter(s): {', '.join(bad)} "
                             f"(SimParams fields: {', '.join(sorted(names))})")
        return dataclasses.replace(self, **kw)


def preset(realism: str) -> SimParams:
    """The ``clean`` or ``lab`` parameter set."""
    if realism == "clean":
        return SimParams()
    if realism == "lab":
        return SimParams(
            gyr_bias_rad_s=0.01, gyr_bias_rw_rad_s_sqrt_s=3e-4, acc_bias_m_s2=0.05,
            mag_noise_uT=0.1, mag_disturbance_uT=3.0,
            misalignment_deg=3.0, mount_position_error_m=0.005,
            sta_thigh_deg=3.0, sta_shank_deg=1.5, sta_position_m=0.005,
            exposure_s=0.012, blur_subframes=5, pixel_noise_dn=3.0, lighting_drift=0.12, vignetting=0.3,
            marker_placement_error_m=0.003, skin_hip_m=0.005, skin_knee_m=0.01, skin_ankle_m=0.004,
            dropouts=True, dropout_rate_hz=0.15, arm_occluder=True, length_error_m=0.01,
            reference_noise_m=0.0007, reference_gap_rate_hz=0.05, sway_m=0.002,
            stride_time_cv=0.02, stride_amp_cv=0.03, gyr_scale_error=0.003, acc_scale_error=0.002,
        )
    raise UsageError(f"unknown realism {realism!r}: expected one of {', '.join(REALISMS)}")

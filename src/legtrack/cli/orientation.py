"""``legtrack orientation IMU.csv --out FILE``: orientation of one IMU from its own samples.

Reads one IMU file in the session format's IMU columns (``time_s, gyr_*_rad_s, acc_*_m_s2,
mag_*_uT``), estimates ``q_world_sensor`` with the split filter (default: inclination from the
low-passed acceleration, heading from the magnetometer with disturbance rejection, rest and
motion gyro bias), the single-IMU EKF, the paper's gradient descent or Madgwick's filter, and writes ``time_s,qw,qx,qy,qz`` (``w >= 0``) in NED or ENU.

The earth field (NED, magnetic north, uT) is ``--field-uT`` when given; otherwise its dip
is estimated from the first ``--static-s`` seconds when the sensor rests there, else the
documented default :data:`legtrack.imu.DEFAULT_FIELD_NED_UT` is used (with a warning).
"""
from __future__ import annotations

import sys

from ..constants import GRAVITY_M_S2

DESCRIPTION = (
    "Estimate the orientation of one IMU (q_world_sensor: maps sensor vectors to the earth frame) from its "
    "gyroscope, accelerometer and magnetometer, and write time_s,qw,qx,qy,qz. The earth frame is NED "
    "(x magnetic north, y east, z down) or, with --frame enu, East-North-Up. Without --field-uT the field's "
    "dip angle is estimated from the first --static-s seconds if the sensor rests there.")


def register(subparsers) -> None:
    p = subparsers.add_parser("orientation", help="orientation of one IMU file (split filter, EKF, gradient descent, "
                                                  "Madgwick)",
                              description=DESCRIPTION)
    p.add_argument("imu_csv", metavar="IMU.csv", help="an IMU file with the session format's IMU columns")
    p.add_argument("--out", required=True, metavar="FILE", help="output CSV: time_s,qw,qx,qy,qz")
    p.add_argument("--method", choices=("split", "ekf", "gd", "madgwick"), default="split",
                   help="split (default): inclination from the acceleration low-passed in an almost inertial "
                        "frame, heading from the magnetometer while the field's norm and dip are trustworthy, "
                        "gyro bias at rest and in motion; ekf: single-IMU EKF on the split filter's quaternion; "
                        "gd: the paper's gradient descent (eqs 7-11); madgwick: Madgwick's filter")
    p.add_argument("--frame", choices=("ned", "enu"), default="ned", help="earth frame of the output (default ned)")
    p.add_argument("--field-uT", nargs=3, type=float, metavar=("X", "Y", "Z"), default=None,
                   help="earth magnetic field in NED, uT (default: estimated from the static start)")
    p.add_argument("--gravity", type=float, default=GRAVITY_M_S2, metavar="G",
                   help=f"gravity, m/s^2 (default {GRAVITY_M_S2:g})")
    p.add_argument("--static-s", type=float, default=0.5, metavar="S",
                   help="length of the resting start used for the field estimate, s (default 0.5)")
    p.add_argument("--gyro-bias", choices=("default", "rest", "none"), default="default",
                   help="rest: subtract the gyro bias measured in rest phases (causal); none: raw gyro; default: "
                        "none for split and ekf (the split filter estimates the bias itself), rest otherwise")
    p.add_argument("--mag-norm-tol", type=float, default=None, metavar="TOL",
                   help="drop magnetometer samples whose norm differs from the field's by more than this "
                        "fraction before the method runs (default: off for split, gd and ekf, 0.05 for madgwick; "
                        "docs/orientation.md); 0 = keep every sample. The split filter's own disturbance "
                        "detector (norm and dip against the field, with a rejection timeout) always runs")
    p.add_argument("--gyro-samples", choices=("instant", "interval"), default="instant",
                   help="methods split/ekf: what a gyro sample is: instant (default, the session format's: the "
                        "rate at its time stamp; the strapdown uses the trapezoidal rule) or interval (the mean "
                        "rate over the interval ending at its time stamp, for an IMU documented to output that; "
                        "the strapdown then uses each interval's end sample, VQF's rule, which on instantaneous "
                        "samples acts as a half-sample advance). With --method ekf it sets the split filter that "
                        "feeds the EKF; the EKF's own propagation takes every sample as the rate at its stamp")
    p.add_argument("--gyro-delay-s", type=float, default=0.0, metavar="S",
                   help="lag of the gyro samples behind their time stamps, s (default 0): the sample stamped t "
                        "is taken as the rate at t - S and the rates at the stamps are interpolated (cubic) "
                        "from the later samples before any method runs (the estimate then needs S of look-ahead). "
                        "BROAD's gyro lags its optical reference by about 1.1 samples (3.9 ms); "
                        "docs/orientation.md")
    p.add_argument("--report", metavar="FILE", default=None,
                   help="method split/ekf: also write time_s, the gyro bias (rad/s), rest and mag_disturbed (0/1) "
                        "per sample to FILE")
    p.add_argument("--alpha", type=float, default=None, help="gradient-descent step augmentation (method gd)")
    p.add_argument("--beta", type=float, default=None, help="Madgwick gain, rad/s (method madgwick)")
    p.set_defaults(func=run)


#: The start counts as static when the median rate is below this (rad/s) ...
STATIC_MAX_RATE_RAD_S = 0.1
#: ... and the median specific force is within this of gravity (m/s^2).
STATIC_MAX_ACC_DEV_M_S2 = 0.5


def choose_field(rec, static_s: float, gravity_m_s2: float):
    """Field for ``rec`` (NED, uT) and a note saying where it came from."""
    import numpy as np

    from ..imu import DEFAULT_FIELD_NED_UT, estimate_field_ned

    if not rec.has_mag:
        return DEFAULT_FIELD_NED_UT.copy(), "no magnetometer: heading is not observed"
    t = rec.time_s
    k = max(2, int(np.searchsorted(t, t[0] + static_s, side="right")))
    gyr, acc, mag = rec.gyr_rad_s[:k], rec.acc_m_s2[:k], rec.mag_uT[:k]
    rate = np.nanmedian(np.linalg.norm(gyr, axis=1))
    dev = abs(np.nanmedian(np.linalg.norm(acc, axis=1)) - gravity_m_s2)
    if not (rate < STATIC_MAX_RATE_RAD_S and dev < STATIC_MAX_ACC_DEV_M_S2) or not np.isfinite(mag).all(axis=1).any():
        return DEFAULT_FIELD_NED_UT.copy(), (
            f"the first {static_s:g} s are not static (median rate {rate:.3f} rad/s, |acc| - g {dev:.2f} m/s^2): "
            f"using the default field {DEFAULT_FIELD_NED_UT.tolist()} uT; pass --field-uT to set it")
    f = estimate_field_ned(acc, mag)
    dip = np.degrees(np.arctan2(f[2], f[0]))
    return f, f"field estimated from the first {static_s:g} s: [{f[0]:.2f}, 0, {f[2]:.2f}] uT (dip {dip:.1f} deg)"


def run(args) -> int:
    from pathlib import Path

    import numpy as np

    from ..errors import UsageError
    from ..imu import GradientDescentParams, MadgwickParams, MagGateParams, SplitParams, ned_to_enu
    from ..orientation import estimate_orientation
    from ..io.csvio import write_numeric_csv
    from ..io.session_io import read_imu_csv
    from ..rotations import quat_positive

    src, out = Path(args.imu_csv), Path(args.out)
    if out.exists() and out.resolve() == src.resolve():
        raise UsageError("--out must not be the input file")
    if out.is_dir():
        raise UsageError(f"--out {out} is a folder; give a file name")
    if not (args.gravity > 0 and np.isfinite(args.gravity)):
        raise UsageError(f"--gravity must be a positive number of m/s^2, got {args.gravity}")
    if not (args.static_s > 0 and np.isfinite(args.static_s)):
        raise UsageError(f"--static-s must be > 0, got {args.static_s}")
    if args.report is not None and args.method not in ("split", "ekf"):
        raise UsageError("--report applies to --method split or ekf only")
    if args.alpha is not None and args.method != "gd":
        raise UsageError("--alpha applies to --method gd only")
    if args.beta is not None and args.method != "madgwick":
        raise UsageError("--beta applies to --method madgwick only")
    rec = read_imu_csv(src)
    if len(rec) < 2:
        raise UsageError(f"{src}: at least two samples are needed")
    if args.field_uT is not None:
        field = np.asarray(args.field_uT, float)
        if not np.all(np.isfinite(field)) or np.linalg.norm(field) == 0:
            raise UsageError("--field-uT must be three finite numbers, not all zero")
        note = None
    else:
        field, note = choose_field(rec, args.static_s, args.gravity)
    if note:
        print(f"legtrack orientation: {note}", file=sys.stderr)
    if args.mag_norm_tol is None:
        gate = "default"
    elif args.mag_norm_tol == 0:
        gate = None
    elif args.mag_norm_tol > 0 and np.isfinite(args.mag_norm_tol):
        gate = MagGateParams(norm_tol=args.mag_norm_tol)
    else:
        raise UsageError(f"--mag-norm-tol must be >= 0, got {args.mag_norm_tol}")
    if not (np.isfinite(args.gyro_delay_s) and args.gyro_delay_s >= 0):
        raise UsageError(f"--gyro-delay-s must be a number of seconds >= 0, got {args.gyro_delay_s}")
    gyr = rec.gyr_rad_s
    if args.gyro_delay_s > 0:
        from ..imu.split import delay_corrected
        gyr = delay_corrected(rec.time_s, gyr, args.gyro_delay_s)
    params = None
    split_kw = {}
    if args.gyro_samples == "interval":
        if args.method not in ("split", "ekf"):
            raise UsageError("--gyro-samples applies to --method split and ekf only")
        interval = SplitParams(gyro_trapezoid=False)
        if args.method == "split":
            params = interval
        else:
            split_kw["split_params"] = interval
    try:
        if args.method == "gd" and args.alpha is not None:
            params = GradientDescentParams(alpha=args.alpha)
        elif args.method == "madgwick" and args.beta is not None:
            params = MadgwickParams(beta_rad_s=args.beta)
    except ValueError as e:
        raise UsageError(str(e)) from None
    try:
        q, split = estimate_orientation(rec.time_s, gyr, rec.acc_m_s2, rec.mag_uT, field, args.gravity,
                                        method=args.method, params=params, gyro_bias=args.gyro_bias, mag_gate=gate,
                                        return_split=True, **split_kw)
    except ValueError as e:   # e.g. no usable accelerometer sample at the start
        raise UsageError(f"{src}: {e}") from None
    if args.frame == "enu":
        q = ned_to_enu(q)
    q = quat_positive(q)
    write_numeric_csv(out, ("time_s", "qw", "qx", "qy", "qz"), np.column_stack([rec.time_s, q]))
    if args.report is not None and split is not None:
        write_numeric_csv(Path(args.report), ("time_s", "bias_x_rad_s", "bias_y_rad_s", "bias_z_rad_s", "rest",
                                              "mag_disturbed"),
                          np.column_stack([rec.time_s, split.bias_rad_s, split.rest, split.mag_disturbed]))
        print(f"legtrack orientation: rest {100 * split.rest.mean():.0f} % of the samples, field judged disturbed "
              f"{100 * split.mag_disturbed.mean():.0f} %, final gyro bias "
              f"{np.degrees(split.bias_rad_s[-1]).round(3).tolist()} deg/s -> {args.report}", file=sys.stderr)
    print(f"legtrack orientation: {len(rec)} samples, method {args.method}, frame {args.frame.upper()} -> {out}",
          file=sys.stderr)
    return 0

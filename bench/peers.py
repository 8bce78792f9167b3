"""Peers, side by side in the same run.

1. The hybrid EKF: ours (numba kernel) against the same model written the straightforward
   way on FilterPy's ``ExtendedKalmanFilter`` (``bench/filterpy_ekf.py``): IMU samples/s
   and the ratio ours / FilterPy, plus how closely the two outputs agree.
2. Our pure-NumPy reference of the fusion step against the numba kernel.
3. Per-sample orientation filtering: our split filter (``legtrack.imu.split``, VQF's
   structure), gradient-descent orientation (paper eqs 7-11) and Madgwick's filter against ``imufusion.Ahrs`` (one ``update`` per sample, a Python
   loop, as a user of that library writes it), ``vqf.VQF.update`` per sample and
   ``vqf.VQF.updateBatch`` (its compiled loop), as samples/s and ratios.

Run alone: ``.venv/bin/python bench/peers.py [--quick]``.
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402  (sets the thread environment before numpy)
from common import fmt, md_table, new_section, guarded, note_missing, spread  # noqa: E402

import numpy as np  # noqa: E402

from legtrack.constants import EARTH_FIELD_NED_UT, GRAVITY_M_S2  # noqa: E402

FS_HZ = 100.0
FIELD_WORLD_UT = EARTH_FIELD_NED_UT.copy()


# --------------------------------------------------------------------------- orientation

def _orientation_callables(gyr, acc, mag, fs_hz=FS_HZ):
    """name -> (callable, kind) for every orientation filter available."""
    n = gyr.shape[0]
    t = np.arange(n) / fs_hz
    gyr = np.ascontiguousarray(gyr)
    acc = np.ascontiguousarray(acc)
    mag = np.ascontiguousarray(mag)
    out = np.empty((n, 4))
    fns = {}

    try:
        from legtrack.imu.gradient_descent import gradient_descent_orientation
    except ImportError:
        gradient_descent_orientation = None
    if gradient_descent_orientation is not None:
        fns["legtrack gradient_descent_orientation (batch)"] = (
            lambda: gradient_descent_orientation(t, gyr, acc, mag, FIELD_WORLD_UT), "ours")
    try:
        from legtrack.imu.split import split_orientation
    except ImportError:
        split_orientation = None
    if split_orientation is not None:
        fns["legtrack split_orientation (batch)"] = (
            lambda: split_orientation(t, gyr, acc, mag, FIELD_WORLD_UT).q_world_sensor, "ours")
    try:
        from legtrack.imu.gradient_descent import GradientDescent
    except ImportError:
        GradientDescent = None
    if GradientDescent is not None:
        def gd_loop():
            f = GradientDescent(FIELD_WORLD_UT)
            dt = 1.0 / fs_hz
            for k in range(n):
                out[k] = f.update(gyr[k], acc[k], mag[k], dt)
            return out
        fns["legtrack GradientDescent.update per sample"] = (gd_loop, "ours")
    try:
        from legtrack.imu.madgwick import Madgwick, madgwick_orientation
    except ImportError:
        Madgwick = madgwick_orientation = None
    if madgwick_orientation is not None:
        fns["legtrack madgwick_orientation (batch)"] = (
            lambda: madgwick_orientation(t, gyr, acc, mag, field_world_uT=FIELD_WORLD_UT), "ours")

        def mw_loop():
            f = Madgwick(field_world_uT=FIELD_WORLD_UT)
            dt = 1.0 / fs_hz
            for k in range(n):
                out[k] = f.update(gyr[k], acc[k], mag[k], dt)
            return out
        fns["legtrack Madgwick.update per sample"] = (mw_loop, "ours")

    import imufusion
    import vqf

    gyr_deg = np.degrees(gyr)
    acc_g = acc / GRAVITY_M_S2

    def imufusion_loop():
        ahrs = imufusion.Ahrs()
        ahrs.set_sample_period(1.0 / fs_hz)
        for k in range(n):
            ahrs.update(gyr_deg[k], acc_g[k], mag[k])
            out[k] = ahrs.get_quaternion()
        return out

    def vqf_loop():
        f = vqf.VQF(1.0 / fs_hz)
        for k in range(n):
            f.update(gyr[k], acc[k], mag[k])
            out[k] = f.getQuat9D()
        return out

    def vqf_batch():
        return vqf.VQF(1.0 / fs_hz).updateBatch(gyr, acc, mag)["quat9D"]

    def vqf_offline():
        return vqf.offlineVQF(gyr, acc, mag, 1.0 / fs_hz)["quat9D"]

    fns["imufusion.Ahrs.update per sample"] = (imufusion_loop, "peer")
    fns["vqf.VQF.update per sample"] = (vqf_loop, "peer")
    fns["vqf.VQF.updateBatch"] = (vqf_batch, "peer")
    fns["vqf.offlineVQF"] = (vqf_offline, "peer")
    return fns


def orientation_peers(section: dict, quick: bool) -> None:
    n = 1000 if quick else 10_000
    repeats = 3 if quick else 5
    _, gyr, acc, mag, _ = common.synthetic_imu(n, FS_HZ, seed=3)
    fns = _orientation_callables(gyr, acc, mag)
    timings = common.time_interleaved({k: v[0] for k, v in fns.items()}, repeats=repeats, warmup=1)
    ours = [k for k, v in fns.items() if v[1] == "ours"]
    peers = [k for k, v in fns.items() if v[1] == "peer"]
    if not ours:
        note_missing(section, "our orientation filters (legtrack.imu.gradient_descent / madgwick not importable)")
    rows = []
    for k in fns:
        tm = timings[k]
        sps = n / tm["median_s"]
        section["figures"][f"orientation/{k}"] = common.figure(sps, "samples/s", k, tm)
        rows.append([k, fns[k][1], fmt(sps), f"{1e6 * tm['median_s'] / n:.2f}", spread(tm)])
    ratio_rows = []
    for o in ours:
        row = [o]
        for p in peers:
            r = common.ratio(timings, p, o)  # time(peer) / time(ours) = speed ours / peer
            section["figures"][f"orientation/ratio/{o} vs {p}"] = common.figure(r, "x", f"{o} / {p} (samples/s)")
            row.append(f"{r:.3g}x")
        ratio_rows.append(row)
    md = [f"Orientation filtering, one IMU, {n} samples at {FS_HZ:g} Hz (synthetic rotation, "
          f"gyro + acc + mag), median of {repeats} interleaved repeats. \"per sample\" is a Python loop "
          "calling the library's one-sample update, as a user of a streaming API writes it; \"batch\" "
          "loops in compiled code.", "",
          md_table(["filter", "", "samples/s", "us/sample", "spread"], rows)]
    if ratio_rows:
        md += ["", "Speed ratio ours / peer (same run, median of per-repeat ratios; > 1: ours is faster):", "",
               md_table(["ours \\ peer"] + peers, ratio_rows)]
    section["markdown"] += "\n".join(md) + "\n\n"


# --------------------------------------------------------------------------- the EKF

def _quat_angle_deg(qa, qb):
    """Rotation angle between unit quaternions, precise for tiny angles:
    ``4 asin(|qa - qb| / 2)`` with ``qb`` sign-aligned to ``qa``."""
    qa = qa / np.linalg.norm(qa, axis=-1, keepdims=True)
    qb = qb / np.linalg.norm(qb, axis=-1, keepdims=True)
    qb = np.where(np.sum(qa * qb, axis=-1, keepdims=True) < 0, -qb, qb)
    return np.degrees(4.0 * np.arcsin(np.clip(np.linalg.norm(qa - qb, axis=-1) / 2.0, 0.0, 1.0)))


def agreement(x_a, x_b) -> dict:
    """How far two state histories (N, 20) are apart: quaternion angle (deg), rates, biases."""
    ok = np.all(np.isfinite(x_a), axis=1) & np.all(np.isfinite(x_b), axis=1)
    a, b = x_a[ok], x_b[ok]
    ang = np.concatenate([_quat_angle_deg(a[:, 6:10], b[:, 6:10]), _quat_angle_deg(a[:, 16:20], b[:, 16:20])])
    dw = np.abs(np.concatenate([a[:, 0:3] - b[:, 0:3], a[:, 10:13] - b[:, 10:13]]))
    db = np.abs(np.concatenate([a[:, 3:6] - b[:, 3:6], a[:, 13:16] - b[:, 13:16]]))
    return {"rows": int(ok.sum()), "rows_total": int(len(ok)), "max_angle_deg": float(ang.max()),
            "median_angle_deg": float(np.median(ang)), "max_rate_diff_rad_s": float(dw.max()),
            "max_bias_diff_rad_s": float(db.max())}


#: Agreement we call "the same model" (orientation within 0.01 deg over the whole session).
AGREE_MAX_ANGLE_DEG = 0.01


def ekf_peers(section: dict, workdir: Path, quick: bool) -> None:
    import filterpy_ekf
    from stages import capture_fusion_problem, fusion_inputs, rerun_driver
    duration = 2.0 if quick else 10.0
    repeats = 3
    from legtrack.fusion import run_fusion

    def fp_run(P):
        return filterpy_ekf.run_events(P, P["params"], P["geometry"], P["x0"], P["P0"], P["t0"], P["n_rows"])

    # Agreement first, on a short run in place (high accelerations: the accelerometer gate
    # shuts, camera frames go missing), then on the walk that is timed.
    run_dir = common.simulate(workdir, "run", 3.0, render_video=False, seed=6, static_s=0.5, dropouts=True,
                              dropout_rate_hz=1.0)
    run_session, run_joints = fusion_inputs(run_dir)
    P_run, x_run = capture_fusion_problem(run_session, run_joints)
    agree_run = agreement(fp_run(P_run), x_run)
    acc_n = np.linalg.norm(P_run["imu_acc"], axis=-1)
    acc_n = acc_n[np.isfinite(acc_n)]
    gate_shut = float(np.mean(np.abs(acc_n - P_run["geometry"].gravity_m_s2) > P_run["params"].acc_gate_m_s2))
    sdir = common.simulate(workdir, "walk", duration, render_video=False, seed=5, static_s=0.5)
    session, joints = fusion_inputs(sdir)
    problem, ours_x = capture_fusion_problem(session, joints)
    n = problem["n_rows"]
    P = problem

    def filterpy_run():
        return fp_run(P)

    agree_walk = agreement(filterpy_run(), ours_x)
    agree = max((agree_walk, agree_run), key=lambda a: a["max_angle_deg"])

    def ours_full():
        return run_fusion(session, joints, "fusion", None)

    def ours_kernel():
        return rerun_driver(P, "numba")

    def ours_numpy():
        return rerun_driver(P, "numpy")

    x_np = ours_numpy()["x"]
    agree_np = agreement(x_np, ours_x)
    fns = {"ours: run_fusion (numba kernel, whole call)": ours_full,
           "ours: numba kernel on the events": ours_kernel,
           "ours: NumPy reference (backend='numpy')": ours_numpy,
           "FilterPy ExtendedKalmanFilter (bench/filterpy_ekf.py)": filterpy_run}
    # FilterPy and the NumPy reference ran above (agreement): warm, and seconds long
    slow = [k for k in fns if k.startswith(("ours: NumPy", "FilterPy"))]
    timings = common.time_interleaved(fns, repeats=repeats, warmup=1, no_warmup=slow)
    names = list(fns)
    rows = []
    for k in names:
        tm = timings[k]
        sps = n / tm["median_s"]
        section["figures"][f"ekf/{k}"] = common.figure(sps, "IMU samples/s", k, tm, samples=n)
        rows.append([k, fmt(sps), f"{1e6 * tm['median_s'] / n:.1f}", spread(tm)])
    r_fp = common.ratio(timings, names[3], names[0])
    r_fp_kernel = common.ratio(timings, names[3], names[1])
    r_np = common.ratio(timings, names[2], names[1])
    section["figures"]["ekf/ratio_ours_vs_filterpy"] = common.figure(
        r_fp, "x", "ours (run_fusion) / FilterPy, IMU samples/s")
    section["figures"]["ekf/ratio_kernel_vs_filterpy"] = common.figure(
        r_fp_kernel, "x", "numba kernel / FilterPy on the same events")
    section["figures"]["ekf/ratio_kernel_vs_numpy"] = common.figure(
        r_np, "x", "numba kernel / NumPy reference on the same events")
    section["figures"]["ekf/agreement_filterpy_max_angle_deg"] = common.figure(
        agree["max_angle_deg"], "deg", "max orientation difference FilterPy vs ours",
        walk=agree_walk, run=agree_run)
    section["figures"]["ekf/agreement_numpy_max_angle_deg"] = common.figure(
        agree_np["max_angle_deg"], "deg", "max orientation difference NumPy reference vs kernel", detail=agree_np)
    section["targets"].append(common.target("EKF fusion >= 20x FilterPy (same model, same run)", r_fp, 20.0, "x"))
    n_ev = len(P["ev_t"])
    n_cam = int(np.sum(P["ev_type"] == 3))
    md = [f"The hybrid EKF, {duration:g} s simulated walk ({n} thigh samples at 100 Hz; {n_ev} events: both IMUs, "
          f"the knee constraint, {n_cam} camera frames at 30 Hz synthesised from the truth), median of {repeats} "
          "interleaved repeats. All four run the same event list.", "",
          md_table(["implementation", "IMU samples/s", "us/sample", "spread"], rows), "",
          f"- ours / FilterPy: **{r_fp:.0f}x** (whole `run_fusion` call against FilterPy's filter loop alone); "
          f"kernel / FilterPy on the same events: {r_fp_kernel:.0f}x.",
          f"- numba kernel / NumPy reference: **{r_np:.0f}x**.",
          f"- Agreement, FilterPy vs ours (every sample of the timed walk, {agree_walk['rows']}, and of a 3 s run in "
          f"place, {agree_run['rows']}, with the accelerometer gate shut for {100 * gate_shut:.0f}% of its IMU samples "
          f"and {int(np.sum(P_run['cam_kind'] != 3))} of its {len(P_run['cam_kind'])} camera frames incomplete): "
          f"orientation max {agree['max_angle_deg']:.2e} deg "
          f"(walk {agree_walk['max_angle_deg']:.1e}, run {agree_run['max_angle_deg']:.1e}), "
          f"rates max {max(agree_walk['max_rate_diff_rad_s'], agree_run['max_rate_diff_rad_s']):.1e} rad/s, "
          f"biases max {max(agree_walk['max_bias_diff_rad_s'], agree_run['max_bias_diff_rad_s']):.1e} rad/s: "
          + ("the same model." if agree["max_angle_deg"] <= AGREE_MAX_ANGLE_DEG else
             f"**more than {AGREE_MAX_ANGLE_DEG} deg apart: the FilterPy version is not the same model**."),
          f"- Agreement, NumPy reference vs kernel: orientation max {agree_np['max_angle_deg']:.1e} deg."]
    if agree["max_angle_deg"] > AGREE_MAX_ANGLE_DEG:
        note_missing(section, f"FilterPy EKF disagrees with ours by {agree['max_angle_deg']:.3g} deg")
    section["markdown"] += "\n".join(md) + "\n\n"


# --------------------------------------------------------------------------- run

def run(quick: bool, workdir: Path) -> dict:
    section = new_section("peers", "3. Peers, side by side")
    guarded(section, "EKF against FilterPy and the NumPy reference (legtrack.fusion + legtrack.simulate)",
            lambda: ekf_peers(section, workdir, quick))
    guarded(section, "orientation filters", lambda: orientation_peers(section, quick))
    return section


if __name__ == "__main__":
    raise SystemExit(common.script_main(run, "3. Peers, side by side"))

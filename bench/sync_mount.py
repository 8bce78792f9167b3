"""Mounting calibration and clock synchronisation on simulated sessions (not part of run_all).

    .venv/bin/python bench/sync_mount.py [--quick] [--json out.json]

**Mounting** (``legtrack.calibration.mounting``): walking sessions (3 s standing, 20 s
walking) with both IMUs' mountings drawn uniformly over all rotations
(``mounting="random"``; session.toml says the identity), ``clean`` and ``lab`` realism,
10 seeds each. The error is the angle between the found and the true ``q_segment_sensor``
(per IMU), with the standing pose declared as the simulator's (knee 3 deg flexed) and
undeclared (0 deg); then the IMU-only mode's knee and ankle 3D RMSE (against the truth,
moving part) with the found mounting over the same with the true one.

**Clocks** (``legtrack.clocks``): walking sessions without video whose camera and
reference clocks get offsets drawn in +-0.5 s and drifts in +-200 ppm; the camera
measurements are the simulator's camera model at the frames (``synthesize_camera_joints``:
no rendering, no detection). Offset and drift errors of both estimates, and the fusion's
knee/ankle 3D RMSE with the estimated clock over the same with the true one (and without
any correction, for scale). The per-window lags are estimated twice on the same draws: with
the defaults (``SyncParams.window_signal = "matched"``: the IMUs' angle put through the
device's own differencing and smoothing; ``axis_smooth_s = 0.5``: the camera's hinge axis
low-passed) and with ``window_signal = "rate"``, ``axis_smooth_s = 0`` (the estimator
before them), for the before/after comparison.
"""
from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402

import numpy as np  # noqa: E402


def _rmse_knee_ankle(res, truth, t_from: float) -> float:
    t = np.asarray(res.time_s, float)
    p = np.asarray(res.p_world_joints_m, float)
    ref = truth.interp("p_world_joints_m", t)
    sel = (t >= t_from) & np.all(np.isfinite(p[:, 1:]), axis=(1, 2))
    e = p[sel][:, 1:] - ref[sel][:, 1:]
    return float(np.sqrt(np.mean(np.sum(e ** 2, axis=-1)))) * 100.0   # cm


def _with_mounting(session, q: dict):
    imus = {s: dataclasses.replace(ic, q_segment_sensor=np.asarray(q[s], float)) for s, ic in session.config.imus.items()}
    return dataclasses.replace(session, config=dataclasses.replace(session.config, imus=imus))


def mounting_trials(workdir: Path, realism: str, seeds, duration_s: float) -> list:
    from legtrack.calibration.mounting import MountingParams, calibrate_mounting
    from legtrack.fusion import run_fusion
    from legtrack.io import read_session
    from legtrack.rotations import quat_angle_rad
    from legtrack.camera.geometry import camera_to_world
    from legtrack.cli.calibrate_mounting import standing_angles_deg
    from legtrack.simulate import read_truth, simulate_session, synthesize_camera_joints
    rows = []
    for seed in seeds:
        d = workdir / f"mount-{realism}-{seed}"
        simulate_session(d, "walk", seed=seed, duration_s=duration_s, realism=realism, render_video=False,
                         mounting="random", variety="fixed")
        s, tr = read_session(d), read_truth(d)
        q_true = {g: np.asarray(getattr(tr, f"q_segment_sensor_{g}"), float) for g in ("thigh", "shank")}
        row = {"seed": seed, "realism": realism}
        # the standing pose as `legtrack calibrate mounting` takes it from the camera-only joints
        # (here the simulator's camera model at the frames: no rendering)
        cj = synthesize_camera_joints(tr)
        static = calibrate_mounting(s.imu["thigh"], s.imu["shank"], s.config.world.gravity_m_s2).static_window_s
        hip_cam, knee_cam, _ = standing_angles_deg(cj.time_s, camera_to_world(cj.p_camera_joints_m, tr.camera),
                                                   static)
        row["standing_camera_deg"] = [hip_cam, knee_cam]
        for hip, knee, tag in ((0.0, 3.0, "declared"), (0.0, 0.0, "undeclared"), (hip_cam, knee_cam, "camera")):
            t0 = time.perf_counter()
            r = calibrate_mounting(s.imu["thigh"], s.imu["shank"], s.config.world.gravity_m_s2,
                                   params=MountingParams(standing_hip_flexion_deg=hip,
                                                         standing_knee_flexion_deg=knee))
            row[f"time_{tag}_s"] = time.perf_counter() - t0
            row[f"err_{tag}_deg"] = [float(np.degrees(quat_angle_rad(r.q_segment_sensor[g], q_true[g])))
                                     for g in ("thigh", "shank")]
            row[f"quality_{tag}"] = r.quality
            row[f"q_{tag}"] = r.q_segment_sensor
            if tag == "camera":
                # the hinge axis in the sensors' own motion: from their TRUE orientations (the on-board check
                # with exact orientations), against the calibration's and against the nominal mounting's z
                from legtrack.calibration.mounting import onboard_hinge_check
                from legtrack.rotations import quat_conj, quat_rotate
                c = onboard_hinge_check(tr.time_s, tr.q_world_sensor_thigh, tr.time_s, tr.q_world_sensor_shank, r)
                row["axis_calibration_vs_motion_deg"] = [c.axis_difference_deg[g] for g in ("thigh", "shank")]
                row["axis_motion_vs_nominal_deg"] = [
                    float(np.degrees(np.arccos(np.clip(getattr(c, f"j_{g}_sensor") @ quat_rotate(
                        quat_conj(q_true[g]), np.array([0.0, 0.0, 1.0])), -1, 1)))) for g in ("thigh", "shank")]
        t_move = float(tr.static_s)
        row["imu_rmse_true_cm"] = _rmse_knee_ankle(run_fusion(_with_mounting(s, q_true), None, mode="imu"), tr, t_move)
        for tag in ("declared", "undeclared", "camera"):
            row[f"imu_rmse_{tag}_cm"] = _rmse_knee_ankle(run_fusion(_with_mounting(s, row[f"q_{tag}"]), None,
                                                                    mode="imu"), tr, t_move)
            del row[f"q_{tag}"]
        row["imu_rmse_identity_cm"] = _rmse_knee_ankle(run_fusion(s, None, mode="imu"), tr, t_move)
        rows.append(row)
    return rows


def clock_trials(workdir: Path, realism: str, seeds, duration_s: float) -> list:
    from legtrack.clocks import SyncParams, synchronise
    from legtrack.fusion import run_fusion
    from legtrack.io import read_session
    from legtrack.simulate import read_truth, simulate_session, synthesize_camera_joints
    rows = []
    for seed in seeds:
        rng = np.random.default_rng(1000 + seed)
        co, cd = rng.uniform(-0.5, 0.5), rng.uniform(-200, 200)
        ro, rd = rng.uniform(-0.5, 0.5), rng.uniform(-200, 200)
        d = workdir / f"clock-{realism}-{seed}"
        simulate_session(d, "walk", seed=seed, duration_s=duration_s, realism=realism, render_video=False,
                         camera_clock_offset_s=co, camera_clock_drift_ppm=cd, reference_clock_offset_s=ro,
                         reference_clock_drift_ppm=rd, variety="fixed")
        s, tr = read_session(d), read_truth(d)
        s = dataclasses.replace(s, config=dataclasses.replace(s.config, camera=tr.camera),
                                frame_times_s=np.asarray(tr.frame_time_s, float))
        # at the frames' camera-clock times, seen at their true times; each draw its own camera noise
        cj = synthesize_camera_joints(tr, seed=seed)
        row = {"seed": seed, "realism": realism, "camera_offset_s": co, "camera_drift_ppm": cd,
               "reference_offset_s": ro, "reference_drift_ppm": rd}
        t0 = time.perf_counter()
        ec = synchronise(s, "camera", cj.time_s, cj.p_camera_joints_m)
        row["time_camera_s"] = time.perf_counter() - t0
        er = synchronise(s, "reference", s.reference.time_s, s.reference.points_m)
        before = SyncParams(window_signal="rate", axis_smooth_s=0.0, reference_axis_smooth_s=0.0)
        for name, e, off, dr in (("camera", synchronise(s, "camera", cj.time_s, cj.p_camera_joints_m, before), co, cd),
                                 ("reference", synchronise(s, "reference", s.reference.time_s, s.reference.points_m,
                                                           before), ro, rd)):
            row[f"{name}_rate_offset_err_ms"] = float((e.offset_s - off) * 1e3)
            row[f"{name}_rate_drift_err_ppm"] = float(e.drift_fit_ppm - dr) if np.isfinite(e.drift_fit_ppm) \
                else float("nan")
            row[f"{name}_rate_drift_sd_ppm"] = float(e.drift_sd_ppm)
        for name, e, off, dr in (("camera", ec, co, cd), ("reference", er, ro, rd)):
            row[f"{name}_offset_err_ms"] = float((e.offset_s - off) * 1e3)
            row[f"{name}_drift_err_ppm"] = float(e.drift_fit_ppm - dr) if np.isfinite(e.drift_fit_ppm) \
                else float("nan")
            row[f"{name}_drift_sd_ppm"] = float(e.drift_sd_ppm)
            row[f"{name}_drift_applied"] = bool(e.drift_applied)
            t_dev = cj.time_s if name == "camera" else s.reference.time_s
            t_ses = (t_dev - off) / (1 + 1e-6 * dr)
            row[f"{name}_time_err_ms"] = float(np.max(np.abs(e.to_session(t_dev) - t_ses)) * 1e3)
            row[f"{name}_confidence"] = e.confidence
            row[f"{name}_applied"] = e.applied
        t_move = float(tr.static_s)
        t_true = (cj.time_s - co) / (1 + 1e-6 * cd)
        for tag, times in (("true", t_true), ("estimated", ec.to_session(cj.time_s)), ("none", cj.time_s)):
            res = run_fusion(s, dataclasses.replace(cj, time_s=np.asarray(times, float)), mode="fusion")
            row[f"fusion_rmse_{tag}_cm"] = _rmse_knee_ankle(res, tr, t_move)
        rows.append(row)
    return rows


def _stats(v) -> str:
    v = np.abs(np.asarray(v, float))
    return f"median {np.median(v):.2f}, worst {np.max(v):.2f}"


def run(quick: bool, workdir: Path) -> dict:
    section = common.new_section("sync_mount", "Mounting calibration and clock synchronisation (simulated)")
    seeds = range(2) if quick else range(10)
    md = []
    mount_rows, clock_rows = [], []
    for realism in ("clean", "lab"):
        rows = common.guarded(section, f"mounting ({realism})",
                              lambda: mounting_trials(workdir, realism, seeds, 8.0 if quick else 23.0))
        mount_rows += rows or []
    for realism in ("clean", "lab"):
        rows = common.guarded(section, f"clocks ({realism})",
                              lambda: clock_trials(workdir, realism, seeds, 15.0 if quick else 60.0))
        clock_rows += rows or []
    if mount_rows:
        md.append("### Mounting: angle between found and true q_segment_sensor (deg), 20 s walking\n")
        table = []
        for realism in ("clean", "lab"):
            rs = [r for r in mount_rows if r["realism"] == realism]
            if not rs:
                continue
            for tag in ("declared", "undeclared", "camera"):
                errs = np.array([r[f"err_{tag}_deg"] for r in rs]).reshape(-1)
                ratio = np.array([r[f"imu_rmse_{tag}_cm"] / r["imu_rmse_true_cm"] for r in rs])
                pose = {"declared": "standing knee 3 deg (declared)", "undeclared": "standing knee 0 (assumed)",
                        "camera": "from the camera model (default)"}[tag]
                table.append([realism, pose,
                              len(rs), f"{np.median(errs):.2f}", f"{np.max(errs):.2f}",
                              f"{np.median(ratio):.3f}", f"{np.max(ratio):.3f}"])
                key = f"mount_{realism}_{tag}"
                section["figures"][f"{key}_median_deg"] = common.figure(np.median(errs), "deg", f"{key} median")
                section["figures"][f"{key}_worst_deg"] = common.figure(np.max(errs), "deg", f"{key} worst")
                section["figures"][f"{key}_imu_ratio_worst"] = common.figure(np.max(ratio), "", f"{key} IMU RMSE "
                                                                             f"ratio worst")
            if "axis_motion_vs_nominal_deg" in rs[0]:
                a = np.array([r["axis_calibration_vs_motion_deg"] for r in rs])
                b = np.array([r["axis_motion_vs_nominal_deg"] for r in rs])
                md.append(f"- {realism}: the knee axis in the sensors' true motion (from their true orientations) is "
                          f"{np.median(b):.2f} deg median, {b.max():.2f} worst from the nominal mounting's z (the "
                          f"soft-tissue artefact moves the sensors on the segments); the calibration's axis is "
                          f"{np.median(a):.2f} deg median, {a.max():.2f} worst from the true-motion axis")
                section["figures"][f"mount_{realism}_axis_motion_vs_nominal_worst_deg"] = common.figure(
                    b.max(), "deg", f"{realism} true-motion axis vs nominal")
                section["figures"][f"mount_{realism}_axis_calibration_vs_motion_worst_deg"] = common.figure(
                    a.max(), "deg", f"{realism} calibration axis vs true-motion axis")
            cam = np.array([r["standing_camera_deg"] for r in rs])
            md.append(f"- {realism}: standing pose from the camera model: hip {np.median(cam[:, 0]):+.2f} deg, knee "
                      f"{np.median(cam[:, 1]):+.2f} deg median (knee {cam[:, 1].min():+.2f}..{cam[:, 1].max():+.2f})")
            ident = np.array([r["imu_rmse_identity_cm"] / r["imu_rmse_true_cm"] for r in rs])
            md.append(f"- {realism}: IMU-only knee/ankle RMSE with the true mounting median "
                      f"{np.median([r['imu_rmse_true_cm'] for r in rs]):.2f} cm; with the identity written in "
                      f"session.toml (no calibration) {np.median(ident):.1f}x that")
        md.insert(1, common.md_table(["realism", "standing pose", "seeds", "median err (deg, both IMUs)",
                                      "worst err (deg)", "IMU-only RMSE / true-mounting RMSE, median",
                                      "worst"], table) + "\n")
        clean = [r for r in mount_rows if r["realism"] == "clean"]
        if clean:
            errs = np.array([r["err_declared_deg"] for r in clean]).reshape(-1)
            ratio = max(r["imu_rmse_declared_cm"] / r["imu_rmse_true_cm"] for r in clean)
            section["targets"] += [common.target("mounting median (clean, declared pose)", float(np.median(errs)),
                                                 2.0, "deg", higher_is_better=False),
                                   common.target("mounting worst (clean, declared pose)", float(np.max(errs)), 4.0,
                                                 "deg", higher_is_better=False),
                                   common.target("IMU-only RMSE ratio worst (clean)", ratio, 1.10, "",
                                                 higher_is_better=False)]
        for realism in ("clean", "lab"):
            rs = [r for r in mount_rows if r["realism"] == realism]
            if rs:
                section["targets"].append(common.target(
                    f"IMU-only RMSE ratio worst ({realism}, standing pose from the camera)",
                    max(r["imu_rmse_camera_cm"] / r["imu_rmse_true_cm"] for r in rs), 1.10, "",
                    higher_is_better=False))
    if clock_rows:
        md.append("\n### Clocks: offsets in +-0.5 s, drifts in +-200 ppm, 60 s sessions (57 s walking)\n")
        table_at = len(md)
        table = []
        for realism in ("clean", "lab"):
            rs = [r for r in clock_rows if r["realism"] == realism]
            if not rs:
                continue
            for dev in ("camera", "reference"):
                off = [r[f"{dev}_offset_err_ms"] for r in rs]
                dr = [r[f"{dev}_drift_err_ppm"] for r in rs]
                conf = [r[f"{dev}_confidence"] for r in rs]
                z = np.array(dr) / np.array([r[f"{dev}_drift_sd_ppm"] for r in rs])
                table.append([realism, dev, len(rs), _stats(off), _stats(dr),
                              f"median {np.median([r[f'{dev}_drift_sd_ppm'] for r in rs]):.1f}",
                              f"{np.sqrt(np.mean(z ** 2)):.2f}", sum(r[f"{dev}_drift_applied"] for r in rs),
                              _stats([r[f"{dev}_time_err_ms"] for r in rs]), f"{min(conf):.2f}",
                              sum(r[f"{dev}_applied"] for r in rs)])
                section["figures"][f"{realism}_{dev}_offset_worst_ms"] = common.figure(np.max(np.abs(off)), "ms",
                                                                                      f"{realism} {dev} offset")
                section["figures"][f"{realism}_{dev}_drift_worst_ppm"] = common.figure(np.nanmax(np.abs(dr)), "ppm",
                                                                                      f"{realism} {dev} drift")
            for dev in ("camera", "reference"):
                if f"{dev}_rate_drift_err_ppm" in rs[0]:
                    md.append(f"- {realism} {dev}, before (window_signal \"rate\", axis_smooth_s 0, same draws): "
                              f"offset error "
                              f"{_stats([r[f'{dev}_rate_offset_err_ms'] for r in rs])} ms, drift error "
                              f"{_stats([r[f'{dev}_rate_drift_err_ppm'] for r in rs])} ppm, drift standard error "
                              f"median {np.median([r[f'{dev}_rate_drift_sd_ppm'] for r in rs]):.1f} ppm")
                    section["figures"][f"{realism}_{dev}_drift_worst_before_ppm"] = common.figure(
                        np.nanmax(np.abs([r[f"{dev}_rate_drift_err_ppm"] for r in rs])), "ppm",
                        f"{realism} {dev} drift, window_signal rate")
            ratio = [r["fusion_rmse_estimated_cm"] / r["fusion_rmse_true_cm"] for r in rs]
            none = [r["fusion_rmse_none_cm"] / r["fusion_rmse_true_cm"] for r in rs]
            section["figures"][f"{realism}_fusion_ratio_worst"] = common.figure(max(ratio), "", f"{realism} fusion")
            md.append(f"- {realism}: fusion knee/ankle RMSE with the estimated camera clock / with the true clock: "
                      f"median {np.median(ratio):.3f}, worst {max(ratio):.3f} (true clock median "
                      f"{np.median([r['fusion_rmse_true_cm'] for r in rs]):.2f} cm); without any correction "
                      f"median {np.median(none):.1f}x, worst {max(none):.1f}x")
        md.insert(table_at,
                  common.md_table(["realism", "device", "draws", "offset error (ms)", "fitted drift error (ppm)",
                                   "drift standard error (ppm)", "rms error / standard error", "drift applied",
                                   "worst time error over the recording (ms)", "lowest confidence", "applied"],
                                  table) + "\n")
        for name in ("offset", "drift"):
            worst = max(abs(r[f"{dev}_{name}_err_{'ms' if name == 'offset' else 'ppm'}"]) for r in clock_rows
                        for dev in ("camera", "reference"))
            section["targets"].append(common.target(f"clock {name} worst (all)", worst, 3.0 if name == "offset"
                                                    else 10.0, "ms" if name == "offset" else "ppm",
                                                    higher_is_better=False))
        section["targets"].append(common.target(
            "fusion RMSE ratio worst (all)", max(r["fusion_rmse_estimated_cm"] / r["fusion_rmse_true_cm"]
                                                 for r in clock_rows), 1.10, "", higher_is_better=False))
    md.append("\n### Targets\n")
    md += [f"- {t['name']}: {t['verdict']}" for t in section["targets"]]
    section["markdown"] = "\n".join(md)
    section["rows"] = {"mounting": mount_rows, "clocks": clock_rows}
    return section


def main() -> int:
    return common.script_main(run, "Mounting calibration and clock synchronisation (simulated)")


if __name__ == "__main__":
    sys.exit(main())

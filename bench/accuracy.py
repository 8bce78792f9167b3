"""Accuracy beside speed.

1. The pipeline (``legtrack.pipeline.track``, clean simulation, default preset) and the evaluation
   (``legtrack.evaluation.evaluate``) on simulated walking and running sessions: our
   fusion RMSE next to the paper's Tables 4, 5 (walk) and 9, 10 (run), and the IMU-only
   RMSE next to Tables 1 and 6.
2. Our IMU-only mode beside the same kinematic chain (``legtrack.fusion.chain``, the
   hip from the reference as the IMU-only mode does) driven by the off-the-shelf
   alternative a user would pick: VQF orientations, online (``vqf.VQF.updateBatch``) and
   offline (``vqf.offlineVQF``). The same evaluation scores all of them.

Run alone: ``.venv/bin/python bench/accuracy.py [--quick]``.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402
from common import guarded, md_table, new_section  # noqa: E402

import numpy as np  # noqa: E402

#: ``q_ned_enu``: maps East-North-Up vectors (VQF's earth frame) to North-East-Down.
Q_NED_ENU = np.array([0.0, np.sqrt(0.5), np.sqrt(0.5), 0.0])


def vqf_orientations(rec, offline: bool) -> np.ndarray:
    """``q_world_sensor`` (N, 4), NED, from VQF's 9D estimate of one IMU recording."""
    import vqf
    from legtrack.rotations import quat_mul
    ts = float(np.median(np.diff(rec.time_s)))
    gyr = np.ascontiguousarray(rec.gyr_rad_s, float)
    acc = np.ascontiguousarray(rec.acc_m_s2, float)
    mag = np.ascontiguousarray(rec.mag_uT, float)
    if offline:
        q_enu = vqf.offlineVQF(gyr, acc, mag, ts)["quat9D"]
    else:
        q_enu = vqf.VQF(ts).updateBatch(gyr, acc, mag)["quat9D"]
    return quat_mul(Q_NED_ENU, q_enu)


def chain_joints(session, q_world_thigh, q_world_shank, t) -> np.ndarray:
    """Joints (N, 3, 3) at ``t`` from the reference hip and the segment orientations,
    through ``legtrack.fusion.chain`` (what the IMU-only mode uses)."""
    from legtrack.fusion.chain import hip_from_reference, joint_positions
    cfg = session.config
    hip = hip_from_reference(session.reference, cfg.reference, t)
    return joint_positions(hip, q_world_thigh, q_world_shank, cfg.subject.thigh_length_m,
                           cfg.subject.shank_length_m)


def vqf_results(session, out_dir: Path) -> dict:
    """Write ``joints_vqf.csv`` / ``joints_offlinevqf.csv`` (+ orientations, run.json); timings."""
    from legtrack.io.results import write_joints_csv
    from legtrack.fusion.chain import interp_quats, q_world_segment_from_sensor
    out_dir.mkdir(parents=True, exist_ok=True)
    t = session.imu["thigh"].time_s
    timings, modes = {}, {}
    for mode, offline in (("vqf", False), ("offlinevqf", True)):
        t0 = time.perf_counter()
        q = {}
        for seg in ("thigh", "shank"):
            rec = session.imu[seg]
            q_ws = vqf_orientations(rec, offline)
            q_seg = q_world_segment_from_sensor(q_ws, np.asarray(session.config.imus[seg].q_segment_sensor, float))
            q[seg] = q_seg if np.array_equal(rec.time_s, t) else interp_quats(rec.time_s, q_seg, t)
        p = chain_joints(session, q["thigh"], q["shank"], t)
        timings[mode] = time.perf_counter() - t0
        write_joints_csv(out_dir / f"joints_{mode}.csv", t, p)
        rows = np.column_stack([t, q["thigh"], q["shank"]])
        from legtrack.io.csvio import write_numeric_csv
        from legtrack.evaluation.evaluate import ORIENTATION_COLUMNS
        write_numeric_csv(out_dir / f"orientations_{mode}.csv", ORIENTATION_COLUMNS, rows)
        modes[mode] = {"hip_source": "reference"}
    (out_dir / "run.json").write_text(json.dumps({"modes": modes, "note": "bench/accuracy.py: VQF + chain"}))
    return timings


def _cell(ours, paper) -> str:
    o = "n/a" if ours is None or not np.isfinite(ours) else f"{ours:.1f}"
    return o if paper is None else f"{o} ({paper:.1f})"


def one_experiment(section: dict, workdir: Path, scenario: str, duration_s: float, seed: int = 11) -> None:
    from legtrack.evaluation import evaluate
    from legtrack.evaluation.paper_tables import TABLES
    from legtrack.io import read_session
    from legtrack.pipeline import track
    t0 = time.perf_counter()
    sdir = common.simulate(workdir, scenario, duration_s, render_video=True, seed=seed)
    t_sim = time.perf_counter() - t0
    out = workdir / f"acc_{scenario}"
    t0 = time.perf_counter()
    track(sdir, out, modes=("imu", "camera", "fusion"), preset="default", progress=False)
    t_track = time.perf_counter() - t0
    res = evaluate(sdir, out, experiment=scenario)
    session = read_session(sdir)
    alt = guarded(section, f"VQF + kinematic chain ({scenario})", lambda: vqf_results(session, workdir / f"acc_{scenario}_vqf"))
    res_alt = evaluate(sdir, workdir / f"acc_{scenario}_vqf", experiment=scenario) if alt is not None else None
    pos = res.position["all"]
    tab2d, tabd, tabimu = (TABLES[4], TABLES[5], TABLES[1]) if scenario == "walk" else (TABLES[9], TABLES[10], TABLES[6])
    n2d, nd, nimu = (4, 5, 1) if scenario == "walk" else (9, 10, 6)
    figs = section["figures"]
    rows = []
    for j in ("knee", "ankle", "overall"):
        s = pos["fusion"]["overall"] if j == "overall" else pos["fusion"]["joints"][j]
        p2, pd = tab2d["rows"][j], tabd["rows"][j]
        rows.append([j.capitalize(), _cell(s["X"], p2["X"]), _cell(s["Z"], p2["Z"]), _cell(s["xz"], p2["norm"]),
                     _cell(s["Y"], pd["Y"])])
        for k in ("X", "Z", "xz", "Y"):
            figs[f"{scenario}/fusion/{j}/{k}"] = common.figure(s[k], "cm", f"{scenario} fusion {j} RMSE {k}")
    md = [f"### {scenario.capitalize()} ({duration_s:g} s simulated, clean simulation, default preset; simulate {t_sim:.0f} s, "
          f"track {t_track:.1f} s)", "",
          f"Fusion RMSE, cm, along the camera's axes; cells: ours (paper Table {n2d} for X, Z, sqrt(X²+Z²); "
          f"Table {nd} for the depth Y).", "",
          md_table(["joint", "X", "Z", "sqrt(X²+Z²)", "depth Y"], rows), ""]
    # IMU-only vs VQF chains (3D norm and per axis)
    rows = []
    cand = [("legtrack imu (gradient descent + chain)", pos.get("imu"))]
    if res_alt is not None:
        pa = res_alt.position["all"]
        cand += [("vqf.VQF online + chain", pa.get("vqf")), ("vqf.offlineVQF + chain", pa.get("offlinevqf"))]
    for name, m in cand:
        if m is None:
            continue
        r = [name]
        for j in ("knee", "ankle", "overall"):
            s = m["overall"] if j == "overall" else m["joints"][j]
            r.append(_cell(s["norm"], tabimu["rows"][j]["norm"] if name.startswith("legtrack") else None))
            figs[f"{scenario}/imu_only/{name}/{j}/norm"] = common.figure(s["norm"], "cm", f"{scenario} {name} {j} 3D RMSE")
        rows.append(r)
    md += [f"IMU-only, 3D RMSE sqrt(X²+Y²+Z²), cm, hip from the reference; our row: ours (paper Table {nimu}).", "",
           md_table(["IMU-only", "knee", "ankle", "overall (knee+ankle)"], rows), ""]
    if res_alt is not None:
        ang, ang_ours = res_alt.angles["all"], res.angles["all"].get("imu", {})
        arows = [["legtrack imu"] + [f"{ang_ours.get(k, {}).get('rmse', float('nan')):.1f}"
                                     for k in ("hip_flexion_deg", "knee_flexion_deg")]]
        for mode, name in (("vqf", "vqf.VQF online"), ("offlinevqf", "vqf.offlineVQF")):
            arows.append([name] + [f"{ang.get(mode, {}).get(k, {}).get('rmse', float('nan')):.1f}"
                                   for k in ("hip_flexion_deg", "knee_flexion_deg")])
        md += ["Joint-angle RMSE of the same runs, degrees:", "",
               md_table(["", "hip flexion", "knee flexion"], arows), ""]
        md.append(f"(VQF + chain compute time: online {alt['vqf']:.2f} s, offline {alt['offlinevqf']:.2f} s "
                  f"for both IMUs.)")
    section["markdown"] += "\n".join(md) + "\n\n"


def run(quick: bool, workdir: Path) -> dict:
    section = new_section("accuracy", "4. Accuracy beside speed")
    section["notes"].append("Simulated, clean sessions are not the paper's lab recordings (no skin motion beyond "
                            "a few mm, known lengths and mountings, an ideal camera model): our numbers say "
                            "whether the pipeline works and how it ranks against the alternatives, not that "
                            "the paper's figures are reproduced. All RMSE over the whole session, as the paper's "
                            "tables.")
    duration = 2.0 if quick else 20.0
    for scenario in ("walk",) if quick else ("walk", "run"):  # quick: the same code on one session
        # quick: the walk is the stages' session (same arguments), simulated once per run_all
        guarded(section, f"pipeline + evaluation on a simulated {scenario} session",
                lambda s=scenario: one_experiment(section, workdir, s, duration, seed=1 if quick else 11))
    return section


if __name__ == "__main__":
    raise SystemExit(common.script_main(run, "4. Accuracy beside speed"))

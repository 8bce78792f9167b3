"""The real-recordings walk-through over several simulated sessions (not part of run_all).

    .venv/bin/python bench/real_recordings.py [--seeds 7,11,21] [--duration 20] [--json out.json]

Each seed: a walking session with both IMUs' mountings drawn over all rotations, the
webcam's clock 137 ms late and 80 ppm fast and Vicon's 250 ms ahead and 40 ppm slow, is
exported in the vendors' formats (``legtrack.simulate.export_vendor``), imported with
``legtrack import xsens`` (nothing declared: no mountings, clocks unknown), calibrated with
``legtrack calibrate mounting``, tracked (clocks estimated) and evaluated. The same session
with its true mountings and clocks written is tracked directly. Printed: the fusion and
IMU-only knee / ankle 3D RMSE (cm, whole trial, reference aligned) of both, and their ratio.
"""
from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from dataclasses import replace
from pathlib import Path


def _rmse(session, results) -> dict:
    from legtrack.evaluation import evaluate
    r = evaluate(session, results)
    return {m: {j: r.position["all"][m]["joints"][j]["norm"] for j in ("knee", "ankle")} for m in ("imu", "fusion")}


def one(seed: int, duration_s: float, work: Path) -> dict:
    from legtrack.cli.main import main
    from legtrack.io import read_session_config, write_session_config
    from legtrack.pipeline import track
    from legtrack.simulate import export_vendor, read_truth, simulate_session
    sim = simulate_session(work / "sim", scenario="walk", seed=seed, duration_s=duration_s, mounting="random",
                           camera_clock_offset_s=0.137, camera_clock_drift_ppm=80.0, reference_clock_offset_s=0.25,
                           reference_clock_drift_ppm=-40.0, clock_declared=True, variety="fixed")
    w = export_vendor(sim, work / "lab")
    out = work / "walk01"
    code = main(["import", "xsens", *w["xsens"].values(), "--thigh", w["device_ids"][0], "--shank",
                 w["device_ids"][1], "--template", w["lab_notes"], "--video", w["video"], "--frames", w["frames"],
                 "--reference", w["nexus"], "--labels", w["labels"], "--reference-up", "z",
                 "--reference-heading-deg", repr(w["reference_heading_deg"]), "--out", str(out), "--quiet"])
    assert code == 0, code
    assert main(["calibrate", "mounting", str(out)]) == 0
    track(out, work / "res_walk", modes=("imu", "fusion"), progress=False)
    direct = work / "direct"
    shutil.copytree(sim, direct)
    cfg, truth = read_session_config(direct), read_truth(direct)
    imus = {s: replace(cfg.imus[s], q_segment_sensor=getattr(truth, f"q_segment_sensor_{s}")) for s in cfg.imus}
    write_session_config(direct, replace(cfg, imus=imus))
    track(direct, work / "res_direct", modes=("imu", "fusion"), progress=False)
    run = json.loads((work / "res_walk" / "run.json").read_text())
    return {"seed": seed, "direct": _rmse(direct, work / "res_direct"), "walk": _rmse(out, work / "res_walk"),
            "clocks": {d: {k: run["clocks"][d].get(k) for k in ("offset_s", "drift_ppm", "drift_fit_ppm",
                                                                 "drift_sd_ppm", "drift_applied", "confidence")}
                       for d in ("camera", "reference")}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="7,11,21")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    rows = []
    for seed in (int(s) for s in args.seeds.split(",")):
        with tempfile.TemporaryDirectory() as d:
            r = one(seed, args.duration, Path(d))
        rows.append(r)
        f = " | ".join(f"{m} {j} {r['direct'][m][j]:.2f} -> {r['walk'][m][j]:.2f} "
                       f"({r['walk'][m][j] / r['direct'][m][j]:.2f}x)"
                       for m in ("fusion", "imu") for j in ("knee", "ankle"))
        print(f"seed {seed}: {f}; camera clock {r['clocks']['camera']}, reference clock {r['clocks']['reference']}",
              flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Bench: the overground hip drift without the camera, term by term.

The bridge's hip drift at the end of a gap that runs to the end of the recording, split
into the part along the true walking direction (the distance: the stride length) and the
part across it (the walking direction), with the stance gain of the pendulum as
calibrated before the gap (``HipGapParams.calibrate_step``) and the ratio of the bridged
distance to the true one. Sessions:

- ``--realism clean|lab``: ``bench/gait_hip.py``'s overground design (markers lost 7-17 s,
  18 s, speeds spread over 0.8-1.6 m/s, seeds ``--first-seed`` ..), camera measurements
  synthesised; ``--sim KEY=VALUE`` overrides a simulator parameter of the preset (e.g.
  ``stride_amp_cv=0`` or ``length_error_m=0``: which lab term makes the drift);
- ``--cached NAME ...``: sessions of ``bench/validation.py``'s cache (``family/name``,
  e.g. ``validation/walk-lab-914``), tracked from their video as ``legtrack track`` does.

Each session is reported with the current bridge and with the stance pendulum
(``stride_length_from_camera=False``).

Run: ``PYTHONPATH=src python bench/gait_hip_drift.py --realism lab --first-seed 11 --seeds 10``
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def decompose(session, result, truth, params=None) -> list:
    """Per bridged gap of at least 1 m walked: drift max / end (% of the distance), its end
    along / across the true walking direction (%), the bridged / true distance, the heading
    of the bridged displacement against the true one (deg) and the stance gain."""
    import legtrack.kinematics.hip_gap as hg
    gains = []
    orig = hg._stance_gain

    def rec(*a, **k):
        g = orig(*a, **k)
        gains.append(g)
        return g
    hg._stance_gain = rec
    try:
        br = hg.bridge_fusion(session, result, params)
    finally:
        hg._stance_gain = orig
    t = result.time_s
    pt = truth.interp("p_world_joints_m", t)[:, 0]
    out = []
    for a, b, m in br["gaps"]:
        i = np.flatnonzero((t >= a) & (t <= b))
        if i.shape[0] < 2:
            continue
        dvec = pt[i[-1], :2] - pt[i[0], :2]
        dist = float(np.linalg.norm(dvec))
        if dist < 1.0:
            continue
        u = dvec / dist
        n = np.array([-u[1], u[0]])
        e = br["p_world_joints_m"][i, 0, :2] - pt[i, :2]
        d = np.linalg.norm(e, axis=1)
        bd = br["p_world_joints_m"][i[-1], 0, :2] - br["p_world_joints_m"][i[0], 0, :2]
        out.append({"start_s": float(a), "end_s": float(b), "method": m, "distance_m": dist,
                    "drift_max_percent": 100 * float(d.max()) / dist, "drift_end_percent": 100 * float(d[-1]) / dist,
                    "along_end_percent": 100 * float(e[-1] @ u) / dist, "across_end_percent": 100 * float(e[-1] @ n) / dist,
                    "distance_ratio": float(np.linalg.norm(bd)) / dist,
                    "direction_error_deg": float(np.degrees(np.angle(np.exp(1j * (np.arctan2(bd[1], bd[0])
                                                                                   - np.arctan2(u[1], u[0])))))),
                    "stance_gain": gains[-1] if gains else None})
    return out


def _overground(seed, tmp, realism, v, sim):
    import gait_hip
    from legtrack.simulate import simulate_session
    out = simulate_session(Path(tmp) / f"over{seed}", "walk", seed=seed, duration_s=18.0, realism=realism,
                           render_video=False, marker_loss_s=((7.0, 17.0),), overground_speed_m_s=v,
                           camera_distance_m=4.0, fx_px=300.0, fy_px=300.0, camera_look_ahead_m=3.0,
                           distortion=(0.0, 0.0, 0.0, 0.0, 0.0), variety="fixed", **sim)
    tr, s, res = gait_hip._fusion(out, seed)
    return s, res, tr


def _cached(name, tmp):
    import legtrack.pipeline as pl
    import validation
    from legtrack.io import read_session
    from legtrack.simulate import read_truth
    root = validation.cache_root(validation.default_cache(), "wide", validation.DURATION_S)
    path = root / name
    got = {}
    orig = pl.bridge_fusion

    def keep(session, res, **kw):
        got["res"] = res
        return orig(session, res, **kw)
    pl.bridge_fusion = keep
    try:
        pl.track(path, Path(tmp) / name.replace("/", "_"), modes=("imu", "fusion"), progress=False)
    finally:
        pl.bridge_fusion = orig
    return read_session(path), got["res"], read_truth(path)


def main(argv=None) -> int:
    from legtrack.kinematics.hip_gap import HipGapParams
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--realism", default="lab", choices=("clean", "lab"))
    ap.add_argument("--first-seed", type=int, default=11)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--sim", action="append", default=[], help="KEY=VALUE simulator override (repeatable)")
    ap.add_argument("--cached", nargs="*", default=None, help="validation cache sessions (family/name) instead")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    sim = {k: float(v) for k, v in (x.split("=", 1) for x in a.sim)}
    variants = {"cadence": HipGapParams(), "pendulum": HipGapParams(stride_length_from_camera=False)}
    rows = []
    warnings.simplefilter("ignore")
    with tempfile.TemporaryDirectory() as tmp:
        if a.cached:
            runs = [(name, lambda name=name: _cached(name, tmp)) for name in a.cached]
        else:
            seeds = list(range(a.first_seed, a.first_seed + a.seeds))
            speeds = np.linspace(0.8, 1.6, len(seeds)) if len(seeds) > 1 else np.array([1.2])
            runs = [(f"{a.realism}-{s} {v:.2f} m/s", lambda s=s, v=v: _overground(s, tmp, a.realism, float(v), sim))
                    for s, v in zip(seeds, speeds)]
        for label, make in runs:
            s, res, tr = make()
            for vname, params in variants.items():
                for g in decompose(s, res, tr, params):
                    rows.append({"session": label, "variant": vname, **g})
                    print(f"{label:>24s} {vname:8s} {g['distance_m']:5.1f} m  max {g['drift_max_percent']:5.2f} %  "
                          f"end {g['drift_end_percent']:5.2f} %  along {g['along_end_percent']:+6.2f} %  across "
                          f"{g['across_end_percent']:+6.2f} %  direction {g['direction_error_deg']:+5.1f} deg  distance "
                          f"x{g['distance_ratio']:.3f}  gain {g['stance_gain']}", flush=True)
    summary = {}
    for vname in variants:
        r = [x for x in rows if x["variant"] == vname]
        if r:
            summary[vname] = {k: {"median": float(np.median([abs(x[k]) for x in r])), "max": float(np.max([abs(x[k]) for x in r]))}
                              for k in ("drift_max_percent", "along_end_percent", "across_end_percent")}
            print(vname, json.dumps({k: {q: round(w, 2) for q, w in v.items()} for k, v in summary[vname].items()}))
    if a.out:
        Path(a.out).write_text(json.dumps({"args": vars(a), "rows": rows, "summary": summary}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
    sys.exit(main())

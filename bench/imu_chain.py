"""IMU-only orientation on simulated sessions: ours against VQF, per sensor and through the leg chain.

Usage (from the repository root)::

    .venv/bin/python bench/imu_chain.py --seeds 900-923 [--mounting random] [--out bench/imu_chain_results]
    .venv/bin/python bench/imu_chain.py --seeds 100-111 --quick          # a tuning look (seeds 100-149 only)

Each seed draws one session with ``legtrack.simulate.simulate_session`` (no video): seed ``s`` is
a walk when even and a run when odd, ``clean`` when ``(s // 2)`` is even and ``lab`` otherwise
(``lab``: floor magnetic disturbance 3 uT at the shank, larger gyro biases, scale errors, skin
artefact), the IMU mountings drawn over all rotations (``--mounting random``, the default here)
so that no sensor axis is special. ``--variety wide`` is passed on when the simulator has it.
Parameters are chosen on seeds 100-149 only; seeds 900-923 are the held-out family.

Every orientation method runs on each IMU file alone (its samples and the session's earth
field, nothing else) and is scored against the simulator's true sensor orientation
(``truth.q_world_sensor_*``: total, heading and inclination RMSE over the whole session, BROAD's
metrics). The leg chain is the IMU-only mode's (:mod:`legtrack.fusion.chain`): the true hip and
lengths, ``q_world_segment = q_world_sensor conj(q_segment_sensor)`` with the true mounting, so
the chain's error is the orientation's alone; ``truth`` (the chain driven by the true sensor
orientations) is the floor that the skin artefact leaves. Methods:

- ``split``: ``legtrack.orientation.estimate_orientation(method="split")`` (the default);
- ``ekf``: the single-IMU EKF on the split filter's quaternion (``method="ekf"``);
- ``ekf_gd``: the EKF with the gradient-descent step (``ekf_measurement="gd"``);
- ``vqf``: ``vqf.VQF(Ts).updateBatch(...)["quat9D"]`` (online, default parameters) on the
  simulator's instantaneous gyro samples (VQF integrates each interval with the rate at its end:
  on instantaneous samples half a sample ahead);
- ``vqf_mean``: the same on ``(g_{k-1} + g_k) / 2`` (the interval's mean rate, the samples VQF's
  rule expects; the first sample as it is);
- ``vqf_offline``: ``vqf.offlineVQF`` (acausal, for reference);
- ``imu_mode`` / ``imu_mode_gd`` (``--mounting nominal`` only): the whole IMU-only mode,
  ``legtrack.fusion.run_fusion(session, None, "imu")`` with the default parameters (measurement 1
  = the split filter's quaternion) or ``FusionParams(imu_orientation="gd")`` (the paper's
  gradient-descent step): both IMUs, the knee constraint, the WRITTEN mountings (in ``lab``
  misaligned by about 5 deg) and lengths, the hip from the reference; scored on the joints only.

Writes ``<out>.md`` and ``<out>.json``: per session and as median / worst per method, scenario
and realism.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".numba_cache"))
if str(ROOT / "src") not in sys.path:
    sys.path.insert(0, str(ROOT / "src"))

from legtrack.fusion.chain import interp_quats, joint_positions, q_world_segment_from_sensor  # noqa: E402
from legtrack.imu.metrics import orientation_errors_rad  # noqa: E402
from legtrack.orientation import estimate_orientation  # noqa: E402
from legtrack.rotations import quat_mul  # noqa: E402

#: ``q_ned_enu``: maps East-North-Up vectors (VQF's earth frame) to North-East-Down.
Q_NED_ENU = np.array([0.0, np.sqrt(0.5), np.sqrt(0.5), 0.0])
SEGMENTS = ("thigh", "shank")
METHODS = ("split", "ekf", "ekf_gd", "vqf", "vqf_mean", "vqf_offline", "imu_mode", "imu_mode_gd")
#: Seeds the parameters may be chosen on; the held-out family.
TUNING_SEEDS = range(100, 150)
VALIDATION_SEEDS = range(900, 924)


def session_kind(seed: int) -> tuple[str, str]:
    """``(scenario, realism)`` of a seed (see the module notes)."""
    return ("walk" if seed % 2 == 0 else "run"), ("clean" if (seed // 2) % 2 == 0 else "lab")


def simulate(out_dir: Path, seed: int, duration_s: float | None, mounting: str, variety: str | None) -> Path:
    from legtrack.simulate import simulate_session
    scenario, realism = session_kind(seed)
    if (out_dir / f"s{seed}" / "truth.npz").is_file():     # a --workdir of an earlier run
        return out_dir / f"s{seed}"
    kw = {"mounting": mounting}
    if variety is not None:
        kw["variety"] = variety
    return simulate_session(out_dir / f"s{seed}", scenario=scenario, seed=seed, duration_s=duration_s,
                            realism=realism, render_video=False, **kw)


def orientation(method: str, rec, field, gravity) -> np.ndarray:
    """``q_world_sensor`` (N, 4), NED, of one IMU recording."""
    t, g, a, m = rec.time_s, rec.gyr_rad_s, rec.acc_m_s2, rec.mag_uT
    if method in ("split", "ekf"):
        return estimate_orientation(t, g, a, m, field, gravity, method=method)
    if method == "ekf_gd":
        return estimate_orientation(t, g, a, m, field, gravity, method="ekf", ekf_measurement="gd")
    import vqf
    ts = float(np.median(np.diff(t)))
    g, a, m = (np.ascontiguousarray(x, float) for x in (g, a, m))
    if method == "vqf":
        q = vqf.VQF(ts).updateBatch(g, a, m)["quat9D"]
    elif method == "vqf_mean":
        gm = g.copy()
        gm[1:] = 0.5 * (g[1:] + g[:-1])
        q = vqf.VQF(ts).updateBatch(np.ascontiguousarray(gm), a, m)["quat9D"]
    elif method == "vqf_offline":
        q = vqf.offlineVQF(g, a, m, ts)["quat9D"]
    else:
        raise ValueError(method)
    return quat_mul(Q_NED_ENU, q)


def _rms(x) -> float:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def score_session(sdir: Path, methods) -> dict:
    from legtrack.io import read_session
    from legtrack.simulate import read_truth
    session = read_session(sdir)
    truth = read_truth(sdir)
    cfg = session.config
    field = np.asarray(cfg.world.magnetic_field_uT, float)
    gravity = float(cfg.world.gravity_m_s2)
    t = session.imu["thigh"].time_s
    hip = truth.interp("p_world_joints_m", t)[:, 0]
    joints_true = truth.interp("p_world_joints_m", t)
    q_true = {s: truth.interp(f"q_world_sensor_{s}", session.imu[s].time_s) for s in SEGMENTS}
    q_mount = {s: np.asarray(getattr(truth, f"q_segment_sensor_{s}"), float) for s in SEGMENTS}
    out = {"scenario": truth.scenario, "realism": truth.realism, "seed": int(truth.seed),
           "duration_s": float(t[-1] - t[0]), "methods": {}}
    for method in ("truth",) + tuple(methods):
        t0 = time.perf_counter()
        if method.startswith("imu_mode"):
            import warnings
            from legtrack.fusion import FusionParams, run_fusion
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                r = run_fusion(session, None, "imu", FusionParams(imu_orientation="gd") if method == "imu_mode_gd"
                               else None)
            err = np.linalg.norm(r.p_world_joints_m - truth.interp("p_world_joints_m", r.time_s), axis=-1)
            out["methods"][method] = {"compute_s": time.perf_counter() - t0, "knee_cm": 100 * _rms(err[:, 1]),
                                      "ankle_cm": 100 * _rms(err[:, 2])}
            continue
        q_ws = {s: q_true[s] if method == "truth" else orientation(method, session.imu[s], field, gravity)
                for s in SEGMENTS}
        dt_s = time.perf_counter() - t0
        res = {"compute_s": dt_s}
        q_seg = {}
        for s in SEGMENTS:
            rec_t = session.imu[s].time_s
            if method != "truth":
                tot, hd, inc = orientation_errors_rad(q_ws[s], q_true[s])
                res[f"{s}_total_deg"] = float(np.degrees(_rms(tot)))
                res[f"{s}_heading_deg"] = float(np.degrees(_rms(hd)))
                res[f"{s}_inclination_deg"] = float(np.degrees(_rms(inc)))
            qs = q_world_segment_from_sensor(q_ws[s], q_mount[s])
            q_seg[s] = qs if np.array_equal(rec_t, t) else interp_quats(rec_t, qs, t)
        p = joint_positions(hip, q_seg["thigh"], q_seg["shank"], truth.thigh_length_m, truth.shank_length_m)
        err = np.linalg.norm(p - joints_true, axis=-1)
        res["knee_cm"] = 100 * _rms(err[:, 1])
        res["ankle_cm"] = 100 * _rms(err[:, 2])
        out["methods"][method] = res
    return out


def parse_seeds(spec: str) -> list[int]:
    seeds = []
    for part in spec.split(","):
        if "-" in part:
            a, b = part.split("-")
            seeds += list(range(int(a), int(b) + 1))
        elif part:
            seeds.append(int(part))
    return seeds


KEYS = ("knee_cm", "ankle_cm", "thigh_total_deg", "shank_total_deg", "thigh_heading_deg", "shank_heading_deg",
        "thigh_inclination_deg", "shank_inclination_deg")


def summarise(sessions: list[dict], methods) -> dict:
    groups = {"all": sessions}
    for sc in ("walk", "run"):
        for re in ("clean", "lab"):
            g = [s for s in sessions if s["scenario"] == sc and s["realism"] == re]
            if g:
                groups[f"{sc} {re}"] = g
    out = {}
    for gname, g in groups.items():
        out[gname] = {"n": len(g)}
        for m in ("truth",) + tuple(methods):
            d = {}
            for k in KEYS:
                v = [s["methods"][m].get(k, np.nan) for s in g]
                if np.all(np.isnan(v)):
                    continue
                d[k] = {"median": float(np.nanmedian(v)), "worst": float(np.nanmax(v)), "mean": float(np.nanmean(v))}
            out[gname][m] = d
        # per-session comparison with VQF online (on the samples as they are, and on interval means)
        for ref in ("vqf", "vqf_mean"):
            if ref not in methods:
                continue
            for m in methods:
                if m.startswith("vqf") or m not in sessions[0]["methods"]:
                    continue
                wins = [all(s["methods"][m][k] <= s["methods"][ref][k] + 1e-9 for k in ("knee_cm", "ankle_cm"))
                        for s in g]
                out[gname][f"{m}_not_worse_than_{ref}"] = f"{sum(wins)}/{len(wins)}"
    return out


def render(sessions, summary, methods, argv) -> str:
    md = ["# IMU-only orientation on simulated sessions: ours against VQF", "",
          f"`python bench/imu_chain.py {' '.join(argv)}` ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())})", "",
          "Knee / ankle: 3D RMSE (cm) of the leg chain with the true hip, lengths and mountings driven by each "
          "method's sensor orientations; orientation: total RMSE (deg) of the thigh / shank sensor against the "
          "truth. `truth`: the chain driven by the true sensor orientations (the skin-artefact floor).", ""]
    cols = ("truth",) + tuple(methods)
    md += ["## Median / worst per group", "",
           "| group (n) | " + " | ".join(cols) + " |", "|" + "---|" * (len(cols) + 1)]
    for g, d in summary.items():
        def cell(m):
            s = d[m]
            kn, an = s["knee_cm"], s["ankle_cm"]
            c = f"{kn['median']:.2f} / {an['median']:.2f} (worst {kn['worst']:.2f} / {an['worst']:.2f}; mean {kn['mean']:.2f} / {an['mean']:.2f})"
            if "thigh_total_deg" in s:
                c += f"; {s['thigh_total_deg']['median']:.2f} / {s['shank_total_deg']['median']:.2f} deg"
            return c
        md.append(f"| {g} ({d['n']}) | " + " | ".join(cell(m) for m in cols) + " |")
    md += [""]
    for g, d in summary.items():
        for ref, what in (("vqf", "VQF online"), ("vqf_mean", "VQF online on interval means")):
            tag = f"_not_worse_than_{ref}"
            wins = [f"{k[:-len(tag)]} {v}" for k, v in d.items() if k.endswith(tag)]
            if wins:
                md.append(f"- {g}: knee and ankle not worse than {what} (`{ref}`) in " + ", ".join(wins) + " sessions")
    md += ["", "## Per session: knee / ankle cm; thigh / shank total deg", "",
           "| seed | kind | " + " | ".join(cols) + " |", "|" + "---|" * (len(cols) + 2)]
    for s in sessions:
        cells = []
        for m in cols:
            r = s["methods"][m]
            c = f"{r['knee_cm']:.2f} / {r['ankle_cm']:.2f}"
            if "thigh_total_deg" in r:
                c += f"; {r['thigh_total_deg']:.2f} / {r['shank_total_deg']:.2f}"
            cells.append(c)
        md.append(f"| {s['seed']} | {s['scenario']} {s['realism']} | " + " | ".join(cells) + " |")
    return "\n".join(md) + "\n"


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="900-923", help="seeds, e.g. 900-923 or 100,101 (default 900-923)")
    ap.add_argument("--mounting", choices=("nominal", "random"), default="random")
    ap.add_argument("--variety", default=None, help="passed to the simulator (e.g. wide) when it has the option")
    ap.add_argument("--duration", type=float, default=None, help="session length, s (default: the scenario's)")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--quick", action="store_true", help="10 s sessions")
    ap.add_argument("--out", default=str(ROOT / "bench" / "imu_chain_results"), help="output stem (.md, .json)")
    ap.add_argument("--workdir", default=None, help="where the sessions are written (default: a temporary folder)")
    args = ap.parse_args(argv)
    methods = tuple(m for m in args.methods.split(",") if m)
    if args.mounting == "random":
        methods = tuple(m for m in methods if not m.startswith("imu_mode"))   # needs the written mountings
    bad = [m for m in methods if m not in METHODS]
    if bad:
        print(f"imu_chain: unknown method(s) {', '.join(bad)}", file=sys.stderr)
        return 2
    seeds = parse_seeds(args.seeds)
    duration = 10.0 if args.quick else args.duration
    sessions = []
    with tempfile.TemporaryDirectory(prefix="imu_chain_") as tmp:
        work = Path(args.workdir) if args.workdir else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        for seed in seeds:
            sdir = simulate(work, seed, duration, args.mounting, args.variety)
            s = score_session(sdir, methods)
            sessions.append(s)
            print(f"seed {seed} {s['scenario']} {s['realism']}: " + "  ".join(
                f"{m} {r['knee_cm']:.2f}/{r['ankle_cm']:.2f}" for m, r in s["methods"].items()), flush=True)
    summary = summarise(sessions, methods)
    text = render(sessions, summary, methods, argv)
    print(text)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    _atomic_write(out.with_suffix(".md"), text)
    _atomic_write(out.with_suffix(".json"), json.dumps({"argv": argv, "sessions": sessions, "summary": summary},
                                                       indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Bench: the hip through 10 s of marker loss and the shank-gyroscope gait events.

Over ``--seeds`` simulated sessions each (camera measurements synthesised from the truth,
no rendering: the markers are hidden by the simulator's marker loss and by the field of
view exactly as in the video):

- walking in place, 34 s, markers lost 12-22 s: knee and ankle 3D RMSE inside the gap
  (target <= 5 cm), and the error 1-1.5 s after the return against the session's normal
  error (RMSE with the camera before the gap; target <= 1.2x), and the same ratio on the same
  session simulated without the marker loss (the control: the window's own spread); and
  the paired figure: the distance between the tracks with and without the loss 1-1.5 s
  after the return over the no-loss session's normal error (target <= sqrt(1.2^2 - 1) =
  0.66, docs/gait.md "After the return");
- overground walking at speeds spread evenly over 0.8-1.6 m/s, markers lost 7-17 s (the subject
  then walks out of the wide-angle view: no far anchor, the propagation is causal): hip
  horizontal drift, max over the gap / distance walked in it (target <= 5 %);
- gait events on walking in place, overground walking and running (clean and lab):
  median |timing error| of initial contact and toe-off (target <= 20 ms), missed and
  extra events; standing: no event, no stance.

- in place, each session is also tracked with the camera-return widening off
  (``camera_return_rotation_rate_rad_s = 0``, docs/model.md "The camera's return"; ``widening_off``
  in the results, ``--no-compare`` skips it); ``--scenario run`` runs in place instead of walking;

- ``--only rendered`` (slow, about a minute per session): walking in place, 22 s, markers
  lost 6-16 s, the video rendered and tracked by ``legtrack.pipeline.track`` (fusion mode,
  the bridge included), ``joints_fusion.csv`` scored (``--rendered-seeds`` sessions).

Run: ``PYTHONPATH=src python bench/gait_hip.py --seeds 10 --out bench/gait_hip_results.json``;
``... --seeds 4 --only rendered --out bench/gait_hip_results_rendered.json``
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _fusion(path, seed, params=None):
    from legtrack.fusion import FusionGeometry, run_fusion
    from legtrack.io import read_session
    from legtrack.simulate import read_truth, synthesize_camera_joints
    tr, s = read_truth(path), read_session(path)
    cj = synthesize_camera_joints(tr, seed=seed)
    c = tr.camera
    geo = dataclasses.replace(FusionGeometry.from_session(s), q_world_camera=c.q_world_camera,
                              p_world_camera_m=c.p_world_camera_m)
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_fusion(s, cj, mode="fusion", geometry=geo, params=params)
    return tr, s, res


def _rmse(e):
    return np.sqrt(np.nanmean(e ** 2, axis=0))


#: The paired target: an excess independent of the session's normal error ``n`` makes the
#: error ``sqrt(n^2 + x^2)``, within 1.2x of ``n`` when ``x <= sqrt(1.2^2 - 1) n``.
PAIRED_EXCESS_MAX = float(np.sqrt(1.2 ** 2 - 1.0))


def _paired(t, p_loss, p_noloss, p_true, t_moving_s, t_return_s, windows_s=(1.0, 1.5, 2.0, 2.5, 3.0)):
    """The loss's own error after the return, paired with the same session tracked without
    the loss (the same IMU samples and camera noise: docs/gait.md, "After the return").

    ``excess_cm`` (3,) per joint: RMS over [t_return + 1, t_return + 1.5) s of the distance
    between the two tracks (what the loss changed, free of the window's own spread);
    ``normal_no_loss_cm`` the no-loss track's RMSE over the whole moving part (from
    ``t_moving_s``); ``paired_excess_ratio`` their quotient (target <= PAIRED_EXCESS_MAX);
    ``excess_windows_cm`` (W, 3) the same excess over the 0.5 s windows from 0.5 s to 3 s."""
    d = np.linalg.norm(p_loss - p_noloss, axis=-1) * 100
    e_c = np.linalg.norm(p_noloss - p_true, axis=-1) * 100
    normal = _rmse(e_c[t >= t_moving_s])
    w = (t >= t_return_s + 1.0) & (t < t_return_s + 1.5)
    exc = _rmse(d[w])
    wins = [_rmse(d[(t >= t_return_s + a - 0.5) & (t < t_return_s + a)]).tolist() for a in windows_s]
    return {"excess_cm": exc.tolist(), "normal_no_loss_cm": normal.tolist(),
            "paired_excess_ratio": (exc / normal).tolist(), "excess_windows_cm": wins,
            "excess_windows_end_s": list(windows_s)}


def inplace(seed, tmp, realism, compare_off=True, scenario="walk", compare_return_offset=False):
    """Walking in place through 10 s of marker loss (module docstring); with ``compare_off``
    also the figures after the return with the camera-return widening off
    (``camera_return_rotation_rate_rad_s = 0``, docs/model.md), in ``"widening_off"``."""
    from legtrack.fusion import FusionParams
    from legtrack.kinematics.hip_gap import bridge_fusion
    from legtrack.simulate import simulate_session
    g0, g1 = 12.0, 22.0
    out = simulate_session(Path(tmp) / f"inplace{scenario}{seed}", scenario, seed=seed, duration_s=34.0,
                           realism=realism, render_video=False, marker_loss_s=((g0, g1),), variety="fixed")
    # control: the same session (same seed: the same IMU samples and camera noise) without the marker loss
    out_c = simulate_session(Path(tmp) / f"inplace{scenario}{seed}_nogap", scenario, seed=seed, duration_s=34.0,
                             realism=realism, render_video=False, variety="fixed")
    variants = {"": None}
    if compare_off:
        variants["widening_off"] = FusionParams(camera_return_rotation_rate_rad_s=0.0)
    if compare_return_offset:
        variants["return_offset_off"] = FusionParams(camera_lost_return_offset=False)
    rows = {}
    for name, params in variants.items():
        tr, s, res = _fusion(out, seed, params)
        br = bridge_fusion(s, res)
        t = res.time_s
        pt = tr.interp("p_world_joints_m", t)
        e = np.linalg.norm(br["p_world_joints_m"] - pt, axis=-1) * 100
        e_f = np.linalg.norm(res.p_world_joints_m - pt, axis=-1) * 100
        normal = _rmse(e[(t >= tr.static_s + 1) & (t < g0)])
        post = _rmse(e[(t >= g1 + 1.0) & (t < g1 + 1.5)])
        post_stride = _rmse(e[(t >= g1 + 1.0) & (t < g1 + 2.2)])     # one stride from 1 s after the return
        normal_f = _rmse(e_f[(t >= tr.static_s + 1) & (t < g0)])
        post_f = _rmse(e_f[(t >= g1 + 1.0) & (t < g1 + 1.5)])
        gap = (t >= g0) & (t < g1)
        tr_c, s_c, res_c = _fusion(out_c, seed, params)
        t_c = res_c.time_s
        e_c = np.linalg.norm(res_c.p_world_joints_m - tr_c.interp("p_world_joints_m", t_c), axis=-1) * 100
        normal_c = _rmse(e_c[(t_c >= tr_c.static_s + 1) & (t_c < g0)])
        post_c = _rmse(e_c[(t_c >= g1 + 1.0) & (t_c < g1 + 1.5)])
        paired = _paired(t, br["p_world_joints_m"], bridge_fusion(s_c, res_c)["p_world_joints_m"], pt,
                         tr.static_s + 1.0, g1)
        rows[name] = {"seed": seed, "gap_rmse_cm": _rmse(e[gap]).tolist(),
                      "gap_rmse_fused_only_cm": _rmse(e_f[gap]).tolist(),
                      "post_ratio_no_gap": (post_c / normal_c).tolist(), "post_rmse_no_gap_cm": post_c.tolist(),
                      **paired, "normal_rmse_cm": normal.tolist(), "post_1s_rmse_cm": post.tolist(),
                      "post_ratio": (post / normal).tolist(), "post_stride_ratio": (post_stride / normal).tolist(),
                      "post_ratio_fused_only": (post_f / normal_f).tolist(), "flagged_rows": int(br["camera_less"].sum()),
                      "gap_rows": int(gap.sum()),
                      "flagged_outside_gap": int((br["camera_less"] & ~((t >= g0 - 0.2) & (t < g1 + 0.2))).sum())}
    row = rows.pop("")
    row.update(rows)
    return row


def overground(seed, tmp, realism, v):
    from legtrack.kinematics.hip_gap import HipGapParams, bridge_fusion
    from legtrack.simulate import simulate_session
    g0, g1 = 7.0, 17.0
    out = simulate_session(Path(tmp) / f"over{seed}", "walk", seed=seed, duration_s=18.0, realism=realism,
                           render_video=False, marker_loss_s=((g0, g1),), overground_speed_m_s=v,
                           camera_distance_m=4.0, fx_px=300.0, fy_px=300.0, camera_look_ahead_m=3.0,
                           distortion=(0.0, 0.0, 0.0, 0.0, 0.0), variety="fixed")
    tr, s, res = _fusion(out, seed)
    br = bridge_fusion(s, res)
    t = res.time_s
    pt = tr.interp("p_world_joints_m", t)
    gap = (t >= g0) & (t < g1)
    d = np.linalg.norm((br["p_world_joints_m"][:, 0] - pt[:, 0])[:, :2], axis=1)
    df = np.linalg.norm((res.p_world_joints_m[:, 0] - pt[:, 0])[:, :2], axis=1)
    # the stance pendulum instead of the camera's stride length per stride (docs/gait.md, "Overground drift")
    br_p = bridge_fusion(s, res, HipGapParams(stride_length_from_camera=False))
    dp = np.linalg.norm((br_p["p_world_joints_m"][:, 0] - pt[:, 0])[:, :2], axis=1)
    dist = float(np.linalg.norm(pt[gap][-1, 0, :2] - pt[gap][0, 0, :2]))
    return {"seed": seed, "speed_m_s": v, "distance_m": dist, "drift_max_percent": 100 * float(d[gap].max()) / dist,
            "drift_end_percent": 100 * float(d[gap][-1]) / dist,
            "drift_fused_only_percent": 100 * float(df[gap].max()) / dist,
            "drift_pendulum_percent": 100 * float(dp[gap].max()) / dist,
            "methods": sorted({m for _, _, m in br["gaps"]})}


def events(seed, tmp, scenario, realism, **kw):
    from legtrack.io import read_session
    from legtrack.kinematics.stance import detect_gait_events, sagittal_rate, stance_mask
    from legtrack.simulate import read_truth, simulate_session
    out = simulate_session(Path(tmp) / f"ev{scenario}{seed}", scenario, seed=seed, duration_s=20.0, realism=realism,
                           render_video=False, **kw, variety="fixed")
    tr, s = read_truth(out), read_session(out)
    r = s.imu["shank"]
    ev = detect_gait_events(r.time_s, sagittal_rate(r.gyr_rad_s, s.config.imus["shank"].q_segment_sensor))
    t_full = tr.static_s + tr.params["ramp_s"]
    # a toe-off is placed from the mid-swing peak after it (about 0.35 s later): events within
    # 0.5 s of the end cannot all be placed, nor the first after the ramp
    lo, hi = t_full + 0.3, float(r.time_s[-1]) - 0.5
    res = {"seed": seed}
    for name, est, true in (("ic", ev.initial_contact_s, tr.initial_contact_s), ("to", ev.toe_off_s, tr.toe_off_s)):
        # every true event in [lo, hi] is matched to the nearest estimate within 0.15 s (each
        # estimate once); an estimate in [lo + 0.15, hi - 0.15] with no true event within
        # 0.15 s is extra (the margins keep events near the window edges out of both counts)
        true_w = true[(true >= lo) & (true <= hi)]
        err, used = [], set()
        for x in true_w:
            if est.shape[0]:
                k = int(np.argmin(np.abs(est - x)))
                if abs(est[k] - x) < 0.15 and k not in used:
                    err.append(est[k] - x)
                    used.add(k)
        inner = est[(est >= lo + 0.15) & (est <= hi - 0.15)]
        extra = int(sum(1 for x in inner if true.shape[0] == 0 or np.min(np.abs(true - x)) >= 0.15))
        res[name] = {"true": int(true_w.shape[0]), "matched": len(err), "missed": int(true_w.shape[0] - len(err)),
                     "extra": extra, "err_ms": [1e3 * x for x in err]}
    if scenario == "static":
        res["stance_rows"] = int(stance_mask(r.time_s, ev).sum())
        res["events"] = int(len(ev.initial_contact_s) + len(ev.toe_off_s))
    return res


def inplace_rendered(seed, tmp, realism, duration_s=22.0, gap=(6.0, 16.0)):
    """Walking in place through the whole product: the video rendered, tracked by
    ``legtrack.pipeline.track`` (fusion mode, bridge included), ``joints_fusion.csv`` scored."""
    from legtrack.io.results import read_joints_csv
    from legtrack.pipeline import track
    from legtrack.simulate import read_truth, simulate_session
    g0, g1 = gap
    out = simulate_session(Path(tmp) / f"rinplace{seed}", "walk", seed=seed, duration_s=duration_s, realism=realism,
                           render_video=True, marker_loss_s=(gap,), variety="fixed")
    tic = time.time()
    track(out, Path(tmp) / f"rinplace{seed}_out", modes=("fusion",), progress=False)
    t, p = read_joints_csv(Path(tmp) / f"rinplace{seed}_out" / "joints_fusion.csv")
    tr = read_truth(out)
    e = np.linalg.norm(p - tr.interp("p_world_joints_m", t), axis=-1) * 100
    normal = _rmse(e[(t >= tr.static_s + 1) & (t < g0)])
    post = _rmse(e[(t >= g1 + 1.0) & (t < g1 + 1.5)])
    post_stride = _rmse(e[(t >= g1 + 1.0) & (t < g1 + 2.2)])
    gapm = (t >= g0) & (t < g1)
    return {"seed": seed, "gap_rmse_cm": _rmse(e[gapm]).tolist(), "normal_rmse_cm": normal.tolist(),
            "post_1s_rmse_cm": post.tolist(), "post_ratio": (post / normal).tolist(),
            "post_stride_ratio": (post_stride / normal).tolist(), "track_s": time.time() - tic}


def _summ_events(rows):
    out = {}
    for name in ("ic", "to"):
        err = np.concatenate([np.abs(r[name]["err_ms"]) for r in rows if r[name]["err_ms"]] or [np.zeros(0)])
        sig = np.concatenate([r[name]["err_ms"] for r in rows if r[name]["err_ms"]] or [np.zeros(0)])
        out[name] = {"median_abs_ms": float(np.median(err)) if err.size else None,
                     "p95_abs_ms": float(np.percentile(err, 95)) if err.size else None,
                     "mean_ms": float(np.mean(sig)) if sig.size else None,
                     "true": sum(r[name]["true"] for r in rows), "missed": sum(r[name]["missed"] for r in rows),
                     "extra": sum(r[name]["extra"] for r in rows)}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--scenario", default="walk", choices=("walk", "run"),
                    help="in place: walking (default) or running in place through the marker loss")
    ap.add_argument("--no-compare", action="store_true",
                    help="in place: skip the runs with the camera-return widening off")
    ap.add_argument("--compare-return-offset", action="store_true",
                    help="in place: also track with the second pass at the camera's return off "
                         "(camera_lost_return_offset = False; 'return_offset_off' in the results)")
    ap.add_argument("--first-seed", type=int, default=1, help="seeds first-seed .. first-seed + seeds - 1")
    ap.add_argument("--realism", default="clean", choices=("clean", "lab"))
    ap.add_argument("--out", default=None)
    ap.add_argument("--only", default="inplace,overground,events",
                    help="comma-separated: inplace, overground, events, rendered (video rendered and tracked; slow)")
    ap.add_argument("--rendered-seeds", type=int, default=4, help="sessions of the rendered mode (the first seeds)")
    a = ap.parse_args(argv)
    only = set(a.only.split(","))
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    report: dict = {"seeds": seeds, "realism": a.realism, "inplace_scenario": a.scenario}
    tic = time.time()
    with tempfile.TemporaryDirectory() as tmp:
        if "inplace" in only:
            rows = [inplace(s, tmp, a.realism, not a.no_compare, a.scenario, a.compare_return_offset) for s in seeds]
            g = np.array([r["gap_rmse_cm"] for r in rows])
            pr = np.array([r["post_ratio"] for r in rows])
            ps = np.array([r["post_stride_ratio"] for r in rows])
            pf = np.array([r["post_ratio_fused_only"] for r in rows])
            pc = np.array([r["post_ratio_no_gap"] for r in rows])
            g0 = np.array([r["gap_rmse_fused_only_cm"] for r in rows])
            px = np.array([r["paired_excess_ratio"] for r in rows])
            for vname in ("widening_off", "return_offset_off"):
                if not all(vname in r for r in rows):
                    continue
                off = [r[vname] for r in rows]
                pxo = np.array([r["paired_excess_ratio"] for r in off])
                pro = np.array([r["post_ratio"] for r in off])
                report[f"inplace_{vname}"] = {
                    "post_ratio_median": np.median(pro, 0).tolist(), "post_ratio_max": pro.max(0).tolist(),
                    "seeds_post_ratio_over_1.2": int(np.sum(np.any(pro > 1.2, axis=1))),
                    "paired_excess_ratio_median": np.median(pxo, 0).tolist(),
                    "paired_excess_ratio_max": pxo.max(0).tolist(),
                    "seeds_over": int(np.sum(np.any(pxo > PAIRED_EXCESS_MAX, axis=1))),
                    "seeds_over_strict_0.2": int(np.sum(np.any(pxo > 0.2, axis=1))),
                    "gap_rmse_cm_mean": np.mean([r["gap_rmse_cm"] for r in off], 0).tolist(),
                    "gap_rmse_cm_max": np.max([r["gap_rmse_cm"] for r in off], 0).tolist()}
                print(f"in place, {vname}: post(1-1.5 s)/normal median", np.round(np.median(pro, 0), 2), "max",
                      np.round(pro.max(0), 2), "sessions > 1.2x", report[f"inplace_{vname}"]["seeds_post_ratio_over_1.2"],
                      "| paired median", np.round(np.median(pxo, 0), 2), "max", np.round(pxo.max(0), 2),
                      "sessions > %.2f:" % PAIRED_EXCESS_MAX, report[f"inplace_{vname}"]["seeds_over"], "(> 0.2:",
                      report[f"inplace_{vname}"]["seeds_over_strict_0.2"], ")", flush=True)
            report["inplace_paired"] = {
                "excess_max_ratio": PAIRED_EXCESS_MAX, "paired_excess_ratio_max": px.max(0).tolist(),
                "paired_excess_ratio_median": np.median(px, 0).tolist(),
                "excess_cm_max": np.max([r["excess_cm"] for r in rows], 0).tolist(),
                "seeds_over": int(np.sum(np.any(px > PAIRED_EXCESS_MAX, axis=1))),
                "seeds_over_strict_0.2": int(np.sum(np.any(px > 0.2, axis=1)))}
            report["inplace"] = {"rows": rows, "gap_rmse_cm_mean": g.mean(0).tolist(), "gap_rmse_cm_max": g.max(0).tolist(),
                                 "gap_rmse_fused_only_cm_mean": g0.mean(0).tolist(),
                                 "post_ratio_max": pr.max(0).tolist(), "post_ratio_median": np.median(pr, 0).tolist(),
                                 "post_stride_ratio_max": ps.max(0).tolist(),
                                 "post_ratio_fused_only_max": pf.max(0).tolist(),
                                 "post_ratio_no_gap_max": pc.max(0).tolist(),
                                 "post_ratio_no_gap_median": np.median(pc, 0).tolist(),
                                 "seeds_post_ratio_no_gap_over_1.2": int(np.sum(np.any(pc > 1.2, axis=1))),
                                 "seeds_post_ratio_over_1.2": int(np.sum(np.any(pr > 1.2, axis=1)))}
            print("in place: gap RMSE hip/knee/ankle cm mean", np.round(g.mean(0), 2), "max", np.round(g.max(0), 2),
                  "(fusion alone", np.round(g0.mean(0), 1), ") | post(1-1.5 s)/normal median",
                  np.round(np.median(pr, 0), 2), "max", np.round(pr.max(0), 2), "| post(1-2.2 s)/normal max",
                  np.round(ps.max(0), 2), "| fusion alone post/normal max", np.round(pf.max(0), 2),
                  "| no marker loss, same windows: max", np.round(pc.max(0), 2), "sessions > 1.2x",
                  int(np.sum(np.any(pc > 1.2, axis=1))), "(with loss", int(np.sum(np.any(pr > 1.2, axis=1))), ")", flush=True)
            print("in place, paired: loss excess 1-1.5 s after the return / no-loss normal error, hip/knee/ankle median",
                  np.round(np.median(px, 0), 2), "max", np.round(px.max(0), 2), "sessions > %.2f:" % PAIRED_EXCESS_MAX,
                  report["inplace_paired"]["seeds_over"], "(> 0.2:", report["inplace_paired"]["seeds_over_strict_0.2"],
                  ")", flush=True)
        if "rendered" in only:
            rs = seeds[:a.rendered_seeds]
            rows = [inplace_rendered(s, tmp, a.realism) for s in rs]
            g = np.array([r["gap_rmse_cm"] for r in rows])
            pr = np.array([r["post_ratio"] for r in rows])
            report["inplace_rendered"] = {"rows": rows, "duration_s": 22.0, "gap_s": [6.0, 16.0],
                                          "gap_rmse_cm_mean": g.mean(0).tolist(), "gap_rmse_cm_max": g.max(0).tolist(),
                                          "normal_rmse_cm_mean": np.mean([r["normal_rmse_cm"] for r in rows], 0).tolist(),
                                          "post_ratio_max": pr.max(0).tolist(),
                                          "post_ratio_median": np.median(pr, 0).tolist(),
                                          "seeds_post_ratio_over_1.2": int(np.sum(np.any(pr > 1.2, axis=1)))}
            print("in place, rendered video (22 s, lost 6-16 s): gap RMSE hip/knee/ankle cm mean", np.round(g.mean(0), 2),
                  "max", np.round(g.max(0), 2), "| post(1-1.5 s)/normal median", np.round(np.median(pr, 0), 2),
                  "max", np.round(pr.max(0), 2), flush=True)
        if "overground" in only:
            speeds = np.linspace(0.8, 1.6, len(seeds)) if len(seeds) > 1 else np.array([1.2])
            rows = [overground(s, tmp, a.realism, float(v)) for s, v in zip(seeds, speeds)]
            d = np.array([r["drift_max_percent"] for r in rows])
            report["overground"] = {"rows": rows, "drift_max_percent_median": float(np.median(d)),
                                    "drift_max_percent_max": float(d.max()),
                                    "drift_fused_only_percent_median": float(np.median(
                                        [r["drift_fused_only_percent"] for r in rows])),
                                    "drift_pendulum_percent_median": float(np.median([r["drift_pendulum_percent"] for r in rows])),
                                    "drift_pendulum_percent_max": float(np.max([r["drift_pendulum_percent"] for r in rows]))}
            print("overground: hip drift %% of distance (max over gap): median %.2f max %.2f (stance pendulum: median "
                  "%.2f max %.2f); speeds %s" % (np.median(d), d.max(), report["overground"]["drift_pendulum_percent_median"],
                                               report["overground"]["drift_pendulum_percent_max"],
                                               [round(r["speed_m_s"], 2) for r in rows]), flush=True)
        if "events" in only:
            report["events"] = {}
            for label, scen, kw in (("walk_in_place", "walk", {}), ("walk_overground", "walk", {"overground": True}),
                                    ("run", "run", {}), ("static", "static", {})):
                rows = []
                for s in seeds:
                    k = dict(kw)
                    if k.pop("overground", False):
                        k["overground_speed_m_s"] = float(0.8 + 0.8 * (s - seeds[0]) / max(len(seeds) - 1, 1))
                    rows.append(events(s, tmp, scen, a.realism, **k))
                summ = _summ_events(rows)
                if scen == "static":
                    summ["events"] = sum(r["events"] for r in rows)
                    summ["stance_rows"] = sum(r["stance_rows"] for r in rows)
                report["events"][label] = summ
                print(label, json.dumps(summ), flush=True)
    report["elapsed_s"] = time.time() - tic
    if a.out:
        Path(a.out).write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
    sys.exit(main())

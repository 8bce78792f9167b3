"""Real-data orientation accuracy on BROAD (Laidig et al., Data 2021): ours beside VQF and Fusion.

Usage (from the repository root)::

    .venv/bin/python bench/broad.py [TRIAL ...] [--quick] [--no-100hz] [--tune] [--tune-gyro] [--out-dir bench]

``TRIAL`` is a trial name or its number prefix (``01``, ``24_disturbed_tapping_A``); default all
trials found in ``../shared/data/broad``. ``--quick`` scores the first 60 s of each trial and
skips the 100 Hz case and the offline VQF. ``--tune`` runs the parameter search on the tuning
half of the trials (see ``TUNE_TRIALS``) and prints it; it does not change any default.
``--tune-gyro`` only chooses BROAD's gyro convention (strapdown rule and gyro lag, ``BROAD_GYRO``)
on the tuning half and writes ``bench/broad_gyro_tuning.md`` / ``.json``.

Per trial (each at 285.7 Hz, and resampled to 100 Hz as a second case) it runs:

- ``gd``        the paper's gradient-descent orientation (eqs 7-11), ``legtrack.imu``;
- ``ekf``       our single-IMU EKF orientation (``legtrack.fusion.orientation_ekf``) when present;
- ``madgwick``  our Madgwick filter (bug-fixed magnetometer reference);
- ``vqf``       VQF (``vqf.VQF``, online, default parameters): external reference;
- ``vqf_offline`` VQF's offline (acausal) variant, labelled as such;
- ``fusion``    x-io Fusion (``imufusion.Ahrs``, its README settings): external reference;

and scores each with BROAD's metrics (:mod:`legtrack.imu.metrics`: total, heading and
inclination RMSE over the ``movement`` samples, NaN reference skipped), estimates converted
from NED to ENU first, no ground-truth initialisation (every method starts from the first
samples' accelerometer and magnetometer). The BROAD authors' published Madgwick and Mahony
per-trial RMSE are printed beside ours. Writes ``bench/broad_results.md`` and ``.json``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "broad"
os.environ.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".numba_cache"))
if str(ROOT / "src") not in sys.path:
    sys.path.insert(0, str(ROOT / "src"))

from legtrack.imu import GradientDescentParams, MadgwickParams, ned_to_enu, orientation_rmse_deg  # noqa: E402
from legtrack.constants import GRAVITY_M_S2, STANDARD_GRAVITY_M_S2  # noqa: E402
from legtrack.orientation import ekf_available, estimate_field_ned, estimate_orientation  # noqa: E402
from legtrack.rotations import quat_mul, quat_slerp  # noqa: E402

#: Magnetically disturbed trials are the ones with a magnet (groups stationary_magnet, attached_magnet).
MAGNETIC_GROUPS = ("stationary_magnet", "attached_magnet", "office_environment", "mixed")
#: Trials used for tuning (every other trial of the sorted list, so that both halves hold slow, fast,
#: rotation, translation and disturbed trials; "odd-numbered" would put only undisturbed trials in it).
TUNE_TRIALS = ("01", "05", "09", "12", "21", "26", "30", "34")
INIT_WINDOW_S = 0.05
METRICS = ("total_rmse_deg", "heading_rmse_deg", "inclination_rmse_deg")


# ---------------------------------------------------------------------------------------------
# data
# ---------------------------------------------------------------------------------------------

def trial_names(data_dir: Path = DATA) -> list[str]:
    return sorted(p.stem for p in data_dir.glob("*.mat"))


def load_trial(name: str, data_dir: Path = DATA, duration_s: float | None = None) -> dict:
    """One BROAD trial as float64 arrays: time_s, gyr, acc, mag, q_ref (ENU), movement, rate_hz."""
    import scipy.io

    d = scipy.io.loadmat(str(data_dir / f"{name}.mat"))
    rate = float(np.asarray(d["sampling_rate"]).ravel()[0])
    n = d["imu_gyr"].shape[0]
    if duration_s is not None:
        n = min(n, int(round(duration_s * rate)))
    out = {
        "name": name,
        "rate_hz": rate,
        "time_s": np.arange(n) / rate,
        "gyr": np.ascontiguousarray(d["imu_gyr"][:n], float),
        "acc": np.ascontiguousarray(d["imu_acc"][:n], float),
        "mag": np.ascontiguousarray(d["imu_mag"][:n], float),
        "q_ref": np.ascontiguousarray(d["opt_quat"][:n], float),
        "movement": np.asarray(d["movement"]).ravel()[:n].astype(bool),
    }
    return out


def resample_trial(tr: dict, rate_hz: float = 100.0) -> dict:
    """The trial resampled to ``rate_hz``: IMU signals by polyphase anti-aliasing resampling
    (285.714 Hz = 2000/7 Hz, so 100 Hz is up 7, down 20), the reference by slerp between the
    two neighbouring samples (NaN if either is NaN), ``movement`` by nearest sample."""
    from fractions import Fraction

    from scipy.signal import resample_poly

    fr = Fraction(rate_hz / tr["rate_hz"]).limit_denominator(1000)
    up, down = fr.numerator, fr.denominator
    sig = {k: resample_poly(tr[k], up, down, axis=0, padtype="line") for k in ("gyr", "acc", "mag")}
    n = sig["gyr"].shape[0]
    t_new = np.arange(n) / rate_hz
    x = t_new * tr["rate_hz"]
    i0 = np.clip(np.floor(x).astype(int), 0, len(tr["time_s"]) - 2)
    frac = np.clip(x - i0, 0.0, 1.0)
    q0, q1 = tr["q_ref"][i0], tr["q_ref"][i0 + 1]
    ok = np.all(np.isfinite(q0), axis=1) & np.all(np.isfinite(q1), axis=1)
    q = np.full((n, 4), np.nan)
    q[ok] = quat_slerp(q0[ok], q1[ok], frac[ok])
    mov = tr["movement"][np.clip(np.rint(x).astype(int), 0, len(tr["time_s"]) - 1)]
    return {"name": tr["name"], "rate_hz": rate_hz, "time_s": t_new, "q_ref": q, "movement": mov,
            **{k: np.ascontiguousarray(v) for k, v in sig.items()}}


# ---------------------------------------------------------------------------------------------
# methods: each returns q_enu_sensor (N, 4)
# ---------------------------------------------------------------------------------------------

def _field(tr):
    k = max(1, int(round(INIT_WINDOW_S * tr["rate_hz"])))
    return estimate_field_ned(tr["acc"][:k], tr["mag"][:k])


#: Gyro-bias preprocessing of our methods (``estimate_orientation(gyro_bias=...)``); set by --gyro-bias.
GYRO_BIAS = {"mode": "default", "mag_gate": "default"}


#: BROAD's gyro convention: the strapdown rule and the lag of the gyro behind its time stamps,
#: chosen by :func:`tune_gyro` on the tuning half (``python bench/broad.py --tune-gyro``,
#: bench/broad_gyro_tuning.md).
BROAD_RATE_HZ = 285.7
BROAD_GYRO = {"gyro_trapezoid": True, "gyro_delay_s": 1.0 / BROAD_RATE_HZ}
#: The delays tried by :func:`tune_gyro`, in samples of the original 285.7 Hz.
GYRO_DELAY_GRID_SAMPLES = (0.0, 0.5, 0.75, 1.0, 1.125, 1.25, 1.5)


def broad_split_params(params=None):
    """The split filter's parameters for BROAD: ``params`` (default ``SplitParams()``) with
    BROAD's gyro convention (:data:`BROAD_GYRO`: the strapdown rule and gyro lag chosen on the
    tuning half)."""
    from legtrack.imu.split import SplitParams
    return (params or SplitParams()).with_(**BROAD_GYRO)


def tune_gyro(trials_data: dict, log=print) -> list:
    """The strapdown rule (trapezoid or end sample) and the gyro lag of BROAD, chosen on the tuning half.

    Every pair of ``gyro_trapezoid`` in (True, False) and ``gyro_delay_s`` in
    :data:`GYRO_DELAY_GRID_SAMPLES` (samples of 285.7 Hz) runs the split filter (otherwise
    ``SplitParams()``) on the tuning trials at 285.7 Hz and resampled to 100 Hz: the lag is the
    sensor's, in seconds, and the convention must hold at any rate (the end-sample rule's
    half-sample advance is 1.75 ms at 285.7 Hz but 5 ms at 100 Hz). The criterion is the mean of
    the two rates' tuning-half means. Returns ``[(criterion deg, trapezoid, delay_s, {rate:
    per-trial list}), ...]`` best first; the held-out half is not looked at.
    """
    from legtrack.imu.split import SplitParams

    tune_set = [t for t in trials_data if t[:2] in TUNE_TRIALS]
    cases = {"285.7 Hz": {t: trials_data[t] for t in tune_set},
             "100 Hz": {t: resample_trial(trials_data[t]) for t in tune_set}}
    rows = []
    for trap in (True, False):
        for ds in GYRO_DELAY_GRID_SAMPLES:
            delay = ds / BROAD_RATE_HZ
            p = SplitParams(gyro_trapezoid=trap, gyro_delay_s=delay)
            v = {c: [score(trs[t], run_split_with(trs[t], p))["total_rmse_deg"] for t in tune_set]
                 for c, trs in cases.items()}
            rows.append((float(np.mean([np.mean(x) for x in v.values()])), trap, delay, v))
            log(f"  trapezoid={trap!s:5s} delay {ds:5.3f} samples ({1e3 * delay:.2f} ms): {rows[-1][0]:.3f} deg "
                + "  ".join(f"{c} {np.mean(x):.3f}" for c, x in v.items()))
    rows.sort(key=lambda r: r[0])
    return rows


def run_split_with(tr, params):
    """The split filter with exactly ``params`` (no BROAD convention applied)."""
    return ned_to_enu(estimate_orientation(tr["time_s"], tr["gyr"], tr["acc"], tr["mag"], _field(tr), GRAVITY_M_S2,
                                           method="split", params=params, gyro_bias=GYRO_BIAS["mode"],
                                           mag_gate=GYRO_BIAS["mag_gate"]))


def _ours(tr, method, params):
    kw = {}
    gyr = tr["gyr"]
    if method == "split":
        params = broad_split_params(params)
    elif method == "ekf":
        # the EKF propagates the gyro itself: the lag is undone on the samples, for both filters
        from legtrack.imu.split import delay_corrected
        gyr = delay_corrected(tr["time_s"], gyr, BROAD_GYRO["gyro_delay_s"])
        kw["split_params"] = broad_split_params().with_(gyro_delay_s=0.0)
    return ned_to_enu(estimate_orientation(tr["time_s"], gyr, tr["acc"], tr["mag"], _field(tr), GRAVITY_M_S2,
                                           method=method, params=params, gyro_bias=GYRO_BIAS["mode"],
                                           mag_gate=GYRO_BIAS["mag_gate"], **kw))


def run_gd(tr, params: GradientDescentParams | None = None):
    return _ours(tr, "gd", params)


def run_madgwick(tr, params: MadgwickParams | None = None):
    return _ours(tr, "madgwick", params)


def run_ekf(tr, params=None):
    return _ours(tr, "ekf", params)


def run_split(tr, params=None):
    return _ours(tr, "split", params)


def run_ekf_gd(tr, params=None):
    """The EKF with the paper's gradient-descent step as measurement 1 (the earlier default)."""
    return ned_to_enu(estimate_orientation(tr["time_s"], tr["gyr"], tr["acc"], tr["mag"], _field(tr), GRAVITY_M_S2,
                                           method="ekf", params=params, gyro_bias=GYRO_BIAS["mode"],
                                           mag_gate=GYRO_BIAS["mag_gate"], ekf_measurement="gd"))


def run_vqf(tr):
    from vqf import VQF

    v = VQF(1.0 / tr["rate_hz"])
    return np.asarray(v.updateBatch(tr["gyr"], tr["acc"], tr["mag"])["quat9D"])


def run_vqf_offline(tr):
    from vqf import offlineVQF

    return np.asarray(offlineVQF(tr["gyr"], tr["acc"], tr["mag"], 1.0 / tr["rate_hz"])["quat9D"])


#: ``q_enu_nwu``: NWU (x north, y west, z up) to ENU is +90 deg about the common vertical.
Q_ENU_NWU = np.array([np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)])


def run_fusion(tr):
    """x-io Fusion with the settings of its README example (gyro deg/s, acc g, gain 0.5, rejection 10).

    Run in Fusion's NWU convention and rotated to ENU by :data:`Q_ENU_NWU`: with imufusion 1.3.3
    its ENU convention gave a constant -90 deg heading offset against BROAD's ENU reference
    (measured on trial 01: heading error -89.5 deg with ENU, 0.5 deg with NWU + rotation).
    """
    import imufusion

    rate = tr["rate_hz"]
    ahrs = imufusion.Ahrs()
    ahrs.set_settings(imufusion.AhrsSettings(sample_rate=rate, convention=imufusion.CONVENTION_NWU, gain=0.5,
                                             gyroscope_range=2000.0, acceleration_rejection=10.0,
                                             magnetic_rejection=10.0, rejection_timeout=int(5 * rate)))
    ahrs.set_sample_period(1.0 / rate)
    gyr = np.degrees(tr["gyr"])
    acc = tr["acc"] / GRAVITY_M_S2
    mag = tr["mag"]
    out = np.empty((gyr.shape[0], 4))
    for k in range(gyr.shape[0]):
        ahrs.update(gyr[k], acc[k], mag[k])
        out[k] = ahrs.get_quaternion()
    return quat_mul(Q_ENU_NWU, out)


METHOD_FUNCS = {
    "split": run_split,
    "ekf": run_ekf,
    "ekf_gd": run_ekf_gd,
    "gd": run_gd,
    "madgwick": run_madgwick,
    "vqf": run_vqf,
    "vqf_offline": run_vqf_offline,
    "fusion": run_fusion,
}
METHOD_LABELS = {
    "split": "ours: split filter (legtrack orientation's default)",
    "ekf": "ours: single-IMU EKF, measurement 1 = the split filter's quaternion",
    "ekf_gd": "ours: single-IMU EKF, measurement 1 = the gradient-descent step",
    "gd": "ours: gradient descent (paper eqs 7-11)",
    "madgwick": "ours: Madgwick (fixed mag reference)",
    "vqf": "VQF online (external)",
    "vqf_offline": "VQF offline, acausal (external)",
    "fusion": "x-io Fusion (external)",
}


def score(tr, q_enu) -> dict:
    return orientation_rmse_deg(q_enu, tr["q_ref"], tr["movement"])


# ---------------------------------------------------------------------------------------------
# tables
# ---------------------------------------------------------------------------------------------

def load_published(data_dir: Path = DATA) -> dict:
    pub = {}
    for name in ("madgwick", "mahony"):
        p = data_dir / f"published_{name}_average_rmse.json"
        if p.is_file():
            d = json.loads(p.read_text())
            pub[name] = {t: v["tagp_parameters"] for t, v in d["trials"].items()}
            pub[name + "_params"] = d.get("tagp_parameters")
    return pub


def load_groups(data_dir: Path = DATA) -> dict:
    p = data_dir / "trials.json"
    return json.loads(p.read_text())["trials"] if p.is_file() else {}


def _fmt(v):
    return "  -  " if v is None or not np.isfinite(v) else f"{v:5.2f}"


def summarise(results: dict, trials: list[str], methods: list[str], pub: dict, groups: dict) -> dict:
    """Per-group averages (over the trials present) of every method and the published numbers."""
    cols = methods + [f"published_{k}" for k in ("madgwick", "mahony") if k in pub]

    def val(col, t, m):
        if col.startswith("published_"):
            return pub[col[len("published_"):]].get(t, {}).get(m, np.nan)
        return results[t][col][m] if col in results[t] else np.nan

    gnames = []
    for t in trials:
        for g in groups.get(t, {}).get("groups", []):
            if g not in gnames:
                gnames.append(g)
    sets = {g: [t for t in trials if g in groups.get(t, {}).get("groups", [])] for g in gnames}
    sets["magnetically_disturbed"] = [t for t in trials
                                      if set(groups.get(t, {}).get("groups", [])) & set(MAGNETIC_GROUPS)]
    sets["not_magnetically_disturbed"] = [t for t in trials if t not in sets["magnetically_disturbed"]]
    sets["tuning_half"] = [t for t in trials if t[:2] in TUNE_TRIALS]
    sets["held_out_half"] = [t for t in trials if t[:2] not in TUNE_TRIALS]
    if not groups:
        sets["all_trials"] = list(trials)
    out = {}
    for g, ts in sets.items():
        if not ts:
            continue
        out[g] = {"n_trials": len(ts),
                  **{c: {m: float(np.nanmean([val(c, t, m) for t in ts])) for m in METRICS} for c in cols}}
    return out


def render(results, summary, methods, pub, case, trials) -> str:
    cols = methods + [f"published_{k}" for k in ("madgwick", "mahony") if k in pub]
    short = {"published_madgwick": "pub.Madg", "published_mahony": "pub.Mah", "vqf_offline": "vqf_off"}
    lines = [f"### {case}: total / heading / inclination RMSE (deg), movement samples", ""]
    head = "| trial | " + " | ".join(short.get(c, c) for c in cols) + " |"
    lines += [head, "|" + "---|" * (len(cols) + 1)]

    def cell(d):
        return f"{_fmt(d['total_rmse_deg'])} / {_fmt(d['heading_rmse_deg'])} / {_fmt(d['inclination_rmse_deg'])}"

    for t in trials:
        row = []
        for c in cols:
            if c.startswith("published_"):
                d = pub[c[len("published_"):]].get(t)
                row.append(cell(d) if d else "-")
            else:
                row.append(cell(results[t][c]) if c in results[t] else "-")
        lines.append(f"| {t} | " + " | ".join(row) + " |")
    lines += ["", f"Group averages over the trials present ({case}):", "",
              "| group (n) | " + " | ".join(short.get(c, c) for c in cols) + " |", "|" + "---|" * (len(cols) + 1)]
    for g, d in summary.items():
        lines.append(f"| {g} ({d['n_trials']}) | " + " | ".join(cell(d[c]) for c in cols) + " |")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# tuning
# ---------------------------------------------------------------------------------------------

def tune(trials_data: dict, log=print, ekf: bool = True) -> dict:
    """Grid search of our parameters on the tuning half only (``TUNE_TRIALS``).

    Returns ``{method: [(mean total RMSE deg, description, per-trial list), ...]}`` sorted best
    first. The gyro-bias preprocessing is the one selected on the command line. The split
    filter's grid comes first (its preset: ``SplitParams()``); the EKF grid is the
    gradient-descent-step EKF's (``ekf_measurement="gd"``).
    """
    from legtrack.imu import MagGateParams

    tune_set = [t for t in trials_data if t[:2] in TUNE_TRIALS]
    out = {}

    def evaluate(method, label, params, gate):
        v = []
        for t in tune_set:
            tr = trials_data[t]
            q = ned_to_enu(estimate_orientation(tr["time_s"], tr["gyr"], tr["acc"], tr["mag"], _field(tr), GRAVITY_M_S2,
                                                method=method, params=params, gyro_bias=GYRO_BIAS["mode"],
                                                mag_gate=gate, ekf_measurement="gd"))
            v.append(score(tr, q)["total_rmse_deg"])
        m = float(np.mean(v))
        out.setdefault(method, []).append((m, label, v))
        log(f"  {method:8s} {m:6.3f}  {label}  [{' '.join(f'{x:.1f}' for x in v)}]")
        return m

    from legtrack.imu.split import SplitParams

    gyro = tune_gyro(trials_data, log)
    out["gyro"] = [(m, f"gyro_trapezoid={trap} gyro_delay_s={delay:.6f}", v["285.7 Hz"]) for m, trap, delay, v in gyro]
    if (gyro[0][1], gyro[0][2]) != (BROAD_GYRO["gyro_trapezoid"], BROAD_GYRO["gyro_delay_s"]):
        log(f"  note: the tuning half's gyro convention ({out['gyro'][0][1]}) is not BROAD_GYRO ({BROAD_GYRO})")
    sp = SplitParams(gyro_trapezoid=gyro[0][1], gyro_delay_s=gyro[0][2])
    evaluate("split", "VQF's parameters (SplitParams.vqf())", SplitParams.vqf(), None)
    evaluate("split", "VQF's parameters + 5 % pre-gate", SplitParams.vqf(), MagGateParams())
    for ref in (True, False):
        for tm in (4.5, 9.0, 18.0, 30.0, 45.0):
            for ta in (1.5, 3.0, 4.5, 6.0):
                evaluate("split", f"reference_from_field={ref} tau_mag={tm} tau_acc={ta}",
                         sp.with_(reference_from_field=ref, tau_mag_s=tm, tau_acc_s=ta), None)
    for nt in (0.05, 0.1, 0.2):
        for dip in (5.0, 10.0, 20.0):
            evaluate("split", f"tau_mag=18 norm_tol={nt} dip_tol={dip} deg",
                     sp.with_(mag_norm_tol=nt, mag_dip_tol_rad=np.radians(dip)), None)
    for hr in (10.0, 30.0, 100.0):
        evaluate("split", f"heading_rate_tau={hr}", sp.with_(heading_rate_tau_s=hr), None)
    for th in (2.0, 3.0, 4.0):
        for rm in (0.75, 1.5):
            evaluate("split", f"rest {th} deg/s for {rm} s", sp.with_(rest_gyr_th_rad_s=np.radians(th), rest_min_s=rm),
                     None)
    evaluate("split", "preset + 5 % pre-gate", sp, MagGateParams())
    out["split"].sort(key=lambda r: r[0])
    gates = {"none": None}
    for nt in (0.03, 0.05, 0.08, 0.1, 0.15):
        gates[f"norm {nt}"] = MagGateParams(norm_tol=nt)
        gates[f"norm {nt} dip 10"] = MagGateParams(norm_tol=nt, dip_tol_deg=10.0)
    for gname, gate in gates.items():
        for beta in (0.02, 0.03, 0.05, 0.08):
            for ref in ("field", "measured"):
                evaluate("madgwick", f"beta={beta} ref={ref} gate={gname}", MadgwickParams(beta_rad_s=beta,
                                                                                            mag_reference=ref), gate)
    out["madgwick"].sort(key=lambda r: r[0])
    best_gate = gates[out["madgwick"][0][1].split("gate=")[1]]
    for alpha in (2.0, 5.0, 10.0, 20.0):
        for ref in ("field", "measured"):
            for gname in ("none", "best"):
                evaluate("gd", f"alpha={alpha} ref={ref} gate={gname}",
                         GradientDescentParams(alpha=alpha, mag_reference=ref), best_gate if gname == "best" else None)
    out["gd"].sort(key=lambda r: r[0])
    if ekf and ekf_available():
        from legtrack.orientation import single_imu_ekf_params

        base = single_imu_ekf_params()   # every other field pinned as in the preset
        for mr in (10.0, 20.0, 50.0):
            for qv in (3e-4, 1e-3, 3e-3):
                for acc_gate_g in (0.2, 0.5, None):
                    for gname in ("best", "none"):
                        p = base.with_(qnabla_mode="gd_step", gd_alpha=1.1, gd_min_rate_rad_s=mr,
                                       quat_var=((qv,) * 4,) * 2,
                                       acc_gate_m_s2=1e3 if acc_gate_g is None else acc_gate_g * STANDARD_GRAVITY_M_S2)
                        evaluate("ekf", f"gd_step alpha=1.1 min_rate={mr} quat_var={qv} "
                                 f"acc_gate={'off' if acc_gate_g is None else f'{acc_gate_g} g'} gate={gname}",
                                 p, best_gate if gname == "best" else None)
        out["ekf"].sort(key=lambda r: r[0])
    return out


# ---------------------------------------------------------------------------------------------
# main
# ---------------------------------------------------------------------------------------------

def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("trials", nargs="*", help="trial names or number prefixes (default: all)")
    ap.add_argument("--quick", action="store_true", help="first 60 s of each trial; no 100 Hz case, no offline VQF")
    ap.add_argument("--no-100hz", action="store_true", help="skip the resampled 100 Hz case")
    ap.add_argument("--tune", action="store_true", help="print the parameter search on the tuning half")
    ap.add_argument("--tune-gyro", action="store_true",
                    help="only choose the gyro convention (strapdown rule, lag) on the tuning half and write "
                         "broad_gyro_tuning.md/.json")
    ap.add_argument("--methods", default=None, help="comma-separated subset of " + ",".join(METHOD_FUNCS))
    ap.add_argument("--gyro-bias", choices=("default", "rest", "none"), default="default",
                    help="gyro-bias preprocessing of our methods (default: none for the split filter and the EKF on "
                         "it, which estimate the bias themselves; rest for the others: causal bias from rest phases)")
    ap.add_argument("--mag-gate", choices=("default", "none"), default="default",
                    help="magnetic disturbance gate of our methods (default: on for ekf/madgwick, off for gd)")
    ap.add_argument("--out-dir", default=str(ROOT / "bench"), help="where broad_results.md/.json go")
    ap.add_argument("--data-dir", default=str(DATA))
    args = ap.parse_args(argv)
    data_dir = Path(args.data_dir)
    if not data_dir.is_dir():
        print(f"broad: {data_dir} not found (BROAD trials live in ../shared/data/broad); nothing to do",
              file=sys.stderr)
        return 0
    names = trial_names(data_dir)
    if args.trials:
        sel = [n for n in names if any(n == a or n.startswith(a) for a in args.trials)]
        missing = [a for a in args.trials if not any(n == a or n.startswith(a) for n in names)]
        if missing:
            print(f"broad: unknown trial(s): {', '.join(missing)}", file=sys.stderr)
            return 2
        names = sel
    methods = list(METHOD_FUNCS) if args.methods is None else [m.strip() for m in args.methods.split(",")]
    bad = [m for m in methods if m not in METHOD_FUNCS]
    if bad:
        print(f"broad: unknown method(s): {', '.join(bad)}", file=sys.stderr)
        return 2
    if "ekf" in methods and not ekf_available():
        print("broad: legtrack.fusion.orientation_ekf not available: skipping the EKF", file=sys.stderr)
        methods.remove("ekf")
    if args.quick and "vqf_offline" in methods:
        methods.remove("vqf_offline")
    duration = 60.0 if args.quick else None
    GYRO_BIAS["mode"] = args.gyro_bias
    GYRO_BIAS["mag_gate"] = None if args.mag_gate == "none" else "default"
    pub = load_published(data_dir)
    groups = load_groups(data_dir)

    data = {n: load_trial(n, data_dir, duration) for n in names}
    if args.tune_gyro:
        return write_gyro_tuning(data, Path(args.out_dir), argv)
    if args.tune:
        res = tune(data)
        for k, rows in res.items():
            print(f"best {k} on the tuning half ({', '.join(t for t in data if t[:2] in TUNE_TRIALS)}):")
            for m, label, _ in rows[:3]:
                print(f"    {m:.3f} deg total: {label}")

    cases = {"285.7 Hz (original)": data}
    if not (args.quick or args.no_100hz):
        cases["100 Hz (resampled)"] = {n: resample_trial(tr) for n, tr in data.items()}
    report = {"generated_by": "bench/broad.py", "quick": bool(args.quick), "methods": methods,
              "labels": {m: METHOD_LABELS[m] for m in methods},
              "params": {"gd": asdict(GradientDescentParams()), "madgwick": asdict(MadgwickParams())},
              "tuning_trials": list(TUNE_TRIALS), "gyro_bias": args.gyro_bias, "mag_gate": args.mag_gate, "magnetic_groups": list(MAGNETIC_GROUPS),
              "published": {k: pub.get(k + "_params") for k in ("madgwick", "mahony")}, "cases": {}}
    md = ["# BROAD orientation benchmark", "",
          f"`{' '.join(['.venv/bin/python', 'bench/broad.py'] + (argv if argv is not None else sys.argv[1:]))}`"
          f" ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())})", "",
          "Cells: total / heading / inclination RMSE in degrees over the `movement` samples "
          "(BROAD's metrics; NaN reference samples skipped; no ground-truth initialisation). "
          "`pub.Madg` / `pub.Mah`: the BROAD authors' published per-trial values for Madgwick "
          "(beta = 0.12) and Mahony with their best single parameter set over all 39 trials "
          "(their original implementations, at 285.7 Hz); group rows average the trials present here. "
          "`tuning_half` holds the trials our parameters were chosen on, `held_out_half` the others.", "",
          "Methods: " + "; ".join(f"`{m}` = {METHOD_LABELS[m]}" for m in methods) + ".", ""]
    for case, trs in cases.items():
        results, timing = {}, {m: 0.0 for m in methods}
        for n, tr in trs.items():
            results[n] = {}
            for m in methods:
                t0 = time.perf_counter()
                q = METHOD_FUNCS[m](tr)
                timing[m] += time.perf_counter() - t0
                results[n][m] = score(tr, q)
            print(f"[{case}] {n}: " + "  ".join(f"{m} {results[n][m]['total_rmse_deg']:.2f}" for m in methods),
                  flush=True)
        summary = summarise(results, list(trs), methods, pub, groups)
        text = render(results, summary, methods, pub, case, list(trs))
        print(text)
        md.append(text)
        nsamp = sum(len(tr["time_s"]) for tr in trs.values())
        md.append("Run time (s, this machine): " + ", ".join(f"{m} {timing[m]:.1f}" for m in methods)
                  + f" for {nsamp} samples.\n")
        report["cases"][case] = {"trials": results, "groups": summary,
                                 "runtime_s": timing, "n_samples": int(nsamp)}
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if args.quick or args.trials:
        stem = "broad_results_quick" if args.quick else "broad_results_subset"
    elif args.gyro_bias != "default" or args.mag_gate != "default" or args.methods is not None:
        stem = "broad_results_ablation"
    else:
        stem = "broad_results"
    _atomic_write(out_dir / f"{stem}.md", "\n".join(md))
    _atomic_write(out_dir / f"{stem}.json", json.dumps(report, indent=1, default=_jsonable))
    print(f"wrote {out_dir / (stem + '.md')} and .json")
    return 0


def write_gyro_tuning(data: dict, out_dir: Path, argv) -> int:
    """Run :func:`tune_gyro`; score its best, the best at 285.7 Hz alone, the trapezoid and the
    end-sample rule (no lag) on the held-out half too; write ``broad_gyro_tuning.md`` / ``.json``."""
    from legtrack.imu.split import SplitParams

    rows = tune_gyro(data)
    held = [t for t in data if t[:2] not in TUNE_TRIALS]
    best = rows[0]
    best285 = min(rows, key=lambda r: np.mean(r[3]["285.7 Hz"]))
    picks = {"chosen": (best[1], best[2]), "best at 285.7 Hz alone": (best285[1], best285[2]),
             "trapezoid, no lag": (True, 0.0), "end sample, no lag": (False, 0.0)}
    held_cases = {"285.7 Hz": {t: data[t] for t in held}, "100 Hz": {t: resample_trial(data[t]) for t in held}}
    held_scores = {}
    for k, (trap, delay) in picks.items():
        p = SplitParams(gyro_trapezoid=trap, gyro_delay_s=delay)
        held_scores[k] = {c: [score(trs[t], run_split_with(trs[t], p))["total_rmse_deg"] for t in held]
                          for c, trs in held_cases.items()}
        print(f"held-out {k}: " + "  ".join(f"{c} {np.mean(v):.3f}" for c, v in held_scores[k].items()), flush=True)
    md = ["# BROAD: the gyro convention chosen on the tuning half", "",
          f"`{' '.join(['python', 'bench/broad.py'] + list(argv if argv is not None else sys.argv[1:]))}`"
          f" ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())})", "",
          "The split filter (`SplitParams()` otherwise) with each strapdown rule and gyro lag "
          "(`gyro_delay_s`, in samples of 285.7 Hz) on the tuning half "
          f"({', '.join(t for t in data if t[:2] in TUNE_TRIALS)}) at 285.7 Hz and resampled to 100 Hz: mean "
          "total RMSE, deg; the criterion is the mean of the two. The held-out half was scored only for the "
          "pairs named below the table.", "",
          "| rule | lag (samples) | lag (ms) | tuning 285.7 Hz | tuning 100 Hz | criterion |", "|---|---|---|---|---|---|"]
    for m, trap, delay, v in sorted(rows, key=lambda r: (not r[1], r[2])):
        md.append(f"| {'trapezoid' if trap else 'end sample'} | {delay * BROAD_RATE_HZ:.3f} | {1e3 * delay:.2f} | "
                  f"{np.mean(v['285.7 Hz']):.3f} | {np.mean(v['100 Hz']):.3f} | {m:.3f} |")
    md += ["", "Held-out half (mean total RMSE, deg):", "", "| pair | rule, lag (ms) | 285.7 Hz | 100 Hz |",
           "|---|---|---|---|"]
    for k, (trap, delay) in picks.items():
        md.append(f"| {k} | {'trapezoid' if trap else 'end sample'}, {1e3 * delay:.2f} | "
                  f"{np.mean(held_scores[k]['285.7 Hz']):.3f} | {np.mean(held_scores[k]['100 Hz']):.3f} |")
    md += ["", f"Chosen: `gyro_trapezoid={best[1]}`, `gyro_delay_s={best[2]:.6f}`.", ""]
    out_dir.mkdir(parents=True, exist_ok=True)
    _atomic_write(out_dir / "broad_gyro_tuning.md", "\n".join(md))
    _atomic_write(out_dir / "broad_gyro_tuning.json", json.dumps(
        {"tuning": [{"trapezoid": r[1], "gyro_delay_s": r[2], "criterion_deg": r[0], "per_trial": r[3]} for r in rows],
         "tuning_trials": [t for t in data if t[:2] in TUNE_TRIALS], "held_out_trials": held,
         "held_out": {k: {"trapezoid": picks[k][0], "gyro_delay_s": picks[k][1], "per_trial": v}
                      for k, v in held_scores.items()},
         "chosen": {"gyro_trapezoid": best[1], "gyro_delay_s": best[2]}}, indent=1, default=_jsonable))
    print("\n".join(md))
    return 0


def _jsonable(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


if __name__ == "__main__":
    sys.exit(main())

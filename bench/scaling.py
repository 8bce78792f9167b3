"""Scaling of the batch fusion with the recording's length: time and peak memory.

Simulated IMU data of 1, 10 and 60 minutes (``render_video=False``; the camera
measurements at 30 Hz are synthesised from the simulator's truth, not rendered). Each
duration runs in its own child process (``common.peak_rss_child``): inputs loaded and
the filter warmed up on a short session first, then ``run_fusion`` timed (median of
repeats); the call's peak memory is the resident-set high-water mark (``VmHWM``, reset
after the set-up) above the baseline; up to 10 minutes also the tracemalloc peak of a
traced call. The exponent of time (and memory) against duration is the slope of a
least-squares line in log-log; linear scaling is a slope of 1.

Run alone: ``.venv/bin/python bench/scaling.py [--quick]``.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402
from common import fmt, guarded, md_table, new_section, target  # noqa: E402

import numpy as np  # noqa: E402

#: The simulator's ground truth at 200 Hz instead of 1 kHz, so that an hour of IMU data
#: simulates in about a minute; the filter's cost does not depend on it.
SIM_OVERRIDES = {"truth_rate_hz": 200.0}

#: A log-log slope within this distance of 1 counts as linear.
LINEAR_TOLERANCE = 0.1


def fusion_job(session: str, warmup_session: str):
    """Child job: ``(setup, work)`` for one :func:`legtrack.fusion.run_fusion` call."""
    from stages import fusion_inputs
    from legtrack.fusion import run_fusion
    state = {}

    def setup():
        s_w, j_w = fusion_inputs(Path(warmup_session))
        run_fusion(s_w, j_w, "fusion", None)
        state["s"], state["j"] = fusion_inputs(Path(session))

    def work():
        run_fusion(state["s"], state["j"], "fusion", None)

    return setup, work


def loglog_slope(x, y) -> float:
    x, y = np.log(np.asarray(x, float)), np.log(np.asarray(y, float))
    return float(np.polyfit(x, y, 1)[0])


def run(quick: bool, workdir: Path) -> dict:
    section = new_section("scaling", "2. Scaling with the recording's length (batch fusion)")
    durations = (2.0, 4.0) if quick else (60.0, 600.0, 3600.0)
    repeats = 1 if quick else 3
    import legtrack.fusion  # noqa: F401  (fail early and clearly when fusion is missing)
    from legtrack.io import read_session

    t0 = time.perf_counter()
    warm = common.simulate(workdir, "walk", 3.0, render_video=False, seed=2, **SIM_OVERRIDES)
    sessions = {d: common.simulate(workdir, "walk", d, render_video=False, seed=1, **SIM_OVERRIDES)
                for d in durations}
    section["notes"].append(f"simulating the IMU sessions ({', '.join(f'{d:g} s' for d in durations)}, ground truth "
                            f"at {SIM_OVERRIDES['truth_rate_hz']:g} Hz) took {time.perf_counter() - t0:.0f} s "
                            "(or was cached; not timed)")
    res = {}
    for d in durations:
        # repeats until 40 s have been spent; the traced (slow) call only up to 10 minutes
        r = guarded(section, f"fusion on {d:g} s", lambda d=d: common.peak_rss_child(
            "scaling", "fusion_job", {"session": str(sessions[d]), "warmup_session": str(warm)},
            repeats=repeats, max_s=40.0, trace=quick or d <= 600, timeout_s=900))
        # the peak in a second child with glibc's mmap threshold fixed (common.peak_rss_child):
        # with the default, short recordings re-used memory the set-up had freed and
        # resident, and their peak read low (the exponent then 1.10 with linear arrays)
        m = guarded(section, f"fusion on {d:g} s (memory)", lambda d=d: common.peak_rss_child(
            "scaling", "fusion_job", {"session": str(sessions[d]), "warmup_session": str(warm)},
            repeats=1, max_s=40.0, trace=False, timeout_s=900, fixed_mmap=True))
        if r is not None and m is not None:
            for key in ("peak_growth_MiB", "baseline_rss_MiB", "peak_rss_MiB", "peak_method"):
                r[key] = m[key]
            r["peak_method"] = f"{m['peak_method']}, glibc mmap threshold fixed at 64 KiB (separate child)"
        if r is not None:
            r["samples"] = len(read_session(sessions[d], load_reference=False).imu["thigh"])
            res[d] = r
    rows = []
    for d, r in res.items():
        n, tm = r["samples"], r["timing"]
        sps = n / tm["median_s"]
        tr = r["tracemalloc_peak_MiB"]
        section["figures"][f"fusion_{d:g}s"] = common.figure(
            tm["median_s"], "s", f"run_fusion on {d:g} s", tm, samples=n, samples_per_s=sps,
            peak_growth_MiB=r["peak_growth_MiB"], baseline_rss_MiB=r["baseline_rss_MiB"],
            peak_rss_MiB=r["peak_rss_MiB"], peak_method=r["peak_method"], tracemalloc_peak_MiB=tr)
        rows.append([f"{d / 60:g} min", f"{n:,}", f"{tm['median_s']:.3f} s (x{tm['repeats']})", fmt(sps),
                     f"{r['peak_growth_MiB']:.1f}", f"{1024 * r['peak_growth_MiB'] / (n / 1000):.0f}",
                     f"{r['baseline_rss_MiB']:.0f}", "-" if tr is None else f"{tr:.1f}"])
    method = next(iter(res.values()))["peak_method"] if res else ""
    md = [f"Peak memory of the call: resident set above the baseline (inputs loaded, filter warmed up), "
          f"measured as {method}.", "",
          md_table(["duration", "IMU samples", "time (median, x repeats)", "samples/s", "peak memory MiB",
                    "KiB per 1000 samples", "baseline RSS MiB", "tracemalloc peak MiB"], rows)]
    if len(res) >= 2:
        ds = sorted(res)
        slope_t = loglog_slope(ds, [res[d]["timing"]["median_s"] for d in ds])
        section["figures"]["time_exponent"] = common.figure(slope_t, "", "log-log slope of time vs duration")
        md += ["", f"**Time grows as duration^{slope_t:.2f}** (least-squares slope of log time against log duration "
               f"over {', '.join(f'{d:g}' for d in ds)} s; 1 = linear; fixed per-call costs pull it below 1)."]
        ok = slope_t <= 1.0 + LINEAR_TOLERANCE
        section["targets"].append({
            "name": f"linear scaling: fusion time ~ duration^k with k <= {1 + LINEAR_TOLERANCE:g}",
            "threshold": 1.0 + LINEAR_TOLERANCE, "unit": "", "measured": slope_t, "met": bool(ok),
            "verdict": (f"met (k = {slope_t:.2f})" if ok else
                        f"missed by {slope_t - 1.0 - LINEAR_TOLERANCE:.2f} (k = {slope_t:.2f})")})
        dm = [d for d in ds if res[d]["peak_growth_MiB"] > 1.0]
        if len(dm) >= 2:
            slope_m = loglog_slope(dm, [res[d]["peak_growth_MiB"] for d in dm])
            section["figures"]["memory_exponent"] = common.figure(
                slope_m, "", "log-log slope of the call's peak memory vs duration")
            md.append(f"**Peak memory grows as duration^{slope_m:.2f}** "
                      f"({', '.join(f'{d:g}' for d in dm)} s).")
            okm = slope_m <= 1.0 + LINEAR_TOLERANCE
            section["targets"].append({
                "name": f"memory linear in duration for batch (exponent <= {1 + LINEAR_TOLERANCE:g})",
                "threshold": 1.0 + LINEAR_TOLERANCE, "unit": "", "measured": slope_m, "met": bool(okm),
                "verdict": f"met (k = {slope_m:.2f})" if okm else f"missed (k = {slope_m:.2f})"})
        dt = [d for d in ds if res[d]["tracemalloc_peak_MiB"]]
        if len(dt) >= 2:
            slope_h = loglog_slope(dt, [res[d]["tracemalloc_peak_MiB"] for d in dt])
            section["figures"]["heap_exponent"] = common.figure(slope_h, "", "log-log slope of tracemalloc peak")
            md.append(f"The traced heap peak grows as duration^{slope_h:.2f} ({', '.join(f'{d:g}' for d in dt)} s).")
    else:
        section["targets"].append(target("linear scaling of fusion time with duration", None, 1.0, ""))
    section["markdown"] = "\n".join(md)
    return section


if __name__ == "__main__":
    raise SystemExit(common.script_main(run, "2. Scaling with the recording's length (batch fusion)"))

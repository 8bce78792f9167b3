"""Run every benchmark in one go and write ``bench/results.md`` and ``bench/results.json``.

``make bench`` runs ``.venv/bin/python bench/run_all.py``. Each script runs in its own
child process (one thread: ``OPENBLAS_NUM_THREADS=1`` etc., see ``common.pin_threads``)
with a time budget; they share one scratch folder so a simulated session is made once.
A script that fails or runs out of time is reported as such; the others still run.

``bench/validation.py`` runs last, with a budget of its own (:data:`VALIDATION_BUDGET_S`):
it writes ``bench/validation_results.{md,json}`` as well as its section.

Options: ``--quick`` (smoke sizes, a few seconds per script; writes to a temporary
folder unless ``--out`` is given), ``--only NAME ...``, ``--budget-s`` (whole run),
``--out PREFIX`` (``PREFIX.md`` and ``PREFIX.json``; default ``bench/results``).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402
from common import BENCH_DIR, ROOT, md_table  # noqa: E402

#: The scripts in run order.
SCRIPTS = ("stages", "scaling", "peers", "accuracy", "broad", "batch", "latency", "validation")
#: (section, figure key) -> label of the summary table at the top of results.md.
HEADLINE = (
    (("stages", "fusion_sps"), "EKF fusion, `run_fusion` (60 s, camera at 30 Hz)"),
    (("stages", "fusion_kernel_sps"), "EKF fusion, numba kernel alone"),
    (("peers", "ekf/ratio_ours_vs_filterpy"), "ours / FilterPy (same model)"),
    (("peers", "ekf/ratio_kernel_vs_numpy"), "numba kernel / NumPy reference"),
    (("peers", "ekf/agreement_filterpy_max_angle_deg"), "FilterPy vs ours, largest orientation difference"),
    (("stages", "detection_fps"), "marker detection + identification"),
    (("stages", "decode_fps"), "video decoding (640x480)"),
    (("stages", "e2e_rtf"), "end to end, `track` on 60 s (with decoding)"),
    (("stages", "textured/camera_stage_fps"), "textured walk: camera stage with decoding (target 600)"),
    (("stages", "textured/camera_stage_whole_frame_fps"), "textured walk: camera stage, whole-frame search"),
    (("stages", "textured/decode_1thread_fps"), "textured walk: decode alone, 1 thread"),
    (("stages", "textured/decode_2thread_fps"), "textured walk: decode alone, 2 threads"),
    (("stages", "textured/track_process_rtf"), "textured 34 s walk: `legtrack track` process (target 30x)"),
    (("stages", "gd_sps"), "gradient-descent orientation"),
    (("scaling", "time_exponent"), "fusion time ~ duration^k, k ="),
    (("scaling", "memory_exponent"), "fusion peak memory ~ duration^k, k ="),
    (("accuracy", "walk/fusion/overall/xz"), "walk: fusion 2D RMSE knee+ankle (paper 3.1 cm)"),
    (("accuracy", "walk/fusion/overall/Y"), "walk: fusion depth RMSE (paper 5.6 cm)"),
    (("accuracy", "run/fusion/overall/xz"), "run: fusion 2D RMSE knee+ankle (paper 6.4 cm)"),
    (("accuracy", "run/fusion/overall/Y"), "run: fusion depth RMSE (paper 8.4 cm)"),
    (("batch", "sessions_per_minute_1_jobs"), "`legtrack batch --jobs 1` (8 walks of 6 s, every mode)"),
    (("batch", "sessions_per_minute_2_jobs"), "`legtrack batch --jobs 2`"),
    (("latency", "imu_sample_p99_ms"), "live: per IMU sample p99 (target 1 ms)"),
    (("latency", "camera_frame_p99_ms"), "live: per 640x480 frame p99 (target 15 ms)"),
    (("latency", "end_to_end_p50_ms"), "live: sample to row written, p50"),
)
#: Seconds of budget left for ``bench/broad.py`` to run in its full form.
FULL_BROAD_S = 150.0
#: ``bench/validation.py`` (the validation and tuning families: 44 sessions with video) runs
#: after the others with a budget of its own, outside ``--budget-s``: its time is reported
#: beside the 10-minute target, not in it (measured under a load average of 10-19 on the
#: 2-core machine: 206 s to track and evaluate its 44 cached sessions; a cold cache adds
#: 38 minutes of simulation; docs/benchmarks.md).
VALIDATION_BUDGET_S = 3600.0
#: The whole-run budget when the session cache holds no session of the current simulator (a
#: fresh clone, or the simulator changed): the scripts then simulate their sessions first (the
#: 60-minute scaling walk, the peers' sessions), which the default budget, measured with the
#: sessions cached, does not hold (on a freshly booted machine `scaling` and `peers` ran out of
#: it). The 10-minute target is judged on a run with the sessions cached.
COLD_CACHE_BUDGET_S = 1500.0


def cold_session_cache(cache) -> bool:
    """True when ``cache`` (a folder, or None for no cache) holds no session simulated by the
    current simulator source (the cache keys end with its hash)."""
    if cache is None:
        return False
    cache = Path(cache)
    tag = common._simulator_hash()
    return not (cache.is_dir() and any(p.name.endswith(tag) for p in cache.iterdir()))


def run_script(name: str, quick: bool, workdir: Path, timeout_s: float) -> dict:
    """Run ``bench/<name>.py`` in a child; return its section (or an error section)."""
    out_json = workdir / f"section_{name}.json"
    out_json.unlink(missing_ok=True)
    if name == "broad":
        return run_broad(quick, workdir, timeout_s)
    cmd = [sys.executable, str(BENCH_DIR / f"{name}.py"), "--json", str(out_json),
           "--workdir", str(workdir / "work")]
    if quick:
        cmd.append("--quick")
    elif name == "latency":       # the 10-minute stream is `bench/latency.py` alone (docs/live.md)
        import latency
        cmd += ["--minutes", str(latency.LONG_MINUTES_MAKE_BENCH)]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s, env=os.environ)
        rc, stderr = proc.returncode, proc.stderr
    except subprocess.TimeoutExpired as exc:
        rc, stderr = None, (exc.stderr or b"").decode(errors="replace") if isinstance(exc.stderr, bytes) else (exc.stderr or "")
    elapsed = time.perf_counter() - t0
    if out_json.is_file():
        section = json.loads(out_json.read_text())
    else:
        why = f"timed out after {timeout_s:.0f} s" if rc is None else f"exited with code {rc}"
        section = {"name": name, "title": name, "status": "error", "figures": {}, "targets": [],
                   "notes": [], "markdown": "", "missing": [f"bench/{name}.py {why}: {stderr[-1500:]}"]}
    section["wall_s"] = elapsed
    return section


def run_broad(quick: bool, workdir: Path, timeout_s: float) -> dict:
    """The imu engineer's BROAD orientation benchmark (``bench/broad.py``), if present.

    It is not ours to change: it runs as a child writing into the scratch folder
    (``--out-dir``; the committed ``bench/broad_results.*`` are left alone). Full run: all
    trials; quick run: one trial, ``--quick``. Its markdown summary is included as it stands.
    """
    section = common.new_section("broad", "5. Orientation accuracy on BROAD (bench/broad.py)")
    script = BENCH_DIR / "broad.py"
    if not script.is_file():
        common.note_missing(section, "bench/broad.py does not exist (imu engineer's)")
        section["status"] = "missing"
        return section
    if not (common.SHARED / "data" / "broad").is_dir():
        common.note_missing(section, f"BROAD data not found at {common.SHARED / 'data' / 'broad'}")
        section["status"] = "missing"
        return section
    out_dir = workdir / "broad"
    # full form (all trials, both rates) when the budget allows, else its quick form
    form = ["01", "--quick"] if quick else ([] if timeout_s >= FULL_BROAD_S else ["--quick"])
    cmd = [sys.executable, str(script)] + form + ["--out-dir", str(out_dir)]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s, env=os.environ)
    except subprocess.TimeoutExpired:
        common.note_missing(section, f"bench/broad.py timed out after {timeout_s:.0f} s")
        section["status"] = "error"
        section["wall_s"] = time.perf_counter() - t0
        return section
    section["wall_s"] = time.perf_counter() - t0
    section["figures"]["broad/wall_s"] = common.figure(section["wall_s"], "s", "bench/broad.py wall time")
    if proc.returncode != 0:
        common.note_missing(section, f"bench/broad.py exited with {proc.returncode}: {proc.stderr[-1500:]}")
        section["status"] = "error"
        return section
    mds = sorted(out_dir.glob("broad_results*.md"))
    if not mds:
        common.note_missing(section, "bench/broad.py wrote no broad_results*.md")
        section["status"] = "partial"
        body = proc.stdout.strip()[-6000:]
    else:
        body = mds[0].read_text()
    jsons = sorted(out_dir.glob("broad_results*.json"))
    if jsons:
        section["broad_json"] = json.loads(jsons[0].read_text()).get("cases", {})
        section["broad_json"] = {c: {"groups": v.get("groups"), "runtime_s": v.get("runtime_s"),
                                     "n_samples": v.get("n_samples")} for c, v in section["broad_json"].items()}
    # demote its headings below ours
    body = "\n".join(("##" + ln) if ln.startswith("#") else ln for ln in body.splitlines())
    cmdline = " ".join(["bench/broad.py"] + form)
    section["notes"].append(f"run as `{cmdline}` ({'full' if not form else 'quick'} form; the full form runs "
                            f"when at least {FULL_BROAD_S:.0f} s of the budget remain)")
    section["markdown"] = f"`{cmdline}`, {section['wall_s']:.0f} s, its own summary:\n\n{body}\n"
    return section


def render(machine: dict, machine_end: dict, sections: list, total_s: float, quick: bool) -> str:
    v = machine["versions"]
    lines = ["# legtrack benchmarks", "",
             f"Generated by `make bench` (`bench/run_all.py{' --quick' if quick else ''}`) on "
             f"{machine['date_utc']}, commit {machine['git_commit']}, in {total_s:.0f} s.",
             "Every figure is the median of repeated runs; every ratio is measured in the same run "
             "(interleaved calls). The machine was shared with other jobs: see the load average.", "",
             md_table(["machine", ""], [
                 ["CPU", f"{machine['cpu_model']} ({machine['cpu_count']} logical CPUs, affinity {machine['cpu_affinity']})"],
                 ["platform", machine["platform"]], ["python", machine["python"]],
                 ["numpy / numba / scipy", f"{v['numpy']} / {v['numba']} / {v['scipy']}"],
                 ["opencv", v["opencv-python-headless"]],
                 ["filterpy / vqf / imufusion", f"{v['filterpy']} / {v['vqf']} / {v['imufusion']}"],
                 ["thread env", ", ".join(f"{k}={machine['env'][k]}" for k in common.THREAD_ENV)],
                 ["simulated sessions", f"cached in {machine.get('session_cache')} (reused while the simulator's "
                  "source is unchanged)" if machine.get("session_cache") else "simulated afresh in a scratch folder"],
                 ["load average (1/5/15 min) at start", " / ".join(f"{x:.2f}" for x in machine["loadavg"] or [])],
                 ["load average at end", " / ".join(f"{x:.2f}" for x in machine_end["loadavg"] or [])],
             ]), ""]
    targets = [t for s in sections for t in s.get("targets", [])]
    lines += ["## Targets", ""]
    tr = [[t["name"], t["verdict"]] for t in targets]
    partial = [s["name"] for s in sections] != list(SCRIPTS)
    val_s = sum(s.get("wall_s", 0.0) for s in sections if s["name"] == "validation")
    core_s = total_s - val_s
    tr.append(["`make bench` under 10 minutes on this machine (without the validation family)",
               ("met" if core_s < 600 else f"missed by {100 * (core_s - 600) / 600:.0f}%") + f" ({core_s:.0f} s"
               + (f"; the validation family took {val_s:.0f} s more" if val_s else "") + ")"
               + (" (quick mode: not the real figure)" if quick else "")
               + (" (not every script ran: not the real figure)" if partial else "")
               + (" (the session cache was cold: sessions simulated in this run, not the real figure)"
                  if machine.get("session_cache_cold") else "")])
    lines += [md_table(["target", "verdict"], tr), ""]
    head = []
    figs = {(s["name"], k): f for s in sections for k, f in s.get("figures", {}).items()}
    for (sec, key), label in HEADLINE:
        f = figs.get((sec, key))
        if f is not None:
            head.append([label, f"{common.fmt(f['value'])} {f['unit']}".strip()])
    if head:
        lines += ["## Headline numbers", "", md_table(["", "median (this run)"], head), ""]
    status = [[s["name"], s["status"], f"{s.get('wall_s', s.get('elapsed_s', 0)):.0f} s",
               "; ".join(s.get("missing", []))[:300] or "-"] for s in sections]
    lines += [md_table(["section", "status", "time", "not measured"], status), ""]
    for s in sections:
        lines.append(common.render_section(s))
    return "\n".join(lines)


def main() -> int:
    p = argparse.ArgumentParser(description="Run all legtrack benchmarks")
    p.add_argument("--quick", action="store_true", help="smoke sizes (seconds per script)")
    p.add_argument("--only", nargs="+", choices=SCRIPTS, help="run only these scripts")
    p.add_argument("--budget-s", type=float, default=None,
                   help=f"whole-run time budget, s (default 570; {COLD_CACHE_BUDGET_S:.0f} when the session cache is cold)")
    p.add_argument("--out", type=Path, help="output prefix (default bench/results; quick: a temporary folder)")
    p.add_argument("--workdir", type=Path, help="scratch folder (default: temporary)")
    p.add_argument("--no-cache", action="store_true",
                   help="simulate every session afresh (default: reuse bench/.cache; quick mode never caches)")
    args = p.parse_args()
    t_start = time.perf_counter()
    machine = common.machine_info()
    names = args.only or SCRIPTS
    if not args.quick and not args.no_cache:
        os.environ.setdefault("LEGTRACK_BENCH_CACHE", str(BENCH_DIR / ".cache"))
    elif args.quick:
        os.environ.pop("LEGTRACK_BENCH_CACHE", None)
    machine["session_cache"] = os.environ.get("LEGTRACK_BENCH_CACHE")
    machine["session_cache_cold"] = cold = (not args.quick) and cold_session_cache(machine["session_cache"])
    if args.budget_s is None:
        args.budget_s = COLD_CACHE_BUDGET_S if cold else 570.0
        if cold:
            print(f"[bench] no session of this simulator in {machine['session_cache']}: the scripts simulate "
                  f"theirs first; budget {args.budget_s:.0f} s (the 10-minute target needs the sessions cached: "
                  "run `make bench` again)", flush=True)
    # the least each later script needs (s, a full run on the 2-core machine): a script may
    # use the remaining budget minus what the later ones need
    reserve = {"stages": 60.0, "scaling": 60.0, "peers": 45.0, "accuracy": 45.0, "broad": 20.0, "batch": 60.0,
               "latency": 60.0, "validation": 0.0}
    if args.quick:
        # smoke mode: tiny sizes, but the first script may pay every numba compilation (a cold
        # cache on a fresh clone takes about a minute), so don't starve it for the later ones
        reserve = {k: 10.0 for k in reserve}
    with tempfile.TemporaryDirectory(prefix="legtrack-bench-") as tmp:
        workdir = args.workdir or Path(tmp)
        workdir.mkdir(parents=True, exist_ok=True)
        out = args.out or (workdir / "results" if args.quick else BENCH_DIR / "results")
        sections = []
        for i, name in enumerate(names):
            remaining = args.budget_s - (time.perf_counter() - t_start)
            later = sum(reserve[n] for n in names[i + 1:])
            allowed = max(20.0, remaining - later)
            if name == "validation" and not args.quick:
                allowed = VALIDATION_BUDGET_S
            print(f"[bench] {name} (up to {allowed:.0f} s) ...", flush=True)
            sec = run_script(name, args.quick, workdir, allowed)
            print(f"[bench] {name}: {sec['status']} in {sec.get('wall_s', 0):.0f} s", flush=True)
            sections.append(sec)
        total = time.perf_counter() - t_start
        machine_end = common.machine_info()
        md = render(machine, machine_end, sections, total, args.quick)
        out.parent.mkdir(parents=True, exist_ok=True)
        Path(str(out) + ".md").write_text(md)
        Path(str(out) + ".json").write_text(json.dumps(
            {"machine": machine, "machine_end": machine_end, "quick": args.quick, "total_s": total,
             "targets": [t for s in sections for t in s.get("targets", [])], "sections": sections},
            indent=1, default=common._json_default))
        print(md)
        print(f"[bench] wrote {out}.md and {out}.json in {total:.0f} s")
        if args.quick and args.out is None:
            print("[bench] (quick mode: the files above are in a temporary folder, now removed)")
    return 0 if all(s["status"] != "error" for s in sections) else 1


if __name__ == "__main__":
    raise SystemExit(main())

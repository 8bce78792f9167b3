"""Throughput of ``legtrack batch``: sessions per minute on this machine with 1 and 2 jobs
(and on a local two-worker Dask cluster).

A root of simulated sessions (walks with video: every mode, and a reference, so each
task tracks and evaluates) is batched into a fresh output folder with ``--jobs 1`` and
``--jobs 2``, in child processes exactly as the CLI runs it; the figure is sessions per
minute of the batch's wall time (pool start-up included). A resumed run (every session
current) is timed too: its cost is hashing the inputs.

Run alone: ``.venv/bin/python bench/batch.py [--quick]``.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402
from common import ROOT, fmt, md_table, new_section  # noqa: E402


def _batch(root: Path, out: Path, jobs: int, scheduler: str | None = None) -> float:
    shutil.rmtree(out, ignore_errors=True)
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", ""))
    where = ["--scheduler", scheduler] if scheduler else ["--jobs", str(jobs)]
    cmd = [sys.executable, "-m", "legtrack.cli.main", "batch", str(root), "--out", str(out), *where, "--quiet"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"legtrack batch {' '.join(where)} exited {proc.returncode}: {proc.stderr[-800:]}")
    return wall


def _dask_figure(section: dict, root: Path, workdir: Path, n: int) -> list:
    """The same batch on a local Dask cluster of 2 single-threaded worker processes (started
    beforehand: the figure is the batch, not the cluster's start-up)."""
    from dask.distributed import LocalCluster
    env = {"PYTHONPATH": str(ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", "")}
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, env=env) as c:
        wall = _batch(root, workdir / "batch_out_dask", 2, scheduler=c.scheduler_address)
    spm = 60.0 * n / wall
    section["figures"]["sessions_per_minute_dask_2_workers"] = common.figure(
        spm, "sessions/min", f"legtrack batch --scheduler (LocalCluster, 2 workers): {n} sessions")
    return ["`--scheduler` (Dask LocalCluster, 2 workers)", f"{wall:.1f} s", fmt(spm)]


def _autogroup_note() -> str:
    """The load and, when the kernel groups processes by session for scheduling, that fact."""
    try:
        load = os.getloadavg()[0]
        auto = Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() == "1"
    except OSError:
        return ""
    return (f" (1-minute load average {load:.1f} on {os.cpu_count()} cores"
            + ("; the kernel's autogroup scheduling is on, so every process of one session shares that "
               "session's CPU share against the other sessions: a second worker gains only idle cores" if auto
               else "") + ")")


def run(quick: bool, workdir: Path) -> dict:
    section = new_section("batch", "6. Many sessions: `legtrack batch` throughput")
    import legtrack.batch  # noqa: F401  (fail early and clearly when batch is missing)
    n, duration, video = (2, 2.0, False) if quick else (8, 6.0, True)
    root = workdir / "batch_root"
    shutil.rmtree(root, ignore_errors=True)
    root.mkdir(parents=True)
    for i in range(n):
        s = common.simulate(workdir, "walk", duration, video, seed=100 + i, static_s=0.5)
        shutil.copytree(s, root / f"s{i}", ignore=shutil.ignore_patterns(".complete"))
    rows = []
    for jobs in (1, 2):
        wall = _batch(root, workdir / f"batch_out_{jobs}", jobs)
        spm = 60.0 * n / wall
        section["figures"][f"sessions_per_minute_{jobs}_jobs"] = common.figure(
            spm, "sessions/min", f"legtrack batch --jobs {jobs}: {n} sessions of {duration:g} s, "
                                 f"{'every mode' if video else 'imu mode'}")
        rows.append([f"`--jobs {jobs}`", f"{wall:.1f} s", fmt(spm)])
    if not quick:  # the cluster's start-up is seconds the smoke run does not have
        dask_row = common.guarded(section, "Dask LocalCluster batch", lambda: _dask_figure(section, root, workdir, n))
        if dask_row:
            rows.append(dask_row)
    t0 = time.perf_counter()
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "-m", "legtrack.cli.main", "batch", str(root), "--out",
                           str(workdir / "batch_out_2"), "--jobs", "2", "--quiet"],
                          env=env, capture_output=True, text=True, timeout=900)
    resumed = time.perf_counter() - t0
    if proc.returncode == 0 and f"0 done, {n} skipped" in proc.stdout:
        section["figures"]["resume_s"] = common.figure(resumed, "s", f"a resumed batch with all {n} sessions current")
        rows.append(["`--jobs 2`, resumed (all current)", f"{resumed:.1f} s", fmt(60.0 * n / resumed)])
    else:
        common.note_missing(section, f"the resumed batch did not skip every session: {proc.stdout[-300:]}")
    f1 = section["figures"]["sessions_per_minute_1_jobs"]["value"]
    f2 = section["figures"]["sessions_per_minute_2_jobs"]["value"]
    section["figures"]["speedup_2_jobs"] = common.figure(f2 / f1, "x", "2 jobs / 1 job")
    section["markdown"] = "\n".join([
        f"{n} simulated walks of {duration:g} s "
        + ("with video (camera, imu and fusion modes" if video else "without video (imu mode")
        + f", evaluated against the reference), batched into an empty folder; wall time of the whole `legtrack batch` command "
        f"(pool start-up included). The machine is shared: 2 jobs on 2 cores gain only what the other "
        f"jobs leave free{_autogroup_note()}.", "",
        md_table(["run", "wall", "sessions / min"], rows), "",
        f"2 jobs / 1 job: **{f2 / f1:.2f}x**."])
    return section


if __name__ == "__main__":
    raise SystemExit(common.script_main(run, "6. Many sessions: `legtrack batch` throughput"))

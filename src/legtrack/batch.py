"""Many sessions at once: every session folder under a root tracked into its own results folder.

:func:`run_batch` finds the session folders (every folder with a ``session.toml``) under
``root``, and runs one task per session (:func:`run_session`) on a local process pool or
on a Dask cluster. A task tracks the session into ``out/<session path relative to
root>`` (:func:`legtrack.pipeline.track`), evaluates it when it has a reference
(``evaluation.json`` beside), and returns one summary row. It never raises: a failing
session gives a row with its one-line error and the batch carries on.

Resuming: a session whose results folder has a ``run.json`` with the session's
``session_sha256`` and the batch's ``parameters_sha256`` (and, with a reference, an
``evaluation.json``) is skipped and its row read from those files. ``track`` writes
``run.json`` last and atomically, so a killed batch leaves each session either done or
to do, never half done.

``out/summary.csv`` and ``out/summary.md`` hold one row per session and an overall table;
they are rewritten after every finished session.
"""
from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from tqdm import tqdm

from .errors import LegtrackError, UsageError
from .io import read_session
from .io.csvio import atomic_write_text
from .io.opensim import OpenSimParams

#: Summary columns, in order (then one ``rmse_<mode>_<joint>_cm`` column per mode and joint).
BASE_COLUMNS = ("session", "status", "duration_s", "modes", "mount_thigh_deg", "mount_shank_deg",
                "sync_camera_offset_s", "sync_camera_drift_ppm", "sync_reference_offset_s",
                "sync_reference_drift_ppm", "faults", "warnings", "error", "wall_s")
RMSE_MODES = ("imu", "camera", "fusion")
RMSE_JOINTS = ("hip", "knee", "ankle")
RMSE_COLUMNS = tuple(f"rmse_{m}_{j}_cm" for m in RMSE_MODES for j in RMSE_JOINTS)
COLUMNS = BASE_COLUMNS[:-2] + RMSE_COLUMNS + BASE_COLUMNS[-2:]


@dataclass(frozen=True)
class BatchParams:
    """What every session of a batch is tracked with.

    Attributes
    ----------
    preset : {"default", "paper"}
        As ``legtrack track --preset``.
    modes : tuple of str or None
        None: every mode each session allows.
    opensim : OpenSimParams
        Units and conventions of the OpenSim-ready files.
    sync : bool
        Put the camera's and reference's times on the IMU clock (as ``legtrack track``;
        ``False`` is ``--no-sync``).
    """

    preset: str = "default"
    modes: tuple | None = None
    opensim: OpenSimParams = field(default_factory=OpenSimParams)
    sync: bool = True


def find_sessions(root, exclude=None) -> list:
    """Session folders (with a ``session.toml``) under ``root``, sorted; ``exclude`` (a folder) and
    everything under it is skipped (the batch's own output when it lies inside ``root``)."""
    root = Path(root)
    ex = Path(exclude).resolve() if exclude is not None else None
    out = []
    for p in sorted(root.rglob("session.toml")):
        d = p.parent
        if ex is not None and (d.resolve() == ex or ex in d.resolve().parents):
            continue
        if any(part.startswith(".") for part in d.relative_to(root).parts):
            continue
        out.append(d)
    return out


def session_key(root, session_dir) -> str:
    """The session's name in the summary: its path relative to ``root`` (``/``-separated)."""
    rel = Path(session_dir).resolve().relative_to(Path(root).resolve())
    return rel.as_posix() if rel.parts else Path(root).resolve().name


def _one_line(e: BaseException) -> str:
    text = str(e) if isinstance(e, LegtrackError) else f"internal error: {type(e).__name__}: {e}"
    return " ".join(text.split())


def _read_json(p: Path):
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def run_session(session_dir: str, out_dir: str, key: str, params: BatchParams) -> dict:
    """One batch task: track (and evaluate) one session unless its results are current.

    Returns
    -------
    dict
        The session's summary row (:data:`COLUMNS`); ``status`` is ``"done"``, ``"skipped"``
        or ``"failed"`` (then ``error`` holds the one-line message).
    """
    from .evaluation.evaluate import evaluate
    from .pipeline import MODES, parameters_sha256, session_hash, track
    t0 = time.perf_counter()
    row: dict = {"session": key, "status": "failed"}
    try:
        session = read_session(session_dir, load_reference=False)
        cfg = session.config
        modes = params.modes or (MODES if cfg.camera is not None else ("imu",))
        want = (session_hash(SimpleNamespace(root=session.root, config=cfg)),
                parameters_sha256(params.preset, modes, params.opensim, params.sync))
        out = Path(out_dir)
        run = _read_json(out / "run.json")
        done = isinstance(run, dict) and (run.get("session_sha256"), run.get("parameters_sha256")) == want
        ev = _read_json(out / "evaluation.json") if cfg.reference is not None else None
        if done and (cfg.reference is None or ev is not None):
            row["status"] = "skipped"
        else:
            if not done:
                run = track(session_dir, out, modes=modes, preset=params.preset, progress=False,
                            sync=params.sync, opensim=params.opensim)
            if cfg.reference is not None:
                ev = evaluate(session_dir, out).to_dict()
                atomic_json(out / "evaluation.json", ev)
            row["status"] = "done"
        row.update(_row_from_results(session, run, ev))
    except Exception as e:  # noqa: BLE001 - the batch reports every failure as one row and carries on
        row["error"] = _one_line(e)
    row["wall_s"] = time.perf_counter() - t0
    return {c: row.get(c) for c in COLUMNS}


def atomic_json(path: Path, doc) -> None:
    atomic_write_text(path, json.dumps(doc, indent=1, allow_nan=True) + "\n")


def _row_from_results(session, run: dict, ev: dict | None) -> dict:
    t0 = min(float(r.time_s[0]) for r in session.imu.values())
    t1 = max(float(r.time_s[-1]) for r in session.imu.values())
    modes = [m for m in RMSE_MODES if m in (run.get("modes") or {})]
    row: dict = {"duration_s": t1 - t0, "modes": "+".join(modes), "warnings": len(run.get("warnings") or [])}
    row["faults"] = sum(_fault_total(run["modes"][m].get("fault_counts")) for m in modes)
    for m in ("fusion", "imu"):  # the mounting correction the fusion learnt, fusion first
        mnt = (run.get("modes") or {}).get(m, {}).get("mounting_correction_deg")
        if mnt:
            for seg in ("thigh", "shank"):
                if seg in mnt:
                    row[f"mount_{seg}_deg"] = math.hypot(mnt[seg]["t_y"], mnt[seg]["t_z"])
            break
    for dev in ("camera", "reference"):
        c = (run.get("clocks") or {}).get(dev) or {}
        row[f"sync_{dev}_offset_s"] = c.get("offset_s")
        row[f"sync_{dev}_drift_ppm"] = c.get("drift_ppm")
    if ev:
        pos = (ev.get("position") or {}).get("all") or {}
        for m in RMSE_MODES:
            joints = (pos.get(m) or {}).get("joints") or {}
            for j in RMSE_JOINTS:
                v = (joints.get(j) or {}).get("norm")
                row[f"rmse_{m}_{j}_cm"] = None if v is None or not np.isfinite(v) else float(v)
    return row


def _fault_total(counts) -> int:
    """Sum of a mode's ``fault_counts`` (run.json), without its totals (``output_rows``,
    ``*_samples``, ``camera_frames``) and durations (``*_s``)."""
    total = 0
    for k, v in (counts or {}).items():
        if k == "output_rows" or k == "camera_frames" or k.endswith("_samples") or k.endswith("_s"):
            continue
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
            total += int(v)
    return total


# ----------------------------------------------------------------------------- summaries

def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.4g}"
    return str(v)


def overall(rows: list) -> dict:
    """The overall table: counts, total recorded and wall time, sessions per minute, mean RMSE."""
    ok = [r for r in rows if r["status"] in ("done", "skipped")]
    out = {"sessions": len(rows), "done": sum(r["status"] == "done" for r in rows),
           "skipped": sum(r["status"] == "skipped" for r in rows),
           "failed": sum(r["status"] == "failed" for r in rows),
           "recorded_s": sum(r["duration_s"] or 0.0 for r in ok),
           "faults": sum(r["faults"] or 0 for r in ok), "warnings": sum(r["warnings"] or 0 for r in ok)}
    for c in RMSE_COLUMNS:
        vals = [r[c] for r in ok if r.get(c) is not None]
        if vals:
            out[f"mean_{c}"] = sum(vals) / len(vals)
    return out


def summary_csv(rows: list) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for r in rows:
        w.writerow([_cell(r.get(c)) for c in COLUMNS])
    return buf.getvalue()


def summary_md(rows: list, tot: dict, wall_s: float | None = None) -> str:
    used = [c for c in COLUMNS if any(r.get(c) not in (None, "") for r in rows)]
    lines = ["# legtrack batch summary", "", "| " + " | ".join(used) + " |", "|" + "---|" * len(used)]
    for r in rows:
        lines.append("| " + " | ".join(_cell(r.get(c)).replace("|", "\\|") for c in used) + " |")
    lines += ["", "## Overall", "", "| quantity | value |", "|---|---|"]
    for k, v in tot.items():
        lines.append(f"| {k} | {_cell(v)} |")
    if wall_s is not None:
        lines.append(f"| batch_wall_s | {_cell(wall_s)} |")
        if wall_s > 0:
            lines.append(f"| sessions_per_minute | {_cell(60.0 * tot['sessions'] / wall_s)} |")
    return "\n".join(lines) + "\n"


def write_summaries(out: Path, rows: list, wall_s: float | None = None) -> None:
    rows = sorted(rows, key=lambda r: r["session"])
    atomic_write_text(out / "summary.csv", summary_csv(rows))
    atomic_write_text(out / "summary.md", summary_md(rows, overall(rows), wall_s))


# ----------------------------------------------------------------------------- executors

#: Thread-count variables of the numerical libraries, set for the pool's workers.
THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


def _limit_threads(n: int) -> None:
    """Pool initializer: OpenCV on ``n`` threads (the variables of :data:`THREAD_ENV` are set
    before the worker starts, so the libraries read them at import)."""
    import cv2
    cv2.setNumThreads(n)


@contextlib.contextmanager
def process_pool(jobs: int):
    """A local process pool of ``jobs`` workers (spawned), each limited to ``cores // jobs``
    threads so that the workers do not oversubscribe the cores. The thread variables are set
    in this process's environment while the pool lives (the workers start at the first
    submit) and restored after."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    threads = max(1, (os.cpu_count() or 1) // jobs)
    saved = {k: os.environ.get(k) for k in THREAD_ENV}
    os.environ.update({k: str(threads) for k in THREAD_ENV if k not in os.environ})
    try:
        with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"),
                                 initializer=_limit_threads, initargs=(threads,)) as pool:
            yield pool
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)


def _pool_results(tasks: list, jobs: int):
    """Yield each task's row as it finishes, on :func:`process_pool`'s ``jobs`` workers."""
    from concurrent.futures import as_completed
    with process_pool(jobs) as pool:
        futures = [pool.submit(run_session, *t) for t in tasks]
        for f in as_completed(futures):
            yield f.result()


def _dask_results(tasks: list, address: str):
    """Yield each task's row as it finishes, one Dask task per session on the cluster at ``address``."""
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise UsageError("--scheduler needs dask.distributed: pip install 'legtrack[dask]'") from None
    try:
        client = Client(address, timeout="20s")
    except (OSError, TimeoutError) as e:
        raise UsageError(f"--scheduler {address}: cannot reach the Dask scheduler ({e})") from None
    try:
        futures = [client.submit(run_session, *t, key=f"legtrack-{i}-{t[2]}", pure=False)
                   for i, t in enumerate(tasks)]
        for f in as_completed(futures):
            yield f.result()
    finally:
        client.close()


def run_batch(root, out, params: BatchParams = BatchParams(), jobs: int | None = None,
              scheduler: str | None = None, progress: bool = True) -> list:
    """Track every session under ``root`` into ``out``; returns the summary rows (sorted by session).

    Parameters
    ----------
    root : path
        A folder with session folders at any depth (or a session folder itself).
    out : path
        Results root: ``out/<session>/`` per session, ``out/summary.csv``, ``out/summary.md``.
    params : BatchParams
    jobs : int, optional
        Worker processes of the local pool (default ``os.cpu_count()``); ignored with ``scheduler``.
    scheduler : str, optional
        Address of a Dask scheduler (``tcp://host:8786``): one Dask task per session.
    progress : bool
        A tqdm bar over sessions on stderr.

    Raises
    ------
    UsageError
        ``root`` holds no session, ``jobs < 1``, or the scheduler cannot be reached.
    """
    root, out = Path(root), Path(out)
    if not root.is_dir():
        raise UsageError(f"{root}: folder not found")
    sessions = find_sessions(root, exclude=out)
    if not sessions:
        raise UsageError(f"{root}: no session folder (a folder with a session.toml) found")
    jobs = (os.cpu_count() or 1) if jobs is None else jobs
    if jobs < 1:
        raise UsageError(f"--jobs must be at least 1, got {jobs}")
    out.mkdir(parents=True, exist_ok=True)
    tasks = []
    for d in sessions:
        key = session_key(root, d)
        tasks.append((str(d.resolve()), str((out / key).resolve()), key, params))
    t0 = time.perf_counter()
    rows: list = []
    results = _dask_results(tasks, scheduler) if scheduler else _pool_results(tasks, min(jobs, len(tasks)))
    bar = tqdm(total=len(tasks), desc="legtrack batch", unit="session", disable=not progress, file=sys.stderr)
    try:
        for row in results:
            rows.append(row)
            bar.update(1)
            bar.set_postfix_str(f"{row['session']}: {row['status']}")
            write_summaries(out, rows)
    finally:
        bar.close()
    write_summaries(out, rows, wall_s=time.perf_counter() - t0)
    return sorted(rows, key=lambda r: r["session"])

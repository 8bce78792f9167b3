"""Shared helpers of the benchmark scripts: timing, machine info, sections, child runs.

Every benchmark script in ``bench/`` exposes ``run(quick: bool, workdir: Path) -> dict``
(a *section*) and a ``main()`` that runs it alone::

    .venv/bin/python bench/stages.py [--quick] [--json out.json]

A section is a plain JSON-able dict::

    {"name": "stages", "title": "...", "status": "ok" | "partial" | "missing" | "error",
     "figures": {key: {...}}, "targets": [{...}], "notes": [str], "markdown": str,
     "elapsed_s": float}

``run_all.py`` runs every script in its own child process, collects the sections and
writes ``bench/results.md`` and ``bench/results.json``.

Timing rules used everywhere: a warm-up call first (numba compilation, caches, page
faults are excluded), then ``repeats`` timed calls with ``time.perf_counter``; a figure is
the MEDIAN of the repeats; a ratio between two implementations is measured in the same
process with the calls interleaved (A, B, A, B, ...) so that load from other users of the
machine hits both alike, and is reported as the median of the per-repeat ratios.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path
from typing import Callable

BENCH_DIR = Path(__file__).resolve().parent
ROOT = BENCH_DIR.parent
SHARED = ROOT.parent / "shared"

# One core, one thread: the targets are stated per core, and BLAS threads only add noise
# to the small matrices of a 20-state filter. Set before numpy is imported by a script.
THREAD_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


def pin_threads() -> None:
    """Default every BLAS/numba thread count to 1 (keeps values the user set)."""
    for k in THREAD_ENV:
        os.environ.setdefault(k, "1")
    os.environ.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".numba_cache"))
    os.environ.setdefault("MPLBACKEND", "Agg")


pin_threads()

import numpy as np  # noqa: E402  (after the thread environment is fixed)

from legtrack.constants import EARTH_FIELD_NED_UT, GRAVITY_M_S2  # noqa: E402


# --------------------------------------------------------------------------- timing

#: A timed repeat of a fast call loops it until it lasts at least this long (s), as timeit
#: does; the figure is then the time per call.
MIN_REPEAT_S = 0.05


def _calibrate(fn, warmup: int) -> int:
    """Run the warm-up calls, then one more, timed (the first call may carry one-off
    costs), and return how many calls make one repeat of at least :data:`MIN_REPEAT_S`."""
    for _ in range(warmup):
        fn()
    t0 = time.perf_counter()
    fn()
    t = time.perf_counter() - t0
    return max(1, int(np.ceil(MIN_REPEAT_S / max(t, 1e-9)))) if t < MIN_REPEAT_S else 1


def _timed(fn, number: int) -> float:
    t0 = time.perf_counter()
    for _ in range(number):
        fn()
    return (time.perf_counter() - t0) / number


def time_call(fn: Callable[[], object], repeats: int = 5, warmup: int = 1) -> dict:
    """Time ``fn()``: ``warmup`` untimed calls, then ``repeats`` timed ones.

    A call faster than :data:`MIN_REPEAT_S` is looped within each repeat (the count is
    ``number``); with ``warmup=0`` no call is made untimed and no loop either.

    Returns
    -------
    dict
        ``median_s``, ``min_s``, ``max_s``, ``runs_s`` (list, time per call), ``repeats``, ``number``.
    """
    number = _calibrate(fn, warmup) if warmup > 0 else 1
    return _summary([_timed(fn, number) for _ in range(repeats)], number)


def time_interleaved(fns: dict, repeats: int = 5, warmup: int = 1, no_warmup=()) -> dict:
    """Time several callables alternately (A, B, C, A, B, C, ...), same process.

    ``no_warmup`` names callables that are slow and already warm (called once before):
    no untimed call and no loop for them. Returns ``{name: summary}`` as :func:`time_call`;
    use :func:`ratio` on the result.
    """
    numbers = {k: (_calibrate(fn, warmup) if warmup > 0 and k not in no_warmup else 1) for k, fn in fns.items()}
    runs = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            runs[k].append(_timed(fn, numbers[k]))
    return {k: _summary(v, numbers[k]) for k, v in runs.items()}


def ratio(timings: dict, slow: str, fast: str) -> float:
    """Median over repeats of ``time(slow) / time(fast)`` (the speed-up of ``fast``)."""
    a, b = timings[slow]["runs_s"], timings[fast]["runs_s"]
    return float(statistics.median(x / y for x, y in zip(a, b)))


def _summary(runs: list, number: int = 1) -> dict:
    return {"median_s": float(statistics.median(runs)), "min_s": float(min(runs)),
            "max_s": float(max(runs)), "runs_s": [float(r) for r in runs], "repeats": len(runs),
            "number": int(number)}


def rate(n_items: float, timing: dict) -> float:
    """Items per second at the median time."""
    return float(n_items / timing["median_s"])


def figure(value: float, unit: str, label: str, timing: dict | None = None, **extra) -> dict:
    """One reported number (a median), with its repeats when it comes from a timing."""
    d = {"value": float(value), "unit": unit, "label": label}
    if timing is not None:
        d["timing"] = timing
    d.update(extra)
    return d


def target(name: str, measured: float, threshold: float, unit: str, higher_is_better: bool = True) -> dict:
    """A stated target: met, or missed by how much (as a fraction of the threshold)."""
    if measured is None or not np.isfinite(measured):
        return {"name": name, "threshold": threshold, "unit": unit, "measured": None,
                "met": False, "verdict": "not measured"}
    met = measured >= threshold if higher_is_better else measured <= threshold
    if met:
        verdict = f"met ({fmt(measured)} {unit} vs {fmt(threshold)})"
    else:
        short = (threshold - measured) / threshold if higher_is_better else (measured - threshold) / threshold
        verdict = f"missed by {100 * short:.0f}% ({fmt(measured)} {unit} vs {fmt(threshold)})"
    return {"name": name, "threshold": float(threshold), "unit": unit, "measured": float(measured),
            "met": bool(met), "verdict": verdict}


def fmt(x: float, digits: int = 3) -> str:
    """Compact number: 3 significant digits, thousands separators for big values."""
    if x is None:
        return "n/a"
    x = float(x)
    if not np.isfinite(x):
        return str(x)
    ax = abs(x)
    if ax >= 1000:
        return f"{x:,.0f}"
    if ax == 0:
        return "0"
    return f"{x:.{digits}g}"


# --------------------------------------------------------------------------- machine

def _version(mod: str) -> str | None:
    try:
        from importlib.metadata import version
        return version(mod)
    except Exception:
        return None


def machine_info() -> dict:
    """CPU, thread environment, library versions, load average, date and git commit."""
    cpu_model = None
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu_model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                                text=True, timeout=10).stdout.strip() or None
    except Exception:
        commit = None
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = None
    return {
        "date_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC"),
        "git_commit": commit,
        "cpu_count": os.cpu_count(),
        "cpu_affinity": affinity,
        "cpu_model": cpu_model,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "loadavg": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "env": {k: os.environ.get(k) for k in THREAD_ENV + ("NUMBA_CACHE_DIR",)},
        "versions": {m: _version(m) for m in ("numpy", "numba", "scipy", "opencv-python-headless",
                                              "filterpy", "vqf", "imufusion", "legtrack")},
    }


# --------------------------------------------------------------------------- sections

def new_section(name: str, title: str) -> dict:
    return {"name": name, "title": title, "status": "ok", "figures": {}, "targets": [], "notes": [],
            "markdown": "", "missing": []}


def note_missing(section: dict, what: str, exc: BaseException | None = None) -> None:
    """Record that a piece could not be measured (code not there yet, or it failed)."""
    msg = what if exc is None else f"{what}: {type(exc).__name__}: {exc}"
    section["missing"].append(msg)
    if section["status"] == "ok":
        section["status"] = "partial"


def guarded(section: dict, what: str, fn: Callable[[], object]):
    """Run one measurement; on failure record it as missing (with the error) and go on."""
    try:
        return fn()
    except Exception as exc:  # a benchmark must report what it could not measure, not crash
        note_missing(section, what, exc)
        section.setdefault("tracebacks", []).append(traceback.format_exc(limit=6))
        return None


def md_table(header: list, rows: list) -> str:
    out = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def spread(timing: dict) -> str:
    """``min-max`` of the repeats as a percentage of the median, for the tables."""
    m = timing["median_s"]
    return f"{100 * (timing['max_s'] - timing['min_s']) / m:.0f}%" if m > 0 else "-"


def script_main(run: Callable[[bool, Path], dict], description: str) -> int:
    """``main()`` of a benchmark script: parse ``--quick``/``--json``/``--workdir``, run, print."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--quick", action="store_true", help="tiny sizes, a few seconds (smoke mode)")
    p.add_argument("--json", type=Path, help="write the section (JSON) here")
    p.add_argument("--workdir", type=Path, help="scratch folder (default: a temporary folder)")
    args = p.parse_args()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="legtrack-bench-") as tmp:
        workdir = args.workdir or Path(tmp)
        workdir.mkdir(parents=True, exist_ok=True)
        try:
            section = run(args.quick, workdir)
        except ImportError as exc:  # the code this script measures is not there (yet)
            section = {"name": Path(sys.argv[0]).stem, "title": description, "status": "missing",
                       "figures": {}, "targets": [], "notes": [], "missing": [f"{type(exc).__name__}: {exc}"],
                       "markdown": ""}
        except Exception as exc:
            section = {"name": Path(sys.argv[0]).stem, "title": description, "status": "error",
                       "figures": {}, "targets": [], "notes": [], "missing": [f"{type(exc).__name__}: {exc}"],
                       "markdown": "", "tracebacks": [traceback.format_exc()]}
    section["elapsed_s"] = time.perf_counter() - t0
    section["quick"] = bool(args.quick)
    print(render_section(section))
    if args.json:
        args.json.write_text(json.dumps(section, indent=1, default=_json_default))
    return 0 if section["status"] != "error" else 1


def render_section(section: dict) -> str:
    lines = [f"## {section['title']}", ""]
    if section.get("markdown"):
        lines += [section["markdown"].rstrip(), ""]
    if section.get("notes"):
        lines += [f"- {n}" for n in section["notes"]] + [""]
    if section.get("missing"):
        lines += ["Not measured:", ""] + [f"- {m}" for m in section["missing"]] + [""]
    lines.append(f"_status: {section['status']}, {section.get('elapsed_s', 0):.1f} s_")
    return "\n".join(lines) + "\n"


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    return str(o)


# --------------------------------------------------------------------------- data

def _simulator_hash() -> str:
    """Short hash of the simulator's source (a cached session is reused only while it holds)."""
    import hashlib
    h = hashlib.sha256()
    for p in sorted((ROOT / "src" / "legtrack" / "simulate").glob("*.py")):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:10]


def session_cache_dir(workdir: Path) -> Path:
    """Where simulated sessions go: ``$LEGTRACK_BENCH_CACHE`` (set by ``run_all`` to
    ``bench/.cache``, kept between runs) or else the run's scratch folder."""
    env = os.environ.get("LEGTRACK_BENCH_CACHE")
    return Path(env) if env else Path(workdir)


def _prune_stale(cache: Path) -> None:
    """Delete cached sessions made by another version of the simulator (only in the
    persistent cache, only folders this module named: ``*_<10 hex digits>`` with a session)."""
    import re
    import shutil
    if not os.environ.get("LEGTRACK_BENCH_CACHE") or not cache.is_dir():
        return
    current = _simulator_hash()
    for d in cache.iterdir():
        m = re.search(r"_([0-9a-f]{10})$", d.name)
        if d.is_dir() and m and m.group(1) != current and (d / "session.toml").is_file():
            shutil.rmtree(d, ignore_errors=True)


def simulate(workdir: Path, scenario: str, duration_s: float, render_video: bool, seed: int = 1,
             realism: str = "clean", **overrides) -> Path:
    """A simulated session (made once per argument set and simulator version, then reused).

    The simulation itself is never part of a figure; with ``LEGTRACK_BENCH_CACHE`` set the
    sessions survive between runs (keyed by the arguments and :func:`_simulator_hash`). The
    scene is the preset's fixed one unless ``variety="wide"`` is passed.
    """
    from legtrack.simulate import simulate_session
    # the benches' scenes stay the preset's one scene (comparable from run to run, the subject
    # in view for the whole session); bench/validation.py draws wide scenes itself
    overrides.setdefault("variety", "fixed")
    extra = "".join(f"_{k}{v}" for k, v in sorted(overrides.items()))
    tag = (f"{scenario}_{duration_s:g}s_{realism}_{'video' if render_video else 'novideo'}_{seed}{extra}"
           f"_{_simulator_hash()}")
    out = session_cache_dir(workdir) / tag
    if (out / "session.toml").is_file() and (out / ".complete").is_file():
        return out
    _prune_stale(out.parent)
    path = Path(simulate_session(out, scenario=scenario, seed=seed, duration_s=duration_s,
                                 realism=realism, render_video=render_video, **overrides))
    (path / ".complete").write_text("")
    return path


def synthetic_imu(n: int, fs_hz: float = 100.0, seed: int = 0, g: float = GRAVITY_M_S2,
                  field_world_uT=tuple(EARTH_FIELD_NED_UT)):
    """Physically consistent single-IMU data (rotation about a fixed point), NED world.

    A smooth random rotation; the gyroscope is its body rate, the accelerometer reads
    ``-R^T g_world`` (specific force at rest: +g along "up"), the magnetometer
    ``R^T b_world``; small white noise on all three. For the orientation-filter speed
    peers only (the speed of a filter does not depend on the motion).

    Returns
    -------
    time_s (n,), gyr_rad_s (n, 3), acc_m_s2 (n, 3), mag_uT (n, 3), q_world_sensor (n, 4)
    """
    from legtrack.rotations import quat_conj, quat_mul, quat_rotate, quat_from_rotvec
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fs_hz
    freqs = rng.uniform(0.2, 1.5, size=3)
    amps = rng.uniform(0.5, 2.0, size=3)
    phases = rng.uniform(0, 2 * np.pi, size=3)
    w = amps * np.sin(2 * np.pi * freqs * t[:, None] + phases)  # body rate, rad/s
    q = np.empty((n, 4))
    q[0] = [1.0, 0.0, 0.0, 0.0]
    dq = quat_from_rotvec(w[:-1] / fs_hz)
    for k in range(n - 1):
        q[k + 1] = quat_mul(q[k], dq[k])
        q[k + 1] /= np.linalg.norm(q[k + 1])
    qc = quat_conj(q)
    acc = quat_rotate(qc, np.array([0.0, 0.0, -g]))
    mag = quat_rotate(qc, np.asarray(field_world_uT, float))
    gyr = w + rng.normal(0, 0.005, w.shape)
    acc = acc + rng.normal(0, 0.05, acc.shape)
    mag = mag + rng.normal(0, 0.3, mag.shape)
    return t, gyr, acc, mag, q


def peak_rss_child(module: str, func: str, args: dict, repeats: int = 3, max_s: float = 60.0,
                   trace: bool = True, timeout_s: float = 600, fixed_mmap: bool = False) -> dict:
    """Run ``module.func(**args)`` in a fresh Python; report its time and peak memory.

    The child (``python bench/common.py --child ...``) imports ``bench/<module>.py`` and
    calls ``func(**args)``, which returns ``(setup_fn, work_fn)``. ``setup_fn()`` loads the
    inputs and warms up on something small (so the baseline holds the inputs and the
    compiled code but not the work's own peak). Then ``work_fn()`` runs up to ``repeats``
    times, timed (fewer once ``max_s`` seconds have been spent; at least once). Reported:
    the timing summary; the first call's peak memory above the baseline
    (``peak_growth_MiB``: the kernel's high-water mark ``VmHWM`` is reset after the
    set-up, so transient allocations while loading do not hide it; ``ru_maxrss`` growth
    where that reset is unavailable); and, with ``trace``, the tracemalloc peak of one
    more, traced call (the Python/NumPy heap the work allocates).

    ``fixed_mmap``: run the child with glibc's mmap threshold fixed at 64 KiB (see below), for
    a peak that counts alike at every input size; it slows the work (every large array is
    mapped afresh), so time it in a separate child.
    """
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", module, func,
           json.dumps({"args": args, "repeats": repeats, "max_s": max_s, "trace": trace})]
    # glibc serves blocks below its mmap threshold from the heap, where freed memory stays
    # resident; the threshold grows with the allocations (up to 32 MiB), so how much of the
    # work's peak VmHWM sees depended on the recording's length (arrays freed by the
    # set-up were re-used, resident, by short recordings only). A fixed threshold maps
    # every array above 64 KiB afresh and returns it when freed: the peak counts alike
    # at every length.
    env = dict(os.environ)
    if fixed_mmap:
        env.update(MALLOC_MMAP_THRESHOLD_="65536", MALLOC_TRIM_THRESHOLD_="131072")
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, cwd=ROOT, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"child {module}.{func} failed (rc {proc.returncode}): {proc.stderr[-2000:]}")
    last = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")][-1]
    return json.loads(last)


def _proc_status_mib(key: str) -> float | None:
    """``VmRSS`` / ``VmHWM`` of this process from ``/proc/self/status``, MiB (None if unavailable)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return None


def _reset_peak_rss() -> bool:
    """Reset the kernel's resident-set high-water mark (``VmHWM``) to the current RSS
    (Linux >= 4.0: write 5 to ``/proc/self/clear_refs``)."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def _child_main(module: str, func: str, spec_json: str) -> None:
    import importlib
    import resource
    import tracemalloc
    sys.path.insert(0, str(BENCH_DIR))
    spec = json.loads(spec_json)
    mod = importlib.import_module(module)
    setup_fn, work_fn = getattr(mod, func)(**spec["args"])
    setup_fn()
    # The work's own peak: the high-water mark is reset after the set-up, so loading the
    # inputs (which may allocate more, transiently) does not hide it.
    hwm_ok = _reset_peak_rss()
    base = _proc_status_mib("VmRSS") if hwm_ok else None
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    runs = []
    t_start = time.perf_counter()
    while not runs or (len(runs) < spec["repeats"] and time.perf_counter() - t_start < spec["max_s"]):
        t0 = time.perf_counter()
        work_fn()
        runs.append(time.perf_counter() - t0)
        if len(runs) == 1:
            rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
            hwm = _proc_status_mib("VmHWM") if hwm_ok else None
    traced = None
    if spec["trace"]:
        tracemalloc.start()
        work_fn()
        traced = tracemalloc.get_traced_memory()[1] / 2**20
        tracemalloc.stop()
    growth = (hwm - base) if (hwm_ok and hwm is not None and base is not None) else (rss1 - rss0)
    print(json.dumps({"timing": _summary(runs), "baseline_rss_MiB": base if base is not None else rss0,
                      "peak_rss_MiB": hwm if hwm is not None else rss1, "peak_growth_MiB": growth,
                      "peak_method": "VmHWM reset after set-up" if hwm_ok else "ru_maxrss growth",
                      "tracemalloc_peak_MiB": traced}))


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "--child":
        _child_main(sys.argv[2], sys.argv[3], sys.argv[4])
    else:
        print(json.dumps(machine_info(), indent=1))

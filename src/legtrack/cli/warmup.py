"""``legtrack warmup [--scope all|track] [--force] [--quiet]``: compile the numerical kernels once for this environment.

legtrack's inner loops (IMU orientation, the EKF, the marker measurement) are numba
kernels compiled on first use and cached on disk (``NUMBA_CACHE_DIR``; by default
``<environment>/var/cache/legtrack-numba``, see :mod:`legtrack`). Compiling them all takes
about half a minute to a minute; ``make install`` runs this command so that no later
command pays it. A command that needs the kernels and finds the cache empty (another
install, a cleared cache) prints one line on stderr saying that it compiles them as it
goes, instead of a silent minute.

How: a 2-second simulated running session (video included) is made; the kernels are then
compiled in units (:data:`UNITS`: the EKF, the camera stage, the hip kernels, the split
filter, and with scope ``all`` the single-IMU filters and the live engine), each compiling
its own kernels only, shared out among one process per core (at most 4; numba compiles on
one core) by their measured compile times, longest first (:func:`assign`: the same split
every time; the processes start first and import the kernels' modules while this one
simulates the session, and this one imports the report's modules while they compile). Each
process prints its CPU and wall time. The session is then tracked in every
mode (with both presets in scope ``all``), which loads what the units cached and compiles
whatever they missed, so that exactly the kernel signatures the commands use are in the
cache. A stamp in the cache folder records the versions and sources it was made for, and the
scope. Where Python does not write bytecode as it imports (``PYTHONDONTWRITEBYTECODE``,
``python -B``), the warm-up writes that of the modules it imported (the report's too), so
that later processes do not compile those sources again.

Scopes: ``all`` (the default) compiles every kernel; ``track`` only those of ``legtrack
track``, ``batch``, ``demo``, ``overlay`` and ``calibrate`` (the camera, the IMU-only chain, the
EKF and the hip), which is what ``make demo`` needs: the live engine's per-sample kernels and
the single-IMU orientation filters of ``legtrack orientation`` are then compiled (and cached)
by the first ``legtrack live`` or ``legtrack orientation``, which says so on stderr, or by a
later ``legtrack warmup`` (``make install`` runs it).
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import sys
import time
from pathlib import Path

#: Commands that run numba kernels (the check before them is a file read), and the warm-up
#: scope that covers each.
NEEDS_KERNELS = {"track": "track", "batch": "track", "demo": "track", "overlay": "track", "calibrate": "track",
                 "orientation": "all", "live": "all"}
#: Warm-up scopes, each covering the ones before it.
SCOPES = ("track", "all")
#: Modules holding numba kernels (their sources key the stamp).
KERNEL_MODULES = ("legtrack._jit", "legtrack.camera.detect", "legtrack.camera.depth", "legtrack.camera.frame_kernels",
                  "legtrack.camera.geometry", "legtrack.camera.identify", "legtrack.imu.gradient_descent",
                  "legtrack.imu.gyro",
                  "legtrack.imu.madgwick", "legtrack.imu.split",
                  "legtrack.fusion._kernel", "legtrack.fusion._hip_kernel", "legtrack.fusion._hip_step",
                  "legtrack.live._kernels")
STAMP_NAME = "legtrack-warmup.json"


def register(subparsers) -> None:
    p = subparsers.add_parser("warmup", help="compile the numerical kernels once for this environment",
                              description=__doc__.split("\n\n")[1].replace("\n", " "))
    p.add_argument("--scope", choices=SCOPES, default="all",
                   help="all: every kernel (default); track: those of track, batch and demo only (the live "
                        "and orientation commands then compile theirs on first use)")
    p.add_argument("--force", action="store_true", help="compile again even when the stamp says it was done")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=run)


def run(args) -> int:
    done = warm(force=args.force, log=None if args.quiet else _log, scope=args.scope)
    if not args.quiet and not done:
        _log("numba kernels already compiled for this environment (legtrack warmup --force compiles again)")
    return 0


def _log(msg: str) -> None:
    print(f"legtrack: {msg}", file=sys.stderr, flush=True)


def _cache_dir() -> Path | None:
    import legtrack  # noqa: F401 - sets the default NUMBA_CACHE_DIR
    d = os.environ.get("NUMBA_CACHE_DIR")
    return Path(d) if d else None


def stamp_key() -> str:
    """Hash of what the compiled kernels depend on: Python, numba, NumPy, legtrack and the kernel sources."""
    import importlib.util
    import platform
    from importlib.metadata import version

    from .. import __version__
    h = hashlib.sha256()   # (versions from the installed metadata: no numba import for the check)
    h.update(f"{sys.version}|{platform.machine()}|{version('numba')}|{version('numpy')}|{__version__}".encode())
    for mod in KERNEL_MODULES:
        spec = importlib.util.find_spec(mod)
        if spec is not None and spec.origin:   # numba's cache index is per source file path and content
            h.update(spec.origin.encode() + Path(spec.origin).read_bytes())
    return h.hexdigest()[:20]


def _stamp() -> dict:
    """The warm-up stamp of the cache folder (empty when there is none or it is unreadable)."""
    d = _cache_dir()
    if d is None:
        return {}
    try:
        st = json.loads((d / STAMP_NAME).read_text())
    except (OSError, ValueError):
        return {}
    return st if isinstance(st, dict) else {}


def _covers(command: str) -> bool:
    """A command outside the stamp's scope has run to the end once since (its kernels cached)."""
    st = _stamp()
    return st.get("key") == stamp_key() and command in st.get("first_used", [])


def note_first_use(command: str) -> None:
    """Record in the stamp that ``command`` has compiled (and cached) its own kernels, so that
    :func:`ensure_warm` does not announce them again."""
    st = _stamp()
    d = _cache_dir()
    if d is None or st.get("key") != stamp_key() or command in st.get("first_used", []):
        return
    from ..io.csvio import atomic_write_text
    st["first_used"] = sorted(set(st.get("first_used", [])) | {command})
    atomic_write_text(d / STAMP_NAME, json.dumps(st) + "\n")


def is_warm(scope: str = "all") -> bool:
    """The stamp in the cache folder matches this environment and covers ``scope`` (one of
    :data:`SCOPES`): the kernels of that scope are compiled."""
    st = _stamp()
    if st.get("key") != stamp_key():
        return False
    done = st.get("scope", "all")          # (a stamp without a scope was written by a full warm-up)
    return done in SCOPES and SCOPES.index(done) >= SCOPES.index(scope)


def _cache_is_empty() -> bool:
    """No compiled kernel of any kind in the cache folder yet (numba index files ``*.nbi``)."""
    d = _cache_dir()
    if d is None or not d.is_dir():
        return True
    return next(d.rglob("*.nbi"), None) is None


def ensure_warm(command: str) -> bool:
    """Before a command that needs the kernels: say so on stderr when they will be compiled now.

    Nothing is compiled here: the command compiles (and caches) the kernels it uses as it
    first calls them; this line only keeps that minute from being silent. It is printed when
    the warm-up stamp does not match and the cache folder holds no compiled kernel at all, or
    when the stamp's scope leaves out this command and it has not yet run to the end here
    (True then: the caller records that run with :func:`note_first_use`).
    """
    scope = NEEDS_KERNELS.get(command)
    if scope is None or os.environ.get("LEGTRACK_NO_WARMUP") or is_warm(scope):
        return False
    if _cache_is_empty():
        _log("first run in this environment: numba compiles the numerical kernels as they are first used "
             "(about a minute, once; `legtrack warmup` does it ahead of time)")
    elif _stamp().get("key") == stamp_key() and not _covers(command):
        # a narrower warm-up ran: this command's own kernels are new (said once: see note_first_use)
        _log(f"first `legtrack {command}` in this environment: numba compiles its kernels as they are first "
             "used (up to half a minute, once; `legtrack warmup` does it ahead of time)")
        return True
    return False


#: The warm-up's units of work, each compiling its own kernels only (none of another unit's),
#: so that they can go to the compiling processes in any split: name -> (scope, description).
UNITS = {
    "ekf": ("track", "the EKF (fusion._kernel)"),
    "camera": ("track", "the camera stage (detection, identification, depth)"),
    "hip": ("track", "the hip kernels (fusion._hip_kernel)"),
    "split": ("track", "the split filter (imu.split)"),
    "orientation": ("all", "the single-IMU filters of `legtrack orientation` (gradient descent, Madgwick)"),
    "live": ("all", "the live engine's per-sample kernels"),
}
#: The CPU seconds each unit compiles for, measured (``bench/compile_profile.py --units``, one
#: process, a fresh cache): the assignment's input, of which only the ratios matter.
UNIT_COST_S = {"ekf": 23.3, "camera": 25.4, "hip": 11.8, "split": 8.2, "orientation": 1.9, "live": 8.1}
#: Units that call another unit's kernels: they run after it, in the same process.
FOLLOWS = {"live": "ekf"}


def units_of(scope: str) -> tuple:
    """The units of ``scope`` (those of the scopes before it included), in :data:`UNITS` order."""
    return tuple(u for u, (s, _) in UNITS.items() if SCOPES.index(s) <= SCOPES.index(scope))


def assign(units, n_processes: int, costs=None) -> tuple:
    """The units shared out among ``n_processes`` compiling processes, longest processing time
    first: the units (a unit of :data:`FOLLOWS` with the one it follows, their costs added) in
    decreasing cost, each to the process with the least cost so far (of equals, the one with
    fewer units, then the first).

    Parameters
    ----------
    units : sequence of str
        Names of :data:`UNITS`.
    n_processes : int
        At least 1.
    costs : mapping, optional
        CPU seconds per unit (default :data:`UNIT_COST_S`).

    Returns
    -------
    tuple of tuple of str
        Per process its units in the order to run them; every unit exactly once, no empty
        process (fewer processes than asked when there are fewer groups). The same arguments
        give the same assignment.
    """
    costs = UNIT_COST_S if costs is None else costs
    if n_processes < 1:
        raise ValueError(f"n_processes {n_processes}: expected at least 1")
    units = list(dict.fromkeys(units))
    groups = {u: [u] for u in units if FOLLOWS.get(u) not in units}
    for u in units:
        if u not in groups:
            root = FOLLOWS[u]
            while root not in groups:
                root = FOLLOWS[root]
            groups[root].append(u)
    order = sorted(groups, key=lambda g: (-sum(costs[u] for u in groups[g]), units.index(g)))
    procs = [[] for _ in range(min(n_processes, len(order)))]
    load = [0.0] * len(procs)
    for g in order:
        k = min(range(len(procs)), key=lambda i: (load[i], len(procs[i]), i))
        procs[k] += groups[g]
        load[k] += sum(costs[u] for u in groups[g])
    return tuple(tuple(p) for p in procs)


def n_processes() -> int:
    """Compiling processes: one per core, at most 4 (numba compiles on one core)."""
    return max(1, min(os.cpu_count() or 1, 4))


def warm(force: bool = False, log=None, scope: str = "all") -> bool:
    """Compile (or load) every kernel the commands of ``scope`` use (see :data:`SCOPES`); write
    the stamp. False if already warm."""
    if scope not in SCOPES:
        raise ValueError(f"warm-up scope {scope!r}: expected one of {', '.join(SCOPES)}")
    if not force and is_warm(scope):
        return False
    import tempfile
    import warnings

    say = log or (lambda msg: None)
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="legtrack-warmup-") as tmp, warnings.catch_warnings(), _bytecode():
        warnings.simplefilter("ignore")
        steps = _steps(Path(tmp), scope)
        plan = assign(units_of(scope), n_processes())
        # With two processes or more they start first and import the kernels' modules while this
        # one simulates the session; this one then imports the report's modules (the last step)
        # while they compile, instead of after them.
        aside = len(plan) > 1
        with _compiling_processes(len(plan) if aside else 0) as pool:
            ready = [pool.submit(_import_unit_modules) for _ in plan] if aside else []
            what, fn = steps[0]
            say(f"compiling kernels 1/{len(steps)}: {what}...")
            fn()
            t0 = time.perf_counter()
            say(f"compiling the kernels in {len(plan)} process{'es' * aside}: "
                + "; ".join(f"{k + 1}: {', '.join(p)}" for k, p in enumerate(plan)) + "...")
            if aside:
                for r in ready:
                    r.result()
                jobs = [pool.submit(_compile_units, str(tmp), units) for units in plan]
                what, fn = steps[-1]
                say(f"compiling kernels {len(steps)}/{len(steps)}: {what} (while the kernels compile)...")
                t1 = time.perf_counter()
                fn()
                say(f"compiling kernels {len(steps)}/{len(steps)}: {what} done in {time.perf_counter() - t1:.1f} s")
                done = [j.result() for j in jobs]
            else:
                done = [_compile_units(str(tmp), plan[0])]
        say(f"compiling done in {time.perf_counter() - t0:.1f} s ("
            + "; ".join(f"{k + 1}: {len(d['compiled'])} kernels, {d['cpu_s']:.1f} s CPU, {d['wall_s']:.1f} s"
                        for k, d in enumerate(done)) + "); loading what it cached...")
        twice = sorted({f for d in done for f in d["compiled"]
                        if sum(f in e["compiled"] for e in done) > 1})
        if twice:
            say(f"compiled in more than one process: {', '.join(twice)}")
        for k, (what, fn) in enumerate(steps[1:len(steps) - aside], 2):
            t0 = time.perf_counter()
            say(f"compiling kernels {k}/{len(steps)}: {what}...")
            fn()
            say(f"compiling kernels {k}/{len(steps)}: {what} done in {time.perf_counter() - t0:.1f} s")
    d = _cache_dir()
    if d is not None:
        from ..io.csvio import atomic_write_text
        d.mkdir(parents=True, exist_ok=True)
        atomic_write_text(d / STAMP_NAME, json.dumps({"key": stamp_key(), "scope": scope, "compiled_s": round(
            time.perf_counter() - t_start, 1)}) + "\n")
    say(f"numba kernels ready in {time.perf_counter() - t_start:.1f} s (cache: {d})")
    return True


def run_unit(name: str, session_dir) -> None:
    """Compile (or load) the kernels of unit ``name`` (:data:`UNITS`) on the warm-up's simulated
    session ``session_dir`` (a running session with video, ``truth.npz`` beside it)."""
    import warnings
    warnings.simplefilter("ignore")
    session_dir = Path(session_dir)
    if name == "ekf":
        _ekf_kernel(session_dir)
    elif name == "camera":
        from ..pipeline import track as run_track
        run_track(session_dir, session_dir.parent / "unit_camera", modes=("camera",), progress=False)
    elif name == "hip":
        _hip_kernels(session_dir)
    elif name == "split":
        _orientation_methods(session_dir, methods=("split",))
    elif name == "orientation":
        _orientation_methods(session_dir, methods=("gd", "madgwick"))
    elif name == "live":
        _orientation_methods(session_dir, methods=("ekf",))
        _live(session_dir)
    else:
        raise ValueError(f"warm-up unit {name!r}: expected one of {', '.join(UNITS)}")


def _ekf_kernel(session_dir) -> None:
    """The EKF kernel alone: the IMU-only mode with the gradient-descent measurement 1 (no split
    filter) and no hip (no hip kernel); the fusion mode runs the same kernel signature."""
    from ..fusion import FusionParams, run_fusion
    from ..io import read_session
    session = read_session(session_dir, load_reference=False)
    run_fusion(session, None, "imu", params=FusionParams.default().with_(imu_orientation="gd"), hip="none")


def _compile_units(tmp: str, units) -> dict:
    """A compiling process: run ``units`` in order; ``{"wall_s", "cpu_s", "compiled"}``, the
    kernels it compiled (top-level compilations: those nested in them are included)."""
    from numba.core import event

    compiled, depth = [], [0]

    class Listener(event.Listener):
        def on_start(self, ev):
            depth[0] += 1

        def on_end(self, ev):
            depth[0] -= 1
            if not depth[0]:
                f = ev.data["dispatcher"].py_func
                compiled.append(f"{f.__module__}.{f.__qualname__}")

    t0, c0 = time.perf_counter(), time.process_time()
    with event.install_listener("numba:compile", Listener()), _bytecode():
        for u in units:
            run_unit(u, Path(tmp) / "session")
    return {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0, "compiled": compiled}


@contextlib.contextmanager
def _compiling_processes(n: int):
    """A pool of ``n`` spawned processes for :func:`_compile_units` (numba compiles on one core:
    one unit list per process), or ``None`` for ``n`` 0."""
    if n < 1:
        yield None
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn")) as pool:
        yield pool


def _import_unit_modules() -> None:
    """Import what the units run (NumPy, numba, SciPy, OpenCV, the pipeline): a compiling
    process does it while the session is simulated."""
    import warnings
    warnings.simplefilter("ignore")
    with _bytecode():
        from ..fusion import run_fusion  # noqa: F401
        from ..pipeline import track  # noqa: F401
        from ..simulate import read_truth  # noqa: F401


@contextlib.contextmanager
def _bytecode():
    """Python writes the bytecode of the modules imported inside (as it compiles them: no
    second compilation), and on leaving :func:`_write_bytecode` that of those imported
    before; where it writes it anyway, nothing changes."""
    saved = sys.dont_write_bytecode
    sys.dont_write_bytecode = False
    try:
        yield
    finally:
        sys.dont_write_bytecode = saved
        if saved:
            _write_bytecode(force=True)


def _write_bytecode(force: bool = False) -> None:
    """Python's bytecode of every module this process imported, where it is missing: an
    environment that does not write it as it imports (``PYTHONDONTWRITEBYTECODE``, ``python
    -B``; ``make`` installs with ``pip --no-compile``) would compile the same sources again in
    every later process. Folders that cannot be written are left as they are."""
    if not (sys.dont_write_bytecode or force):
        return
    import importlib.util
    import py_compile
    for mod in list(sys.modules.values()):
        src = getattr(mod, "__file__", None)
        if not src or not src.endswith(".py"):
            continue
        try:
            cfile = importlib.util.cache_from_source(src)
            if not os.path.exists(cfile):
                py_compile.compile(src, cfile=cfile, doraise=True)
        except (OSError, ValueError, py_compile.PyCompileError, NotImplementedError):
            continue


def _hip_kernels(session_dir) -> None:
    """The fusion's hip kernels (the RTS-smoothed hip, the per-frame chain hip, the markers'
    reprojection hip, the joint refinement and their interpolations), called as :func:`legtrack.fusion.run_fusion` calls
    them, on the simulator's truth (so that no camera, split-filter or EKF kernel runs)."""
    import numpy as np

    from ..fusion import FusionParams
    from ..fusion.chain import hip_camera_frames, refine_joints_with_camera
    from ..fusion.hip import smooth_hip
    from ..fusion.reprojection import hip_reprojection_frames
    from ..io import read_session
    from ..simulate import read_truth, synthesize_camera_joints
    cfg = read_session(session_dir, load_reference=False).config
    fp = FusionParams.default()
    truth = read_truth(session_dir)
    cam = synthesize_camera_joints(truth, seed=0)
    every = slice(None, None, 10)       # 100 Hz from the 1 kHz truth, as contiguous copies (the callers' layout)
    t = truth.time_s[every].copy()
    q_th, q_sh = truth.q_world_thigh[every].copy(), truth.q_world_shank[every].copy()
    q_wc, p_wc = truth.camera.q_world_camera, truth.camera.p_world_camera_m
    lengths = np.array([truth.thigh_length_m, truth.shank_length_m])
    t_f, p_f, c_f = hip_camera_frames(cam, q_wc, p_wc, q_th, q_sh, t, lengths, orientation_var_m2=1e-4)
    hip_reprojection_frames(cam, cfg.camera, cfg.markers, q_wc, p_wc, q_th, q_sh, t, lengths, fp.hip_centroid_sigma_px,
                            fp.hip_reprojection_chain_var_m2, fp.hip_offset_var_m2, p_f, fp.hip_depth_prior_sigma_m)
    smooth_hip(t, np.zeros((t.shape[0], 3)), t_f, p_f, c_f, 1.0, 1e-4, 16.0, 5)
    refine_joints_with_camera(t, truth.p_world_joints_m[every].copy(), cam, q_wc, p_wc, 3e-6, 0.0, joints=(1, 2))


def _live(session_dir) -> None:
    """The live engine's per-sample kernels, both modes (``LiveFusion.warm_up``)."""
    import dataclasses

    from ..fusion import FusionGeometry
    from ..io import read_session
    from ..live import LiveFusion, live_params
    from ..simulate import read_truth
    session, cam = read_session(session_dir), read_truth(session_dir).camera
    geo = dataclasses.replace(FusionGeometry.from_session(session), q_world_camera=cam.q_world_camera,
                              p_world_camera_m=cam.p_world_camera_m)
    for mode in ("fusion", "imu"):
        LiveFusion(live_params(None, mode), geo, session.config.imus, mode=mode).warm_up()


def _orientation_methods(session_dir, methods=("split", "ekf", "gd", "madgwick")) -> None:
    """Single-IMU orientation ``methods`` of ``legtrack orientation``, with and without their options."""
    from ..io import read_session
    from ..orientation import DEFAULT_FIELD_NED_UT, estimate_orientation
    rec = read_session(session_dir, load_reference=False).imu["thigh"]
    for method in methods:
        for bias, gate in (("rest", "default"), ("none", None)):
            estimate_orientation(rec.time_s, rec.gyr_rad_s, rec.acc_m_s2, rec.mag_uT, DEFAULT_FIELD_NED_UT,
                                 9.81, method=method, gyro_bias=bias, mag_gate=gate)


def _steps(tmp: Path, scope: str = "all"):
    """The warm-up steps of ``scope``: ``(description, callable)``."""
    state = {}

    def simulate():
        from ..simulate import simulate_session
        state["session"] = simulate_session(tmp / "session", scenario="run", seed=0, duration_s=2.0, realism="lab",
                                            static_s=1.0, render_video=True, variety="fixed")

    def track(preset):
        def go():
            from ..pipeline import track as run_track
            run_track(state["session"], tmp / f"results_{preset}", modes=("imu", "camera", "fusion"), preset=preset,
                      progress=False)
        return go

    def orientation():
        _orientation_methods(state["session"])

    def live():
        _live(state["session"])

    def report_modules():           # imported only, for their bytecode (:func:`_write_bytecode`)
        from ..evaluation import evaluate  # noqa: F401
        from ..report import write_report  # noqa: F401
        from ..report.plots import _plt
        _plt()

    steps = [("a 2 s simulated session", simulate), ("tracking, default preset", track("default"))]
    if scope == "all":
        steps += [("tracking, paper preset", track("paper")), ("IMU orientation methods", orientation),
                  ("live tracking", live)]
    return steps + [("the report's modules", report_modules)]

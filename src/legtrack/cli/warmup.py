"""``legtrack warmup [--scope all|track] [--force] [--quiet]``: compile the numerical kernels once for this environment.

legtrack's inner loops (IMU orientation, the EKF, the marker measurement) are numba
kernels compiled on first use and cached on disk (``NUMBA_CACHE_DIR``; by default
``<environment>/var/cache/legtrack-numba``, see :mod:`legtrack`). Compiling them all takes
about half a minute to a minute; ``make install`` runs this command so that no later
command pays it. A command that needs the kernels and finds the cache empty (another
install, a cleared cache) prints one line on stderr saying that it compiles them as it
goes, instead of a silent minute.

How: a 2-second simulated running session (video included) is tracked in every mode with
both presets and its IMU recordings run through every orientation method, so exactly the
kernel signatures the commands use are compiled and cached. A stamp in the cache folder
records the versions and sources it was made for, and the scope.

Scopes: ``all`` (the default) compiles every kernel; ``track`` only those of ``legtrack
track``, ``batch``, ``demo``, ``overlay`` and ``calibrate`` (the camera, the IMU-only chain, the
EKF and the hip), which is what ``make demo`` needs: the live engine's per-sample kernels and
the single-IMU orientation filters of ``legtrack orientation`` are then compiled (and cached)
by the first ``legtrack live`` or ``legtrack orientation``, which says so on stderr, or by a
later ``legtrack warmup`` (``make install`` runs it).
"""
from __future__ import annotations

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
KERNEL_MODULES = ("legtrack.camera.detect", "legtrack.camera.depth", "legtrack.camera.frame_kernels",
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
    with tempfile.TemporaryDirectory(prefix="legtrack-warmup-") as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        steps = _steps(Path(tmp), scope)
        what, fn = steps[0]
        say(f"compiling kernels 1/{len(steps)}: {what}...")
        fn()
        if (os.cpu_count() or 1) >= 2:
            t0 = time.perf_counter()
            say("compiling the camera and the IMU/fusion kernels side by side, in two processes...")
            halves = _compile_side_by_side(Path(tmp), scope)
            say(f"side-by-side compiling done in {time.perf_counter() - t0:.1f} s (hip, camera{' and orientation' * (scope == 'all')} "
                f"{halves[0]:.1f} s, split filter, EKF{' and live' * (scope == 'all')} {halves[1]:.1f} s); "
                "loading what it cached...")
        for k, (what, fn) in enumerate(steps[1:], 2):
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


def _compile_camera(tmp: str, scope: str = "all") -> None:
    """Child of :func:`_compile_side_by_side`: the fusion's hip kernels (:func:`_hip_kernels`),
    the camera stage's kernels, then (scope ``all``) the single-IMU orientation filters of
    ``legtrack orientation`` (split, gradient descent, Madgwick), which the other child then
    finds in the cache. The tracking commands use none of them but the split filter, which
    the other child's fusion runs compile."""
    import warnings

    from ..pipeline import track as run_track
    warnings.simplefilter("ignore")
    _hip_kernels(Path(tmp) / "session")
    run_track(Path(tmp) / "session", Path(tmp) / "side_camera", modes=("camera",), progress=False)
    if scope == "all":
        _orientation_methods(Path(tmp) / "session", methods=("split", "gd", "madgwick"))


def _hip_kernels(session_dir) -> None:
    """The fusion's hip kernels (the RTS-smoothed hip, the per-frame chain hip, the markers'
    reprojection hip, the joint refinement and their interpolations), called as :func:`legtrack.fusion.run_fusion` calls
    them, on the simulator's truth: the camera child compiles them first, so that the EKF's
    child finds them in the cache when its fusion runs get there (the two halves then take
    about as long)."""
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


def _compile_imu_fusion(tmp: str, scope: str = "all") -> None:
    """Child of :func:`_compile_side_by_side`: the split filter and the EKF (the hip kernels
    come from the other child's cache by the time the fusion runs reach them), the camera's
    joints taken from the simulator's truth so that no camera kernel is needed; the IMU-only
    mode last, when the other child has cached the orientation filters it uses."""
    import dataclasses
    import warnings

    from ..fusion import FusionGeometry, FusionParams, run_fusion
    from ..io import read_session
    from ..pipeline import track as run_track
    from ..simulate import read_truth, synthesize_camera_joints
    warnings.simplefilter("ignore")
    session_dir = Path(tmp) / "session"
    session = read_session(session_dir)
    truth = read_truth(session_dir)
    cam = synthesize_camera_joints(truth, seed=0)
    geo = dataclasses.replace(FusionGeometry.from_session(session), q_world_camera=truth.camera.q_world_camera,
                              p_world_camera_m=truth.camera.p_world_camera_m)
    for params in (FusionParams.default(), FusionParams.paper()):
        run_fusion(session, cam, "fusion", params=params, geometry=geo)
    run_track(session_dir, Path(tmp) / "side_imu", modes=("imu",), progress=False)
    if scope == "all":
        _orientation_methods(session_dir, methods=("ekf",))
        _live(session_dir)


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


def _compile_side_by_side(tmp: Path, scope: str = "all") -> list:
    """Compile in two processes at once (numba compiles on one core): the hip and camera
    kernels (and with scope ``all`` the orientation filters) in one, the split filter, EKF
    and live kernels in the other (about equal halves). The sequential steps afterwards load
    them from the cache and compile whatever these missed."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("spawn")) as pool:
        jobs = [pool.submit(_timed, _compile_camera, str(tmp), scope),
                pool.submit(_timed, _compile_imu_fusion, str(tmp), scope)]
        return [j.result() for j in jobs]


def _timed(fn, *args) -> float:
    """Run ``fn(*args)`` in a child; its wall time, s."""
    t0 = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t0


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

    steps = [("a 2 s simulated session", simulate), ("tracking, default preset", track("default")),
             ("tracking, paper preset", track("paper"))]
    if scope == "all":
        steps += [("IMU orientation methods", orientation), ("live tracking", live)]
    return steps

"""The fusion EKF kernel step by step, and its first-call compile time.

The case is ``bench/fusion_speed.py``'s: a 60 s simulated walk (two IMUs at 100 Hz, the
camera's joints synthesised from the truth at 30 Hz), ``run_fusion`` in fusion mode with the
default parameters. The records of the fused run's kernel call (24 states: the mounting
states) are captured; the kernel is run over them once, and the state it ends in (a dense
``P``) is the starting point of every step below.

* ``steps``: each step of ``fusion._kernel._run`` repeated in a compiled loop (the state
  restored before every repeat; the restore alone is timed too and subtracted): the
  prediction of both segments, measurement 1's update with 7 and with 3 rows, the knee's
  (3 rows) and the camera's (6 rows) updates, the normalisation, the health check; per
  step in microseconds, the median of interleaved rounds; and the whole kernel over the
  fused run's events (CPU time, the median of the rounds after one untimed run).
* ``--compile``: in a child process with a fresh ``NUMBA_CACHE_DIR``, the first call of
  ``_run`` on small records: the CPU time of numba's compilation of ``_run`` with its
  callees (``numba:compile`` events, thread CPU time) and the call's wall time.

``--src SRC`` runs it on another tree's ``src``; ``--against SRC`` on both trees in
alternating child processes, with the ratio other / this (the helpers it calls are the
kernel's private functions: the trees must have the same ones). Usage:
``python bench/kernel_profile.py [--src SRC] [--against OTHER/src] [--compile] [--rounds N]``.
"""
from __future__ import annotations

import json
import os
import pickle
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _records(duration_s: float):
    """The fused run's kernel records ``(ev, st0, inp, mdl, out)`` of a simulated walk (the
    last kernel call of ``run_fusion``: the first is its IMU-only pass)."""
    import common
    from stages import fusion_inputs
    from legtrack.fusion import driver, run_fusion
    sd = common.simulate(Path(tempfile.gettempdir()), "walk", duration_s, render_video=False)
    session, joints = fusion_inputs(sd)
    K = driver._kernel()
    seen = []
    original = K._run

    def spy(ev, st, inp, mdl, out, e):
        seen.append((ev, st._replace(**{k: v.copy() for k, v in st._asdict().items()}), inp, mdl, out))
        return original(ev, st, inp, mdl, out, e)

    K._run = spy
    try:
        run_fusion(session, joints, "fusion", None)
    finally:
        K._run = original
    return seen[-1]


def _loops():
    """The compiled loops that time each step (built on the kernel's helpers)."""
    import numpy as np
    from numba import njit
    from legtrack.fusion import _kernel as K
    from legtrack.fusion.layout import NM, NS

    @njit(cache=False)
    def restore(x, P, x0, P0, reps):
        n = x.shape[0]
        for _ in range(reps):
            for i in range(n):
                x[i] = x0[i]
                for j in range(n):
                    P[i, j] = P0[i, j]

    @njit(cache=False)
    def predict(x, P, x0, P0, reps, dt, nseg, pv, gnext, frac, lead):
        n = x.shape[0]
        M44, M43, V4, T = np.empty((2, 4, 4)), np.empty((4, 4, 3)), np.empty((3, 4)), np.empty((NS, n))
        for _ in range(reps):
            for i in range(n):
                x[i] = x0[i]
                for j in range(n):
                    P[i, j] = P0[i, j]
            K._predict_ws(x, P, dt, nseg, pv, gnext, frac, lead, M44, M43, V4, T)

    @njit(cache=False)
    def update(x, P, x0, P0, reps, y, H, R, m, gate, fixed):
        n = x.shape[0]
        S = np.zeros((7, 7))
        Wmn, Wmm, Wm = np.empty((3, 7, n)), np.empty((2, 7, 7)), np.empty((2, 7))
        nzk, nzc = np.empty((7, n), np.int64), np.empty(7, np.int64)
        K._nonzeros(H, m, nzk, nzc)
        for _ in range(reps):
            for i in range(n):
                x[i] = x0[i]
                for j in range(n):
                    P[i, j] = P0[i, j]
            if fixed:
                K._update_nz(x, P, y, H, R, m, S, gate, Wmn, Wmm, Wm, nzk, nzc)
            else:
                K._update(x, P, y, H, R, m, S, gate, Wmn, Wmm, Wm, nzk, nzc)

    @njit(cache=False)
    def normalize(x, P, x0, P0, reps, nseg):
        n = x.shape[0]
        qh = np.empty(4)
        for _ in range(reps):
            for i in range(n):
                x[i] = x0[i]
                for j in range(n):
                    P[i, j] = P0[i, j]
            K._normalize(x, P, nseg, qh)

    @njit(cache=False)
    def health(x, P, x0, P0, reps, nseg, chol):
        n = x.shape[0]
        fail = np.zeros(nseg, np.int64)
        L = np.empty((n, n))
        for _ in range(reps):
            for i in range(n):
                x[i] = x0[i]
                for j in range(n):
                    P[i, j] = P0[i, j]
            K._health(x, P, nseg, chol, fail, L)

    @njit(cache=False)
    def jacobians(x, nseg, mo, co, kf, kdw, lever, kind, z, Amat, Rcw, reps):
        n = x.shape[0]
        y, H2 = np.zeros(7), np.zeros((3, n))
        a, r3, ek, J, Mq = np.empty(3), np.empty(3), np.zeros(3), np.empty((3, 4)), np.empty((3, 3))
        yc, Hc = np.zeros(6), np.zeros((6, n))
        vs, dvs = np.zeros((nseg, 3)), np.zeros((nseg, 3, NM))
        uu, gw, Reff, dR = np.empty(3), np.empty(3), np.empty((3, 3)), np.empty((3, 3))
        for _ in range(reps):
            K.meas2(x, kf, kdw, lever, y, H2, a, r3, J, Mq, ek)
            K.meas3(x, kind, z, Amat, Rcw, nseg, mo, yc, Hc, vs, dvs, uu, r3, J, co, Reff, gw, dR)
        return y, H2, yc, Hc

    return restore, predict, update, normalize, health, jacobians


def steps(duration_s: float, rounds: int, reps: int) -> dict:
    """Microseconds per step (module doc), ``{step: us}``, and the kernel's total."""
    import numpy as np
    from legtrack._jit import from_python
    from legtrack.fusion import _kernel as K
    ev, st0, inp, mdl, out = _records(duration_s)
    kernel_runs = []
    for _ in range(1 + rounds):              # the first run untimed (first touch of the outputs)
        st = st0._replace(**{k: v.copy() for k, v in st0._asdict().items()})
        c0 = time.process_time()
        K._run(ev, st, inp, mdl, out, 0)
        kernel_runs.append(time.process_time() - c0)
    kernel_s = statistics.median(kernel_runs[1:])
    x0, P0 = st.x.copy(), st.P.copy()
    n, nseg = x0.shape[0], st.t_last.shape[0]
    mo, co = from_python(K._offsets)(n, nseg)
    pv = mdl.pv
    restore, predict, update, normalize, health, jacobians = _loops()
    x, P = x0.copy(), P0.copy()
    H1, R1 = np.zeros((nseg, 7, n)), np.zeros((nseg, 7, 7))
    from_python(K.meas1_jacobians)(nseg, n, pv, H1, R1)
    y1 = np.array([1e-3, -2e-3, 1e-3, 1e-4, -2e-4, 1e-4, 1e-4])
    kidx = inp.knee_f.shape[0] // 2
    fidx = int(np.flatnonzero(inp.cam_kind == 3)[len(np.flatnonzero(inp.cam_kind == 3)) // 2])
    y2, H2, yc, Hc = jacobians(x0, nseg, mo, co, inp.knee_f[kidx], inp.knee_dw[kidx], mdl.lever, np.int64(3),
                               inp.cam_z[fidx], mdl.Amat, mdl.Rcw, 1)
    y2, yc = y2[:3].copy(), yc.copy()
    R2 = np.eye(3) * pv[20]
    Rc = inp.cam_R[fidx]
    gnext = np.array([[0.5, -0.2, 0.1], [0.3, 0.2, -0.4]])
    frac, lead = np.array([0.5, 0.5]), np.zeros(2)
    cases = {
        "restore x, P (subtracted)": lambda r: restore(x, P, x0, P0, r),
        "prediction (both segments)": lambda r: predict(x, P, x0, P0, r, 0.01, nseg, pv, gnext, frac, lead),
        "update, measurement 1, 7 rows": lambda r: update(x, P, x0, P0, r, y1, H1[0], R1[0], np.int64(7), np.inf,
                                                          True),
        "update, measurement 1, 3 rows": lambda r: update(x, P, x0, P0, r, y1, H1[0], R1[0], np.int64(3), np.inf,
                                                          True),
        "update, knee, 3 rows": lambda r: update(x, P, x0, P0, r, y2, H2, R2, np.int64(3), np.inf, False),
        "update, camera, 6 rows": lambda r: update(x, P, x0, P0, r, yc, Hc, Rc, np.int64(6), np.inf, False),
        "normalisation": lambda r: normalize(x, P, x0, P0, r, nseg),
        "health check": lambda r: health(x, P, x0, P0, r, nseg, False),
        "health check with Cholesky": lambda r: health(x, P, x0, P0, r, nseg, True),
        "Jacobians of measurements 2 and 3": lambda r: jacobians(x0, nseg, mo, co, inp.knee_f[kidx],
                                                                 inp.knee_dw[kidx], mdl.lever, np.int64(3),
                                                                 inp.cam_z[fidx], mdl.Amat, mdl.Rcw, r),
    }
    for fn in cases.values():
        fn(10)
    times = {k: [] for k in cases}
    for _ in range(rounds):
        for k, fn in cases.items():
            c0 = time.process_time()
            fn(reps)
            times[k].append((time.process_time() - c0) / reps * 1e6)
    med = {k: statistics.median(v) for k, v in times.items()}
    base = med["restore x, P (subtracted)"]
    res = {k: (v if k.startswith(("restore", "Jacobians")) else v - base) for k, v in med.items()}
    return {"steps_us": res, "n_states": n, "events": int(ev.t.shape[0]), "kernel_cpu_s": kernel_s,
            "src": str(Path(K.__file__).parents[2])}


def _compile_child(path: str) -> None:
    """First call of ``_run`` on the pickled records with a fresh cache (prints JSON)."""
    from numba.core import event
    stack, incl, excl = [], {}, {}

    class Timer(event.Listener):
        def on_start(self, ev):
            stack.append([ev.data["dispatcher"], time.thread_time(), 0.0])

        def on_end(self, ev):
            disp, t0, nested = stack.pop()
            name = f"{disp.py_func.__module__}.{disp.py_func.__qualname__}"
            dt = time.thread_time() - t0
            incl[name] = incl.get(name, 0.0) + dt
            excl[name] = excl.get(name, 0.0) + dt - nested
            if stack:
                stack[-1][2] += dt

    event.register("numba:compile", Timer())
    from legtrack.fusion import _kernel as K
    with open(path, "rb") as f:
        ev, st, inp, mdl, out = pickle.load(f)
    t0 = time.perf_counter()
    K._run(ev, st, inp, mdl, out, 0)
    wall = time.perf_counter() - t0
    n_funcs = len(incl)
    print(json.dumps({"compile_cpu_s": incl.get("legtrack.fusion._kernel._run", float("nan")),
                      "first_call_wall_s": wall, "functions_compiled": n_funcs,
                      "exclusive_cpu_s": dict(sorted(excl.items(), key=lambda kv: -kv[1]))}))


def compile_time(src: str, duration_s: float = 2.0) -> dict:
    """The first-call compile of ``_run`` in a child with a fresh cache (module doc)."""
    ev, st, inp, mdl, out = _records(duration_s)
    with tempfile.TemporaryDirectory(prefix="legtrack-kernel-compile-") as tmp:
        path = os.path.join(tmp, "records.pkl")
        with open(path, "wb") as f:
            pickle.dump((tuple(ev), tuple(st), tuple(inp), tuple(mdl), tuple(out)), f)
        code = ("import pickle, sys; sys.path.insert(0, %r); import kernel_profile as kp; "
                "from legtrack.fusion.layout import KernelEvents, LoopState, KernelInputs, KernelModel, "
                "KernelOutputs; p = %r; r = pickle.load(open(p, 'rb')); "
                "pickle.dump((KernelEvents(*r[0]), LoopState(*r[1]), KernelInputs(*r[2]), KernelModel(*r[3]), "
                "KernelOutputs(*r[4])), open(p, 'wb')); kp._compile_child(p)") % (str(Path(__file__).parent), path)
        env = {**os.environ, "PYTHONPATH": src, "NUMBA_CACHE_DIR": os.path.join(tmp, "cache")}
        res = subprocess.run([sys.executable, "-c", code], env=env, check=True, capture_output=True, text=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def _child_steps(src: str, rounds: int) -> dict:
    env = {**os.environ, "PYTHONPATH": src}
    env.setdefault("NUMBA_CACHE_DIR", str(Path(src).resolve().parent / ".numba_cache"))
    res = subprocess.run([sys.executable, __file__, "--child-steps", "--rounds", str(rounds)], env=env, check=True,
                         capture_output=True, text=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    rounds = int(argv[argv.index("--rounds") + 1]) if "--rounds" in argv else 3
    if "--child-steps" in argv:
        print(json.dumps(steps(60.0, rounds, 20000)))
        return 0
    here = str(Path(__file__).resolve().parents[1] / "src")
    src = argv[argv.index("--src") + 1] if "--src" in argv else here
    against = argv[argv.index("--against") + 1] if "--against" in argv else None
    trees = [src] + ([against] if against else [])
    if "--compile" in argv:
        # alternately, ``rounds`` fresh-cache first calls per tree
        runs = {t: [] for t in trees}
        for _ in range(rounds):
            for t in trees:
                runs[t].append(compile_time(t))
        for t in trees:
            c = [r["compile_cpu_s"] for r in runs[t]]
            w = [r["first_call_wall_s"] for r in runs[t]]
            print(f"{t}: compile CPU {', '.join(f'{v:.1f}' for v in c)} s (median {statistics.median(c):.1f}); "
                  f"first call wall {', '.join(f'{v:.1f}' for v in w)} s; {runs[t][0]['functions_compiled']} "
                  f"functions")
        return 0
    # alternately, one child process per tree per round, ``rounds`` timing rounds in each
    runs = {t: [] for t in trees}
    for _ in range(rounds):
        for t in trees:
            runs[t].append(_child_steps(t, 3))
    r0 = runs[trees[0]][0]
    print(f"{r0['n_states']} states, {r0['events']} events; {rounds} rounds of child processes, alternately "
          f"{' and '.join(trees)}; microseconds per step, medians")
    med = {t: {k: statistics.median(r["steps_us"][k] for r in runs[t]) for k in r0["steps_us"]} for t in trees}
    kern = {t: statistics.median(r["kernel_cpu_s"] for r in runs[t]) for t in trees}
    head = "| step | " + " | ".join(trees) + (" | ratio |" if against else " |")
    print(head + "\n|---|" + "---|" * (len(trees) + (1 if against else 0)))
    for k in r0["steps_us"]:
        row = f"| {k} | " + " | ".join(f"{med[t][k]:.3f}" for t in trees)
        print(row + (f" | {med[against][k] / med[src][k]:.2f} |" if against else " |"))
    row = "| the kernel on the fused run's events (ms) | " + " | ".join(
        f"{kern[t] * 1e3:.1f}" for t in trees)
    print(row + (f" | {kern[against] / kern[src]:.2f} |" if against else " |"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The report's figures (matplotlib, Agg backend, PNG), after the paper's Figures 5-12.

- :func:`plot_joints` : each joint's X, Y, Z against the reference over time, one figure per
  mode (paper Figures 6-8, 10-12);
- :func:`plot_acceleration` : the IMUs' acceleration magnitude with the gate's band
  ``g +- threshold`` (Figures 5 and 9), shaded where the fusion did not use the
  accelerometer/magnetometer quaternion (its ``imu_<segment>/gate_open`` diagnostics: the
  acceleration gate and, in our default, an innovation gate);
- :func:`plot_errors` : the 3D error length of every joint over time, all modes;
- :func:`plot_sticks` : the leg as a stick figure in the image plane at a few instants.

Positions are drawn in the camera frame (OpenCV axes, metres): X = camera x (right in the
image), Y = camera z (depth), Z = camera y (down in the image, so the Z axes are drawn
with down at the bottom, i.e. inverted). Without a camera, world axes are used.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..evaluation.evaluate import read_run_json, result_modes
from ..evaluation.metrics import interp_gapped, world_to_camera_axes
from ..io.model import JOINTS
from ..io.results import read_joints_csv
from ..kinematics.stance import read_gait_events_csv

MODE_COLORS = {"imu": "tab:orange", "camera": "tab:blue", "fusion": "tab:green"}
REF_STYLE = dict(color="black", lw=1.0, alpha=0.8)
# (paper name, camera-frame index, label)
AXES = (("X", 0, "X: image horizontal"), ("Y", 2, "Y: depth"), ("Z", 1, "Z: image vertical (down +)"))


def _plt():
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    return plt


@dataclass
class PlotData:
    """What the figures need, loaded once.

    Attributes
    ----------
    session : legtrack.io.Session
    results : dict
        mode -> ``(time_s (N,), p_world_joints_m (N, 3, 3))``.
    ref_time_s : ndarray (M,) or None
    ref_world_m : ndarray (M, 3, 3) or None
        The reference in the world frame.
    hip_source : dict
        mode -> hip source (``run.json``).
    acc_gate_m_s2 : float or None
        The fusion's acceleration gate half-width (from ``run.json``).
    diagnostics : dict
        mode -> the loaded ``diagnostics_<mode>.npz`` (dict of arrays).
    """

    session: object
    results: dict
    ref_time_s: np.ndarray | None
    ref_world_m: np.ndarray | None
    hip_source: dict = field(default_factory=dict)
    acc_gate_m_s2: float | None = None
    diagnostics: dict = field(default_factory=dict)
    moving_start_s: float | None = None
    camera_less: dict = field(default_factory=dict)
    gait_events: object = None

    @property
    def q_world_camera(self):
        c = self.session.config.camera
        return None if c is None else c.q_world_camera

    def to_camera(self, p_world: np.ndarray) -> np.ndarray:
        """World points ``(..., 3)`` -> camera frame (or world when there is no camera)."""
        c = self.session.config.camera
        if c is None:
            return np.asarray(p_world, float)
        return world_to_camera_axes(np.asarray(p_world, float) - c.p_world_camera_m, c.q_world_camera)


def load_plot_data(session, results_dir, run: dict | None = None) -> PlotData:
    """Read the joints files of ``results_dir`` and the session's reference into :class:`PlotData`."""
    results_dir = Path(results_dir)
    run = run if run is not None else read_run_json(results_dir)
    results = {m: read_joints_csv(results_dir / f"joints_{m}.csv") for m in result_modes(results_dir)}
    ref_t = ref_w = None
    if session.reference is not None and session.config.reference is not None:
        ref_t = session.reference.time_s
        ref_w = session.reference.to_world(session.config.reference)
    modes_info = run.get("modes", {}) if isinstance(run.get("modes"), dict) else {}
    hip = {m: str(modes_info.get(m, {}).get("hip_source", "unknown")) for m in results}
    gate = None
    fp = run.get("parameters", {}).get("fusion", {}) if isinstance(run.get("parameters"), dict) else {}
    if isinstance(fp, dict) and isinstance(fp.get("acc_gate_m_s2"), (int, float)):
        gate = float(fp["acc_gate_m_s2"])
    diags = {}
    for m in results:
        p = results_dir / f"diagnostics_{m}.npz"
        if p.is_file():
            try:
                with np.load(p, allow_pickle=False) as z:
                    diags[m] = {k: z[k] for k in z.files}
            except (OSError, ValueError):
                pass
    moving = None
    ev = results_dir / "evaluation.json"
    if ev.is_file():
        import json
        try:
            moving = json.loads(ev.read_text(encoding="utf-8")).get("moving_start_s")
        except (ValueError, UnicodeDecodeError):
            moving = None
    camera_less = {}
    for m in results:
        fp = results_dir / f"fusion_flags_{m}.csv"
        if fp.is_file():
            try:
                lines = fp.read_text(encoding="utf-8").splitlines()
                cols = lines[0].split(",")
                if "camera_less" in cols:
                    k = cols.index("camera_less")
                    a = np.array([[float(r.split(",")[0]), float(r.split(",")[k])] for r in lines[1:] if r])
                    camera_less[m] = (a[:, 0], a[:, 1] > 0.5)
            except (OSError, ValueError, IndexError):
                pass
    events = None
    if (results_dir / "gait_events.csv").is_file():
        try:
            events = read_gait_events_csv(results_dir / "gait_events.csv")
        except (OSError, ValueError):
            events = None
    return PlotData(session, results, ref_t, ref_w, hip, gate, diags, moving, camera_less, events)


def mark_gaps_and_events(ax, data: PlotData, mode: str) -> None:
    """Shade the stretches estimated without the camera (``camera_less``) and draw the
    gait events (initial contact: solid, toe-off: dotted) on a time axis."""
    if mode in data.camera_less:
        t, m = data.camera_less[mode]
        e = np.diff(np.concatenate([[0], m.astype(np.int8), [0]]))
        for a, b in zip(np.flatnonzero(e == 1), np.flatnonzero(e == -1)):
            ax.axvspan(t[a], t[b - 1], color="0.6", alpha=0.25, lw=0)
    ev = data.gait_events
    if ev is not None and mode != "camera":   # one collection per kind: a line per event is slow to draw
        tr = ax.get_xaxis_transform()
        if len(ev.initial_contact_s):
            ax.vlines(ev.initial_contact_s, 0, 1, transform=tr, color="tab:green", lw=0.6, alpha=0.6)
        if len(ev.toe_off_s):
            ax.vlines(ev.toe_off_s, 0, 1, transform=tr, color="tab:red", lw=0.6, alpha=0.6, ls=":")


def time_window(data: PlotData, t: np.ndarray, window_s: float | None) -> tuple[float, float]:
    """The span a time plot shows: all of ``t``, or ``window_s`` from 1 s before the motion starts."""
    t0, t1 = float(t[0]), float(t[-1])
    if window_s is None or t1 - t0 <= window_s:
        return t0, t1
    if data.moving_start_s is not None:
        t0 = max(t0, float(data.moving_start_s) - 1.0)
    return t0, min(t1, t0 + window_s)


def plot_joints(data: PlotData, mode: str, path, window_s: float | None = 8.0) -> Path:
    """Each joint's X, Y, Z (camera frame, m) over time for ``mode``, with the reference (paper Figs 6-8).

    Stretches estimated without the camera are shaded grey; initial contacts (green) and
    toe-offs (red, dotted) of the instrumented leg are drawn (:func:`mark_gaps_and_events`).

    Long trials are shown over ``window_s`` seconds from just before the motion starts
    (the whole trial's errors are in :func:`plot_errors`); None shows everything.
    """
    plt = _plt()
    t, p = data.results[mode]
    tw0, tw1 = time_window(data, t, window_s)
    joints = [j for j in JOINTS if not (j == "hip" and data.hip_source.get(mode) == "reference")]
    pc = data.to_camera(p)
    rc = data.to_camera(data.ref_world_m) if data.ref_world_m is not None else None
    fig, axs = plt.subplots(len(joints), 3, figsize=(12, 2.4 * len(joints) + 0.8), sharex=True, squeeze=False)
    color = MODE_COLORS.get(mode, "tab:purple")
    for r, j in enumerate(joints):
        k = JOINTS.index(j)
        for c, (name, idx, label) in enumerate(AXES):
            ax = axs[r, c]
            if rc is not None:
                ax.plot(data.ref_time_s, rc[:, k, idx], label="reference", **REF_STYLE)
            ax.plot(t, pc[:, k, idx], color=color, lw=1.0, label=mode,
                    marker="." if mode == "camera" else None, ms=3)
            mark_gaps_and_events(ax, data, mode)
            ax.set_xlim(tw0, tw1)
            if idx == 1:
                ax.invert_yaxis()
            ax.grid(alpha=0.3)
            ax.set_ylabel(f"{j} {name} (m)")
            if r == 0:
                ax.set_title(label, fontsize=10)
            if r == len(joints) - 1:
                ax.set_xlabel("time (s)")
    axs[0, 0].legend(loc="best", fontsize=8)
    span = "" if (tw0, tw1) == (float(t[0]), float(t[-1])) else f" (t = {tw0:.0f}-{tw1:.0f} s of {t[0]:.0f}-{t[-1]:.0f} s)"
    fig.suptitle(f"{mode}: joint centres in the camera frame against the reference{span}", fontsize=11)
    _margins(fig, 0.85, 0.15, 0.5, 0.6, wspace=0.3, hspace=0.12)
    return _save(fig, path)


def imu_acc_magnitude(session) -> dict:
    """segment -> ``(time_s, |a| m/s^2)`` of the raw accelerometer."""
    return {s: (r.time_s, np.linalg.norm(r.acc_m_s2, axis=1)) for s, r in session.imu.items()}


def _gate_open(data: PlotData, segment: str):
    """``(time_s, open bool)`` of the fusion's accelerometer gate for one IMU, from
    ``diagnostics_fusion.npz`` (``imu_<segment>/gate_open``: the quaternion part was used);
    None when the diagnostics do not have it."""
    for mode in ("fusion", "imu"):
        d = data.diagnostics.get(mode) or {}
        tk, gk = f"imu_{segment}/time_s", f"imu_{segment}/gate_open"
        if tk in d and gk in d and len(d[tk]) == len(d[gk]):
            return np.asarray(d[tk], float), np.asarray(d[gk], bool).reshape(len(d[gk]))
    return None


def plot_acceleration(data: PlotData, path) -> Path:
    """|a| of each IMU with the band ``g +- gate`` in which the accelerometer corrects (paper Figs 5, 9)."""
    plt = _plt()
    acc = imu_acc_magnitude(data.session)
    g = data.session.config.world.gravity_m_s2
    gate = data.acc_gate_m_s2
    fig, axs = plt.subplots(len(acc), 1, figsize=(12, 2.6 * len(acc) + 0.6), sharex=True, squeeze=False)
    for i, (seg, (t, a)) in enumerate(acc.items()):
        ax = axs[i, 0]
        ax.plot(t, a, lw=0.8, color="tab:blue", label="|a|")
        ax.axhline(g, color="black", lw=0.8, ls="--", label=f"g = {g:.2f} m/s²")
        if gate is not None:
            ax.axhspan(g - gate, g + gate, color="tab:green", alpha=0.2, label=f"gate band g ± {gate:.2f} m/s²")
        gate_open = _gate_open(data, seg)
        if gate_open is not None:
            tg, og = gate_open
            ax.fill_between(tg, 0, 1, where=~og, transform=ax.get_xaxis_transform(), color="tab:red",
                            alpha=0.15, lw=0, label=f"acc/mag correction off ({100 * np.mean(~og):.0f}% of samples)")
        ax.set_ylabel(f"{seg} IMU |a| (m/s²)")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), fontsize=8, ncol=4, frameon=False)
    axs[-1, 0].set_xlabel("time (s)")
    fig.suptitle("IMU acceleration magnitude and the fusion's accelerometer gate", fontsize=11)
    _margins(fig, 0.85, 0.15, 0.5, 0.75, hspace=0.35)
    return _save(fig, path)


def plot_errors(data: PlotData, path) -> Path | None:
    """3D error length (cm) of each joint over time, every mode; None without a reference."""
    if data.ref_world_m is None:
        return None
    plt = _plt()
    fig, axs = plt.subplots(3, 1, figsize=(12, 7.5), sharex=True)
    for k, j in enumerate(JOINTS):
        ax = axs[k]
        for mode, (t, p) in data.results.items():
            if j == "hip" and data.hip_source.get(mode) == "reference":
                continue
            e = np.linalg.norm(p[:, k] - interp_gapped(data.ref_time_s, data.ref_world_m[:, k], t), axis=1) * 100
            ax.plot(t, e, lw=0.8, color=MODE_COLORS.get(mode, "tab:purple"), label=mode)
        ax.set_ylabel(f"{j} error (cm)")
        ax.grid(alpha=0.3)
        ax.set_ylim(bottom=0)
        ax.legend(loc="upper right", fontsize=8, ncol=3)
    axs[0].set_title("3D joint position error against the reference", fontsize=10)
    axs[-1].set_xlabel("time (s)")
    _margins(fig, 0.85, 0.15, 0.5, 0.35, hspace=0.12)
    return _save(fig, path)


def plot_sticks(data: PlotData, path, n_instants: int = 6) -> Path:
    """The leg (hip-knee-ankle) in the image plane (camera X, Z) at ``n_instants`` times."""
    plt = _plt()
    tmin = max(float(t[0]) for t, _ in data.results.values())
    tmax = min(float(t[-1]) for t, _ in data.results.values())
    if data.ref_time_s is not None:
        tmin, tmax = max(tmin, float(data.ref_time_s[0])), min(tmax, float(data.ref_time_s[-1]))
    if data.moving_start_s is not None and tmin < data.moving_start_s < tmax - 1.0:
        tmin = float(data.moving_start_s) + 0.5  # show the motion, not the static start
    times = np.linspace(tmin + 0.05 * (tmax - tmin), tmax - 0.05 * (tmax - tmin), n_instants)
    fig, axs = plt.subplots(1, n_instants, figsize=(2.3 * n_instants, 3.9), sharey=True)
    axs = np.atleast_1d(axs)
    series = []
    if data.ref_world_m is not None:
        series.append(("reference", data.ref_time_s, data.ref_world_m, "black"))
    for mode, (t, p) in data.results.items():
        series.append((mode, t, p, MODE_COLORS.get(mode, "tab:purple")))
    all_pts = []
    for ax, ti in zip(axs, times):
        for name, t, p, color in series:
            q = interp_gapped(t, p, np.array([ti]))[0]
            qc = data.to_camera(q)
            all_pts.append(qc)
            style = dict(lw=6, alpha=0.25, zorder=1) if name == "reference" else dict(lw=1.3, zorder=2)
            ax.plot(qc[:, 0], qc[:, 1], "-o", color=color, ms=3, label=name, **style)
        ax.set_title(f"t = {ti:.2f} s", fontsize=9)
        ax.grid(alpha=0.3)
        ax.set_xlabel("X (m)")
    pts = np.concatenate([a.reshape(-1, 3) for a in all_pts])
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts):
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        c = (lo + hi) / 2
        half = max(hi[0] - lo[0], hi[1] - lo[1]) / 2 + 0.05
        for ax in axs:
            ax.set_xlim(c[0] - half, c[0] + half)
            ax.set_ylim(c[1] + half, c[1] - half)  # image convention: down is down
            ax.set_aspect("equal", adjustable="box")
    axs[0].set_ylabel("Z (m, image vertical, down +)")
    handles, labels = axs[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(series), fontsize=9)
    fig.suptitle("The leg in the image plane (hip at the top) at a few instants", fontsize=11)
    _margins(fig, 0.85, 0.15, 0.75, 0.6, wspace=0.1)
    return _save(fig, path)


def _margins(fig, left_in: float, right_in: float, bottom_in: float, top_in: float,
             wspace: float = 0.2, hspace: float = 0.2) -> None:
    """Fixed margins in inches (``tight_layout`` measures every text box with a draw of its
    own: a third of the report's plotting time; these figures' labels are known in advance)."""
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=left_in / w, right=1 - right_in / w, bottom=bottom_in / h, top=1 - top_in / h,
                        wspace=wspace, hspace=hspace)


def _save(fig, path) -> Path:
    import os
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.png")
    fig.savefig(tmp, dpi=90)
    _plt().close(fig)
    os.replace(tmp, path)
    return path


def make_all_plots(data: PlotData, out_dir, progress: bool = False) -> dict:
    """Every figure into ``out_dir`` (``plots/``): name -> path (tqdm bar with ``progress``)."""
    import sys

    from tqdm import tqdm
    out = Path(out_dir)
    jobs = [(f"joints_{m}", lambda m=m: plot_joints(data, m, out / f"joints_{m}.png")) for m in data.results]
    jobs += [("acceleration", lambda: plot_acceleration(data, out / "acceleration.png")),
             ("errors", lambda: plot_errors(data, out / "errors.png")),
             ("sticks", lambda: plot_sticks(data, out / "sticks.png"))]
    figs = {}
    for name, job in tqdm(jobs, desc="legtrack report", unit="figure", disable=not progress, file=sys.stderr,
                          leave=False):
        path = job()
        if path is not None:
            figs[name] = path
    return figs

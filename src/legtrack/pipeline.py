"""The tracking pipeline: a session folder in, one results folder out.

:func:`track` reads the session, runs the camera tracker when the camera or the fusion is
asked for, runs the IMU-only and fusion modes, and writes per mode:

- ``joints_<mode>.csv``: hip, knee, ankle centres (world NED, m);
- ``orientations_<mode>.csv``: thigh and shank ``q_world_segment`` (imu, fusion);
- ``angles_<mode>.csv``: hip and knee flexion (deg; :mod:`legtrack.kinematics.angles`);
- ``joints_<mode>.trc``, ``joints_<mode>.c3d``, ``angles_<mode>.mot`` and (imu, fusion)
  ``orientations_<mode>.sto``: the same results for OpenSim, in OpenSim's lab frame
  (:mod:`legtrack.kinematics.opensim`, docs/opensim.md);
- ``diagnostics_<mode>.npz`` (imu, fusion), ``camera_detections.csv`` (camera);
- fusion: the joints bridged through camera gaps (:mod:`legtrack.kinematics.hip_gap`, put into the
  result before it is written),
  ``fusion_flags_fusion.csv`` with the per-row ``hip_method``, ``camera_less`` and
  ``camera_disagree`` columns,
  and ``gait_events.csv`` (:mod:`legtrack.kinematics.stance`);

and ``run.json`` (versions, parameters and their hash, session hash, timings, hip source,
OpenSim frame, warnings, and the camera's and reference's clocks: declared or estimated
offset, drift, confidence; see :mod:`legtrack.clocks`).
Every file is written into a staging folder inside ``out_dir`` and moved into place with
``os.replace``: an interrupted run leaves complete files (old or new), never a part.
"""
from __future__ import annotations

import hashlib
import json
import os
import platform
import shutil
import sys
import time
import warnings
from dataclasses import asdict, is_dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

try:  # advisory locks: POSIX only; elsewhere stale staging folders are found by pid
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None

from . import __version__
from .camera import CameraParams, track_camera
from .clocks import synchronise, warn_if_low, with_reference_clock
from .errors import InputError, UsageError
from .fusion import FusionParams, run_fusion
from .io import read_session
from .io.csvio import atomic_write_text
from .io.opensim import OpenSimParams, params_from_session
from .kinematics.angles import angles_from_joints, angles_from_orientations, write_angles_csv
from .kinematics.hip_gap import HipGapParams, bridge_fusion, flag_columns, write_gap_files
from .kinematics.opensim import write_opensim_outputs

MODES = ("imu", "camera", "fusion")
PRESETS = ("default", "paper")


def check_preset(name: str) -> None:
    """Raise :class:`UsageError` unless ``name`` is one of :data:`PRESETS`."""
    if name not in PRESETS:
        raise UsageError(f"unknown preset {name!r}: expected one of {', '.join(PRESETS)}")


def parse_modes(text: str | None) -> tuple | None:
    """``"imu,fusion"`` -> ``("imu", "fusion")``; raises :class:`UsageError` for an unknown mode."""
    if text is None:
        return None
    modes = tuple(m.strip() for m in text.split(",") if m.strip())
    if not modes:
        raise UsageError(f"--modes is empty: expected a comma-separated list of {', '.join(MODES)}")
    bad = [m for m in modes if m not in MODES]
    if bad:
        raise UsageError(f"unknown mode {bad[0]!r}: expected a comma-separated list of {', '.join(MODES)}")
    return tuple(dict.fromkeys(modes))  # de-duplicated, order kept


def session_hash(session) -> str:
    """sha256 over ``session.toml`` and every data file it names (IMU files, video, frames, reference).

    Each file contributes its path relative to the session and its bytes, in a fixed order.
    """
    root = Path(session.root)
    cfg = session.config
    names = ["session.toml"] + [cfg.imus[s].file for s in sorted(cfg.imus)]
    if cfg.camera is not None:
        names.append(cfg.camera.file)
        if cfg.camera.frames:
            names.append(cfg.camera.frames)
    if cfg.reference is not None:
        names.append(cfg.reference.file)
    h = hashlib.sha256()
    for name in names:
        p = root / name
        h.update(name.encode("utf-8") + b"\0")
        if not p.is_file():
            h.update(b"<missing>\0")
            continue
        with open(p, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
        h.update(b"\0")
    return h.hexdigest()


def versions() -> dict:
    """Versions of legtrack, Python and the numerical libraries used."""
    out = {"legtrack": __version__, "python": platform.python_version(), "numpy": np.__version__}
    for mod, key in (("cv2", "opencv"), ("numba", "numba"), ("scipy", "scipy")):
        try:
            out[key] = __import__(mod).__version__
        except Exception:  # noqa: BLE001 - a missing optional library is recorded as such
            out[key] = None
    return out


def _plain(x):
    """Parameters (dataclasses, arrays, tuples) as JSON-ready values."""
    if is_dataclass(x) and not isinstance(x, type):
        return {k: _plain(v) for k, v in asdict(x).items()}
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if np.isfinite(v) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, (str, int, bool)) or x is None:
        return x
    return str(x)


def _summarise_hip_source(hs) -> str:
    if hs is None:
        return "unknown"
    if isinstance(hs, str):
        return hs
    a = np.asarray(hs)
    if a.ndim == 0:
        return str(a.item())
    vals, n = np.unique(a.astype(str), return_counts=True)
    if len(vals) == 1:
        return str(vals[0])
    return ", ".join(f"{v} ({c} samples)" for v, c in zip(vals, n))


def _diag_summary(diag, prefix: str = "") -> dict:
    """Counts of the boolean flags in a (nested) diagnostics mapping, e.g. how often a gate was open:
    ``{"imu_thigh/gate_open": {"true": n, "of": N}, ...}``."""
    out = {}
    if not isinstance(diag, dict):
        return out
    for k, v in diag.items():
        if isinstance(v, dict):
            out.update(_diag_summary(v, f"{prefix}{k}/"))
            continue
        try:
            a = np.asarray(v)
        except Exception:  # noqa: BLE001 - not an array: not a flag
            continue
        if a.dtype == bool and a.size:
            out[f"{prefix}{k}"] = {"true": int(a.sum()), "of": int(a.size)}
    return out


def _camera_pose_summary(diag) -> dict:
    """The correction of the written ``q_world_camera`` the fusion learnt (docs/model.md,
    "Camera-pose states") at the last output row: ``{"north_deg", "east_deg", "down_deg":
    rotation vector (world), "angle_deg", "sd_deg": [3]}``, with the states; and the batch
    estimate from the image (``"image_estimate"``: ``{"pitch_heading_roll_deg"`` (camera
    axes x, y, z), ``"sd_deg"``, ``"frames"``, ``"applied_deg"``, ``"applied_about"``:
    "target", "camera" or "none"}``; {} without either."""
    c = (diag or {}).get("camera_pose") if isinstance(diag, dict) else None
    if not c:
        return {}
    out = {}
    if "delta_rad" in c:
        d, sd = np.asarray(c["delta_rad"], float), np.asarray(c["sd_rad"], float)
        ok = np.flatnonzero(np.all(np.isfinite(d), axis=1))
        if ok.shape[0]:
            i = ok[-1]
            out = {k: round(float(np.degrees(d[i, j])), 3) for j, k in enumerate(("north_deg", "east_deg", "down_deg"))}
            out["angle_deg"] = round(float(np.degrees(np.linalg.norm(d[i]))), 3)
            out["sd_deg"] = [round(float(np.degrees(v)), 3) for v in sd[i]]
    if "image_rotvec_camera_rad" in c:       # the batch estimate (docs/model.md, "The batch estimate")
        def deg(v):
            return [round(float(np.degrees(x)), 3) for x in np.asarray(v, float)]
        out["image_estimate"] = {"pitch_heading_roll_deg": deg(c["image_rotvec_camera_rad"]),
                                 "sd_deg": deg(c["image_sd_rad"]), "frames": int(c["image_frames"]),
                                 "applied_deg": deg(c["applied_rotvec_camera_rad"]),
                                 "applied_about": str(c["applied_about"])}
    return out


def _mount_summary(diag) -> dict:
    """The mounting correction the fusion learnt (docs/model.md, section 6a), at the last
    output row: per segment ``{"t_y": deg, "t_z": deg, "sd_deg": [.., ..]}``; {} without it."""
    m = (diag or {}).get("mount") if isinstance(diag, dict) else None
    if not m:
        return {}
    th, sd = np.asarray(m["theta_rad"], float), np.asarray(m["sd_rad"], float)
    ok = np.flatnonzero(np.all(np.isfinite(th.reshape(th.shape[0], -1)), axis=1))
    if ok.shape[0] == 0:
        return {}
    i = ok[-1]
    return {seg: {"t_y": round(float(np.degrees(th[i, k, 0])), 3), "t_z": round(float(np.degrees(th[i, k, 1])), 3),
                  "sd_deg": [round(float(np.degrees(v)), 3) for v in sd[i, k]]}
            for k, seg in enumerate(("thigh", "shank"))}


class _Staging:
    """A hidden folder inside ``out_dir``; :meth:`commit` moves its files into ``out_dir``.

    The folder holds ``.lock``, locked (``flock``) for as long as its run lives. The kernel
    drops the lock when the process ends, even if it is killed and left unreaped as a zombie,
    so a later run can tell a dead run's folder from a live one's without trusting pids.
    """

    def __init__(self, out_dir: Path):
        self.out = out_dir
        self.remove_stale(out_dir)
        self.dir = out_dir / f".staging-{os.getpid()}-{int(time.time() * 1000)}"
        self.dir.mkdir(parents=True)
        self._lock = _hold_lock(self.dir / ".lock")
        self.opensim: dict = {}  # mode -> the arrays the OpenSim-ready files are written from

    @staticmethod
    def remove_stale(out_dir: Path) -> None:
        """Delete staging folders left by killed runs (their process is gone)."""
        for d in out_dir.glob(".staging-*"):
            try:
                pid = int(d.name.split("-")[1])
            except (IndexError, ValueError):
                continue
            if pid == os.getpid():
                continue
            alive = _lock_held(d / ".lock")
            if alive is None:  # no lock file (being created, or no flock here): ask for the pid
                alive = _pid_alive(pid)
            if not alive:
                shutil.rmtree(d, ignore_errors=True)

    def commit(self) -> list:
        moved = []
        for p in sorted(self.dir.iterdir()):
            if p.is_file() and not p.name.startswith("."):  # a writer's own temp file is not a result
                os.replace(p, self.out / p.name)
                moved.append(p.name)
        return moved

    def close(self):
        if self._lock is not None:
            self._lock.close()
            self._lock = None
        shutil.rmtree(self.dir, ignore_errors=True)


def _hold_lock(path: Path):
    """Open ``path`` and hold an exclusive ``flock`` on it; None where flock does not exist."""
    if fcntl is None:
        return None
    f = open(path, "w")
    fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    return f


def _lock_held(path: Path):
    """True if a live process holds ``path``'s lock, False if nobody does, None if unknown."""
    if fcntl is None:
        return None
    try:
        f = open(path, "r+")
    except OSError:
        return None
    with f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        except OSError:
            return None
        fcntl.flock(f.fileno(), fcntl.LOCK_UN)
        return False


def _pid_alive(pid: int) -> bool:
    """Whether process ``pid`` runs; a zombie (dead, not yet reaped) counts as gone."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as f:
            state = f.read().rsplit(")", 1)[1].split()[0]
        return state not in ("Z", "X")
    except (OSError, IndexError):
        return True


def _write_mode_common(stage: _Staging, mode: str, t: np.ndarray, p: np.ndarray, angles: np.ndarray) -> None:
    """The files every mode has beside its own (``joints_<mode>.csv`` is the mode's):
    ``angles_<mode>.csv``; the arrays of the OpenSim-ready files are kept for the end of the run."""
    write_angles_csv(stage.dir / f"angles_{mode}.csv", t, angles)
    stage.opensim[mode] = {"time_s": t, "p_world_joints_m": p, "angles_deg": angles}


def _camera_params(preset: str):
    """The camera stage's parameters of a preset."""
    return CameraParams.paper() if preset == "paper" else CameraParams()


def _fusion_params(preset: str):
    """The fusion stage's parameters of a preset."""
    return FusionParams.paper() if preset == "paper" else FusionParams.default()


def parameters_sha256(preset: str, modes, opensim=None, sync: bool = True) -> str:
    """sha256 of everything that decides a run's results besides the session: the legtrack
    version, the preset, the modes, whether the clocks are synchronised, and the camera,
    fusion and OpenSim parameters the modes use.

    ``legtrack batch`` skips a session whose ``run.json`` has this hash and the session's
    :func:`session_hash`.
    """
    order = [m for m in MODES if m in tuple(modes)]
    doc = {"legtrack": __version__, "preset": preset, "modes": order, "sync": bool(sync),
           "opensim": _plain(opensim if opensim is not None else OpenSimParams())}
    if any(m in ("camera", "fusion") for m in order):
        doc["camera"] = _plain(_camera_params(preset))
    if any(m in ("imu", "fusion") for m in order):
        doc["fusion"] = _plain(_fusion_params(preset))
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode("utf-8")).hexdigest()


class _NoBar(list):
    """The stages without a progress bar (``tqdm``'s calls as no-ops)."""

    def set_postfix_str(self, _text) -> None:
        pass

    def close(self) -> None:
        pass


def _stage_bar(steps: list, progress: bool):
    """A tqdm bar over ``steps`` on stderr, or the plain list (no tqdm import) without
    ``progress``."""
    if not progress:
        return _NoBar(steps)
    from tqdm import tqdm
    return tqdm(steps, desc="legtrack track", unit="stage", file=sys.stderr, leave=False)


def track(session_dir, out_dir, modes=MODES, preset: str = "default", progress: bool = True,
          sync: bool = True, opensim=None) -> dict:
    """Track a session in the given modes and write the results folder.

    Parameters
    ----------
    session_dir : path
        A session folder (``legtrack-session/1``).
    out_dir : path
        Results folder (created; files of the same names are replaced atomically).
    modes : sequence of {"imu", "camera", "fusion"} or None
        None: every mode the session allows (``imu`` only without a camera).
    preset : {"default", "paper"}
        ``"default"``: ``CameraParams()`` and :meth:`FusionParams.default`; ``"paper"``:
        ``CameraParams.paper()`` (thresholded marker area, as the paper) and
        :meth:`FusionParams.paper` (the paper's Q and R, eqs 28-31).
    progress : bool
        tqdm progress bars on stderr.
    sync : bool
        Put the camera's and the reference's times on the session clock (:mod:`legtrack.clocks`):
        as declared in ``session.toml``, or estimated from the data and applied when the
        confidence suffices. ``False``: their times are used as written.
    opensim : legtrack.io.opensim.OpenSimParams, optional
        Units and conventions of the OpenSim-ready files (default ``OpenSimParams()``);
        ``opensim.heading_deg`` of ``session.toml`` is applied on top.

    Returns
    -------
    dict
        The content of ``run.json``.

    Raises
    ------
    UsageError
        Unknown mode or preset, or camera/fusion asked for a session without a camera.
    InputError
        The session cannot be read.
    """
    check_preset(preset)
    timings: dict = {}
    t0 = time.perf_counter()
    session = read_session(session_dir)
    timings["read_session_s"] = time.perf_counter() - t0
    has_camera = session.config.camera is not None
    if modes is None:
        modes = MODES if has_camera else ("imu",)
    modes = tuple(modes)
    bad = [m for m in modes if m not in MODES]
    if bad:
        raise UsageError(f"unknown mode {bad[0]!r}: expected some of {', '.join(MODES)}")
    if not has_camera and any(m in ("camera", "fusion") for m in modes):
        raise UsageError(f"{session.root / 'session.toml'}: the session has no [camera]: "
                         f"modes camera and fusion need one (use --modes imu)")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    order = [m for m in MODES if m in modes]

    run: dict = {
        "format": "legtrack-run/1",
        "created_utc": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "command": " ".join(["legtrack"] + sys.argv[1:]) if Path(sys.argv[0]).name == "legtrack" else None,
        "session": str(Path(session.root).resolve()),
        "session_name": session.config.name,
        "session_sha256": None,
        "parameters_sha256": None,
        "preset": preset,
        "versions": versions(),
        "parameters": {},
        "modes": {},
        "timings_s": timings,
        "counts": {},
        "warnings": [],
        "clocks": {},
    }
    t1 = time.perf_counter()
    run["session_sha256"] = session_hash(session)
    timings["hash_s"] = time.perf_counter() - t1
    osim_params = opensim if opensim is not None else OpenSimParams()
    run["parameters_sha256"] = parameters_sha256(preset, order, osim_params, sync)
    osim_params = params_from_session(session.config.extra, str(Path(session.root) / "session.toml"), osim_params)
    run["parameters"]["opensim"] = _plain(osim_params)

    need_camera = any(m in ("camera", "fusion") for m in order)
    steps = (["camera"] if need_camera else []) + [m for m in order if m != "camera"]
    stage = _Staging(out_dir)
    caught: list = []
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            bar = _stage_bar(steps, progress)
            camera_track = None
            imu_res = None
            if sync and session.reference is not None:
                ts = time.perf_counter()
                est = synchronise(session, "reference", session.reference.time_s, session.reference.points_m)
                warn_if_low(est)
                session = with_reference_clock(session, est)
                run["clocks"]["reference"] = est.as_dict()
                timings["sync_reference_s"] = time.perf_counter() - ts
            for step in bar:
                bar.set_postfix_str(step)
                ts = time.perf_counter()
                if step == "camera":
                    cparams = _camera_params(preset)
                    run["parameters"]["camera"] = _plain(cparams)
                    camera_track = track_camera(session, params=cparams, progress=progress)
                    timings["camera_s"] = time.perf_counter() - ts
                    if sync:
                        ts = time.perf_counter()
                        # any frame fixed to the camera will do: its own
                        est = synchronise(session, "camera", camera_track.frame_times_s,
                                          camera_track.p_camera_joints_m)
                        warn_if_low(est)
                        if est.applied:
                            camera_track.frame_times_s = est.to_session(camera_track.frame_times_s)
                        run["clocks"]["camera"] = est.as_dict()
                        timings["sync_camera_s"] = time.perf_counter() - ts
                    tc = np.asarray(camera_track.frame_times_s, float)
                    pc = np.asarray(camera_track.p_world_joints_m, float)
                    valid = np.all(np.isfinite(pc), axis=-1)
                    run["counts"]["camera"] = {"frames": int(len(tc)),
                                               "joint_found": {j: int(valid[:, k].sum())
                                                               for k, j in enumerate(("hip", "knee", "ankle"))}}
                    if "camera" in order:
                        camera_track.write(stage.dir)
                        _write_mode_common(stage, "camera", tc, pc, angles_from_joints(pc))
                        run["modes"]["camera"] = {"hip_source": "camera", "samples": int(len(tc)),
                                                  "missing": {j: int((~valid[:, k]).sum())
                                                              for k, j in enumerate(("hip", "knee", "ankle"))}}
                    continue
                fparams = _fusion_params(preset)
                run["parameters"]["fusion"] = _plain(fparams)
                cam_joints = camera_track.to_camera_joints() if step == "fusion" else None
                # fusion's chain depths use the IMU-only mode's orientations when it ran (same parameters)
                res = run_fusion(session, cam_joints, mode=step, params=fparams,
                                 imu=imu_res if step == "fusion" else None)
                if step == "imu":
                    imu_res = res
                timings[f"{step}_s"] = time.perf_counter() - ts
                gaps, extra_flags = {}, None
                if step == "fusion":            # the joints through camera gaps (kinematics.hip_gap)
                    bridge = bridge_fusion(session, res, camera_hip=(np.asarray(camera_track.frame_times_s, float),
                                                                     np.asarray(camera_track.p_world_joints_m,
                                                                                float)[:, 0]))
                    n_dis = int(bridge["camera_disagree"].sum())
                    if n_dis:
                        warnings.warn(f"fusion: the fused hip is more than {HipGapParams().camera_disagree_m:g} m "
                                      f"from the camera's on {n_dis} row(s) with the camera "
                                      "(fusion_flags_fusion.csv: camera_disagree)")
                    res.p_world_joints_m = bridge["p_world_joints_m"]
                    extra_flags = flag_columns(bridge)
                    gaps = write_gap_files(stage.dir, bridge)
                res.write(stage.dir, step, extra_flag_columns=extra_flags)
                t = np.asarray(res.time_s, float)
                p = np.asarray(res.p_world_joints_m, float)
                _write_mode_common(stage, step, t, p, angles_from_orientations(res.q_world_thigh,
                                                                              res.q_world_shank))
                stage.opensim[step].update(q_world_thigh=res.q_world_thigh, q_world_shank=res.q_world_shank)
                valid = np.all(np.isfinite(p), axis=-1)
                run["modes"][step] = {"hip_source": _summarise_hip_source(res.hip_source),
                                      "samples": int(len(t)),
                                      "missing": {j: int((~valid[:, k]).sum())
                                                  for k, j in enumerate(("hip", "knee", "ankle"))},
                                      "diagnostics": _diag_summary(res.diagnostics),
                                      "timings_s": _plain(res.timings_s),
                                      "fault_counts": _plain(res.fault_counts)}
                run["modes"][step].update(gaps)
                mnt = _mount_summary(res.diagnostics)
                if mnt:
                    run["modes"][step]["mounting_correction_deg"] = mnt
                cpose = _camera_pose_summary(res.diagnostics)
                if cpose:
                    run["modes"][step]["camera_pose_correction_deg"] = cpose
            bar.close()
            run["opensim"] = write_opensim_outputs(stage.dir, stage.opensim, session.config.subject.side, osim_params)
            for w in run["opensim"]["warnings"]:
                warnings.warn(w)
        run["warnings"] = sorted({f"{w.category.__name__}: {w.message}" for w in caught})
        run["timings_s"]["total_s"] = time.perf_counter() - t0
        for mode in order:
            run["modes"].setdefault(mode, {})["files"] = sorted(p.name for p in stage.dir.iterdir()
                                                                if mode in p.name)
        atomic_write_text(stage.dir / "run.json", json.dumps(_plain(run), indent=1) + "\n")
        stage.commit()
    finally:
        stage.close()
    return run

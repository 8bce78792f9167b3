"""Overlay video: the session's video with the blobs, marker labels, missing-marker flags and
the reprojected joint estimates drawn on every frame (OpenCV, ``mp4v``).

Without a results folder the camera tracker runs on the fly (streaming) and its own
detections and joints are drawn. With one, ``camera_detections.csv`` gives the labels and
flags and every ``joints_<mode>.csv`` is reprojected (world -> camera -> pixels, with the
session's distortion), each mode in its own colour.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError, UsageError
from ..io.model import ClockConfig, Session
from ..io.results import read_joints_csv
from ..io.video import READ_AHEAD_FRAMES
from . import geometry as geo
from .identify import MARKERS
from .track import CameraParams, CameraTracker, iter_video_frames, read_detections_csv

#: BGR colours of the joint estimates per mode.
MODE_COLORS = {"camera": (0, 200, 255), "fusion": (255, 0, 255), "imu": (255, 200, 0), "truth": (255, 255, 255)}
MARKER_COLORS = {"hip": (0, 0, 255), "knee": (255, 128, 0), "ankle": (0, 255, 255)}


def _session_frame_times(cam, frame_times_s: np.ndarray, results_dir: Path) -> np.ndarray:
    """Frame times on the session clock: with the camera clock the run applied (``run.json``
    ``clocks.camera``), else the one ``session.toml`` declares; unchanged without either."""
    run = results_dir / "run.json"
    if run.is_file():
        try:
            c = json.loads(run.read_text()).get("clocks", {}).get("camera", {})
        except (OSError, ValueError):
            c = {}
        if c.get("applied") and c.get("offset_s") is not None:
            return ClockConfig("own", float(c["offset_s"]), float(c.get("drift_ppm") or 0.0)).to_session(frame_times_s)
    return cam.clock.to_session(frame_times_s)


def _joints_at_frames(path: Path, frame_times_s: np.ndarray, fps: float) -> np.ndarray:
    """Joint centres (F, 3, 3) of a ``joints_<mode>.csv`` at the frame times: the nearest row within half a frame."""
    t, p = read_joints_csv(path)
    out = np.full((len(frame_times_s), 3, 3), np.nan)
    if len(t) == 0:
        return out
    i = np.clip(np.searchsorted(t, frame_times_s), 1, max(len(t) - 1, 1))
    i0 = np.where(np.abs(t[i - 1] - frame_times_s) <= np.abs(t[np.minimum(i, len(t) - 1)] - frame_times_s), i - 1,
                  np.minimum(i, len(t) - 1))
    good = np.abs(t[i0] - frame_times_s) <= 0.5 / fps + 1e-9
    out[good] = p[i0[good]]
    return out


def _draw_joints(img, uv: np.ndarray, color, label: str, y_legend: int) -> None:
    pts = [None if not np.all(np.isfinite(q)) else (int(round(q[0])), int(round(q[1]))) for q in uv]
    for a, b in ((0, 1), (1, 2)):
        if pts[a] is not None and pts[b] is not None:
            cv2.line(img, pts[a], pts[b], color, 1, cv2.LINE_AA)
    for q in pts:
        if q is not None:
            cv2.drawMarker(img, q, color, cv2.MARKER_CROSS, 9, 1, cv2.LINE_AA)
    cv2.putText(img, label, (img.shape[1] - 90, y_legend), cv2.FONT_HERSHEY_SIMPLEX, 0.45, color, 1, cv2.LINE_AA)


def draw_frame(img: np.ndarray, uv_px: np.ndarray, status, joints_uv: dict, frame_index: int, t_s: float,
               blob_boxes=None) -> np.ndarray:
    """Draw one frame's overlay in place and return it.

    Parameters
    ----------
    img : ndarray (H, W, 3) uint8 BGR
    uv_px : ndarray (3, 2)
        Marker centroids, NaN if missing.
    status : sequence of 3 str
        ``"ok"`` or the missing reason.
    joints_uv : dict
        ``mode -> (3, 2)`` reprojected joint centres (pixels).
    blob_boxes : ndarray (n, 4) or None
        Every candidate blob's window ``u0, v0, u1, v1`` (drawn thin grey).
    """
    if blob_boxes is not None:
        for u0, v0, u1, v1 in np.asarray(blob_boxes, int):
            cv2.rectangle(img, (int(u0), int(v0)), (int(u1) - 1, int(v1) - 1), (160, 160, 160), 1)
    y = 18
    for m, name in enumerate(MARKERS):
        col = MARKER_COLORS[name]
        if status[m] == "ok" and np.all(np.isfinite(uv_px[m])):
            c = (int(round(uv_px[m, 0])), int(round(uv_px[m, 1])))
            cv2.circle(img, c, 9, col, 1, cv2.LINE_AA)
            cv2.putText(img, name, (c[0] + 11, c[1] + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.45, col, 1, cv2.LINE_AA)
        else:
            cv2.putText(img, f"{name}: MISSING ({status[m]})", (8, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 255), 1,
                        cv2.LINE_AA)
            y += 16
    yl = 18
    for mode, uv in joints_uv.items():
        _draw_joints(img, uv, MODE_COLORS.get(mode, (200, 200, 200)), f"+ {mode}", yl)
        yl += 16
    cv2.putText(img, f"frame {frame_index}  t={t_s:.3f} s", (8, img.shape[0] - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                (255, 255, 255), 1, cv2.LINE_AA)
    return img


def render_overlay(session: Session, out_file, results_dir=None, params: CameraParams = CameraParams(),
                   progress: bool = False, png_frames=()) -> Path:
    """Write the overlay video ``out_file`` (mp4v) atomically (temporary file, then rename).

    Parameters
    ----------
    session : Session
    out_file : path
        ``.mp4`` (or ``.avi``) file to write.
    results_dir : path, optional
        A tracking run's folder (``camera_detections.csv``, ``joints_<mode>.csv``).
    params : CameraParams
        Used when the tracker runs on the fly.
    png_frames : sequence of int
        Also save these frames as ``<out_file stem>_frame<N>.png`` beside the video.

    Returns
    -------
    Path of the video.
    """
    cfg = session.config
    if cfg.camera is None or cfg.markers is None:
        raise UsageError(f"session {session.root}: no [camera] section, nothing to overlay")
    cam = cfg.camera
    out_file = Path(out_file)
    out_file.parent.mkdir(parents=True, exist_ok=True)
    times = session.frame_times_s
    expected = None if times is None or cam.frames is None else len(times)
    det = None
    joints = {}
    if results_dir is not None:
        rd = Path(results_dir)
        if not rd.is_dir():
            raise UsageError(f"results folder {rd} not found")
        if (rd / "camera_detections.csv").is_file():
            det = read_detections_csv(rd / "camera_detections.csv")
        if expected is None:
            raise UsageError("drawing results needs the frame times (frames.csv) of the session")
        times = _session_frame_times(cam, times, rd)
        for f in sorted(rd.glob("joints_*.csv")):
            mode = f.stem[len("joints_"):]
            joints[mode] = _joints_at_frames(f, times, cam.fps)
        if det is None and not joints:
            raise UsageError(f"{rd} holds neither camera_detections.csv nor joints_<mode>.csv")
    tracker = CameraTracker(cam, cfg.markers, cfg.subject, params) if det is None else None
    tmp = out_file.with_name(f".{out_file.stem}.{os.getpid()}.tmp{out_file.suffix or '.mp4'}")
    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), float(cam.fps), (cam.width_px, cam.height_px))
    if not writer.isOpened():
        raise InputError(str(out_file), "", "could not open a video writer (mp4v) for this file")
    ok = False
    try:
        it = iter_video_frames(session, expected, read_ahead=READ_AHEAD_FRAMES)
        if progress:
            from tqdm import tqdm
            it = tqdm(it, total=expected, desc="overlay", unit="frame")
        png_frames = set(int(i) for i in png_frames)
        for i, frame in it:
            t = float(times[i]) if expected is not None else cam.t0_s + i / cam.fps
            boxes = None
            juv = {}
            if tracker is not None:
                r = tracker.process(frame, t)
                uv, status = r.uv_px, r.status
                boxes = r.blobs.bbox
                juv["camera"] = geo.project(np.nan_to_num(r.p_camera_joints_m, nan=1.0), cam)
                juv["camera"][~np.all(np.isfinite(r.p_camera_joints_m), axis=1)] = np.nan
            else:
                rows = np.flatnonzero(det["frame"] == i)
                uv = np.full((3, 2), np.nan)
                status = ["not_found"] * 3
                for k in rows:
                    m = MARKERS.index(det["marker"][k])
                    uv[m] = det["u_px"][k], det["v_px"][k]
                    status[m] = det["status"][k]
            for mode, pw in joints.items():
                pc = geo.world_to_camera(pw[i], cam)
                good = np.all(np.isfinite(pc), axis=1) & (np.nan_to_num(pc[:, 2]) > 0)
                q = np.full((3, 2), np.nan)
                if good.any():
                    q[good] = geo.project(pc[good], cam)
                juv[mode] = q
            img = draw_frame(frame.copy(), uv, status, juv, i, t, boxes)
            writer.write(img)
            if i in png_frames:
                cv2.imwrite(str(out_file.with_name(f"{out_file.stem}_frame{i}.png")), img)
        ok = True
    finally:
        writer.release()
        if ok:
            os.replace(tmp, out_file)
        elif tmp.exists():
            tmp.unlink()
    return out_file

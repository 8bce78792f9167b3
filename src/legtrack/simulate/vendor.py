"""Write a simulated session in the vendors' formats, as a lab would bring it.

``export_vendor(session_dir, out_dir)`` turns a simulated session folder into the files a
lab with two Xsens sensors, a webcam and a Vicon system has after a recording:

- ``xsens/<trial>_<ID>.txt``: two MT Manager exports (tab-separated, ``//`` header with the
  update rate and device id, ``PacketCounter`` with leading zeros that wraps past 65535,
  ``SampleTimeFine`` ticks that wrap past 2**32, magnetometer in normalised units);
- ``vicon/<trial>.csv``: a Nexus CSV export (Trajectories section) in the lab's frame
  (z up, millimetres) with Vicon labels: ``RHJC`` (the hip joint centre), ``RKNE``/``RKNM``
  (lateral and medial knee: their mean is the knee joint centre), ``RANK``/``RMED`` (the
  ankle's); Vicon's clock starts ``reference_lead_s`` before the IMUs';
- ``webcam/video.mp4`` and ``webcam/frames.csv``: the video and its frame times on the
  webcam's own clock, ``t_cam = (1 + 1e-6 * drift_ppm) * t_session + offset_s``;
- ``lab_notes.toml``: a template ``session.toml`` with what a lab measures by hand
  (subject, lever arms, earth field, camera intrinsics and pose, markers, the Vicon
  origin). The sensor mountings (``q_segment_sensor``) are written nowhere.

``export.json`` records the exporter's own choices (device ids, offsets, drift, labels,
the lab frame's heading) so a test can check what an import recovers.
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from ..io import read_session
from ..io.csvio import atomic_write_text
from ..io.optical import write_nexus_csv
from ..io.session_io import config_to_dict, write_frames_csv
from ..io.toml_write import dumps
from ..io.xsens import SAMPLE_TIME_FINE_HZ, write_xsens_txt
from ..rotations import quat_rotate, quat_to_matrix
from .truth import read_truth

#: Half the knee's and the ankle's width: the lateral and medial markers sit this far
#: either side of the joint centre along the joint axis (segment z), metres.
KNEE_HALF_WIDTH_M = 0.05
ANKLE_HALF_WIDTH_M = 0.035


def _nearest(t_truth: np.ndarray, t: np.ndarray) -> np.ndarray:
    i = np.clip(np.searchsorted(t_truth, t), 1, len(t_truth) - 1)
    return np.where(np.abs(t_truth[i - 1] - t) <= np.abs(t_truth[i] - t), i - 1, i)


#: The webcam clock the exporter gives a simulated session whose camera is on the session clock.
DEFAULT_CAMERA_OFFSET_S = 0.137
DEFAULT_CAMERA_DRIFT_PPM = 80.0


def _device_clock(params: dict, name: str) -> tuple[float, float]:
    """The simulator's own clock of ``camera`` or ``reference``: ``(offset_s, drift_ppm)`` (0, 0 if none)."""
    return float(params.get(f"{name}_clock_offset_s", 0.0)), float(params.get(f"{name}_clock_drift_ppm", 0.0))


def export_vendor(session_dir, out_dir, camera_offset_s: float | None = None, camera_drift_ppm: float | None = None,
                  reference_lead_s: float = 0.0, thigh_id: str = "00B4A001", shank_id: str = "00B4A002",
                  counter_start: int = 65_000, sample_time_fine_start: int = 2**32 - 40_000,
                  trial: str = "MT_walk-000") -> dict:
    """Write a simulated session folder's recording in the vendors' formats.

    Parameters
    ----------
    session_dir : path
        A folder written by :func:`legtrack.simulate.simulate_session` (with ``truth.npz``).
    out_dir : path
        Folder to write (created).
    camera_offset_s, camera_drift_ppm : float, optional
        The webcam clock against the imported session's (IMU) clock:
        ``t_cam = (1 + 1e-6 drift) t_session + offset``. Default: the simulator's own camera
        clock when it has one (``SimParams.camera_clock_*``), else 0.137 s and 80 ppm.
    reference_lead_s : float
        Vicon's clock runs this far ahead of the simulated reference clock (whole frames),
        as when the capture starts before the IMUs.
    thigh_id, shank_id : str
        Xsens device ids (8 hex digits).
    counter_start, sample_time_fine_start : int
        ``PacketCounter`` and ``SampleTimeFine`` of the first sample (defaults make both wrap
        within the first seconds).
    trial : str
        File-name prefix of the Xsens exports (``<trial>_<ID>.txt``).

    Returns
    -------
    dict
        What was written and the exporter's choices (also in ``out_dir/export.json``):
        ``xsens`` (segment -> path), ``nexus``, ``video``, ``frames``, ``lab_notes``,
        ``labels`` (the label map text), ``session_shift_s`` (the imported session clock is
        the simulator's minus this), ``camera_offset_s``, ``camera_drift_ppm``,
        ``reference_offset_s``, ``reference_drift_ppm`` (the Vicon clock against the imported
        session's), ``reference_heading_deg``.
    """
    src = Path(session_dir)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    s = read_session(src)
    cfg = s.config
    truth = read_truth(src)
    field_norm = float(np.linalg.norm(cfg.world.magnetic_field_uT))
    # The import's session clock starts at the earliest SampleTimeFine of the two exports.
    t_first = {seg: s.imu[seg].time_s[0] for seg in ("thigh", "shank")}
    stf0 = min(int(round(t * SAMPLE_TIME_FINE_HZ)) for t in t_first.values())
    shift = stf0 / SAMPLE_TIME_FINE_HZ
    written: dict = {"xsens": {}}
    rate = 1.0 / float(np.median(np.diff(s.imu["thigh"].time_s)))
    for seg, dev in (("thigh", thigh_id), ("shank", shank_id)):
        rec = s.imu[seg]
        stf = sample_time_fine_start + np.round(rec.time_s * SAMPLE_TIME_FINE_HZ).astype(np.int64) - stf0
        pc = counter_start + np.arange(len(rec.time_s), dtype=np.int64)   # one packet per sample, none lost
        p = out / "xsens" / f"{trial}_{dev}.txt"
        write_xsens_txt(p, pc, rec.acc_m_s2, rec.gyr_rad_s, rec.mag_uT / field_norm if rec.has_mag else None,
                        sample_time_fine=stf, update_rate_hz=rate, device_id=dev,
                        extra_header=("Firmware Version: 4.4.0", "Coordinate system: ENU"))
        written["xsens"][seg] = str(p)

    params = json.loads(truth.params_json)
    # Vicon: joint centres as markers in the lab frame (z up), its clock started earlier.
    ref = s.reference
    R_wr = quat_to_matrix(cfg.reference.q_world_reference)
    k = _nearest(truth.time_s, ref.time_s)
    z_thigh = quat_rotate(truth.q_world_thigh[k], np.array([0.0, 0.0, 1.0])) @ R_wr     # reference frame
    z_shank = quat_rotate(truth.q_world_shank[k], np.array([0.0, 0.0, 1.0])) @ R_wr
    lateral = -1.0 if cfg.subject.side == "right" else 1.0                            # segment z points left
    hip, knee, ankle = ref.points_m[:, 0], ref.points_m[:, 1], ref.points_m[:, 2]
    side = "R" if cfg.subject.side == "right" else "L"
    markers = {f"{side}HJC": hip,
               f"{side}KNE": knee + lateral * KNEE_HALF_WIDTH_M * z_thigh,
               f"{side}KNM": knee - lateral * KNEE_HALF_WIDTH_M * z_thigh,
               f"{side}ANK": ankle + lateral * ANKLE_HALF_WIDTH_M * z_shank,
               f"{side}MED": ankle - lateral * ANKLE_HALF_WIDTH_M * z_shank}
    ref_rate = 1.0 / float(np.median(np.diff(ref.time_s)))
    lead = round(reference_lead_s * ref_rate) / ref_rate
    # Vicon time = the simulated reference clock + lead, that clock = off_r + (1 + d_r) t_sim, and
    # the imported session clock t_imp = t_sim - shift: Vicon = off_r + lead + (1 + d_r) shift + (1 + d_r) t_imp.
    off_r, d_r = _device_clock(params, "reference")
    t_vicon = ref.time_s + lead
    p = out / "vicon" / f"{trial}.csv"
    write_nexus_csv(p, t_vicon, markers, rate_hz=ref_rate)
    written["nexus"] = str(p)
    written["labels"] = f"hip={side}HJC,knee={side}KNE+{side}KNM,ankle={side}ANK+{side}MED"

    # Webcam: the video, and its frame times on its own clock.
    notes = config_to_dict(cfg)
    if cfg.camera is not None:
        vdir = out / "webcam"
        vdir.mkdir(parents=True, exist_ok=True)
        dst = vdir / Path(cfg.camera.file).name
        if dst.exists():
            dst.unlink()
        try:
            os.link(src / cfg.camera.file, dst)
        except OSError:
            shutil.copyfile(src / cfg.camera.file, dst)
        off_c, d_c = _device_clock(params, "camera")
        t_sim = (s.frame_times_s - off_c) / (1.0 + 1e-6 * d_c)
        if camera_offset_s is None:
            camera_offset_s = off_c + (1.0 + 1e-6 * d_c) * shift if (off_c, d_c) != (0.0, 0.0) \
                else DEFAULT_CAMERA_OFFSET_S
        if camera_drift_ppm is None:
            camera_drift_ppm = d_c if (off_c, d_c) != (0.0, 0.0) else DEFAULT_CAMERA_DRIFT_PPM
        t_cam = (1.0 + 1e-6 * camera_drift_ppm) * (t_sim - shift) + camera_offset_s
        write_frames_csv(vdir / "frames.csv", t_cam)
        written.update(video=str(dst), frames=str(vdir / "frames.csv"))
        for key in ("file", "frames", "t0_s", "clock", "time_offset_s", "clock_drift_ppm"):
            notes["camera"].pop(key, None)
    else:
        notes.pop("camera", None)
        notes.pop("markers", None)

    # The lab's hand-measured set-up: no mountings, no file names, the Vicon origin only.
    for seg in ("thigh", "shank"):
        notes["imu"][seg].pop("q_segment_sensor")
        notes["imu"][seg].pop("file")
    heading = float(np.degrees(np.arctan2(R_wr[1, 0], R_wr[0, 0])))
    notes["reference"] = {"p_world_reference_m": [float(x) for x in cfg.reference.p_world_reference_m]}
    notes.pop("description", None)
    notes["name"] = trial
    p = out / "lab_notes.toml"
    atomic_write_text(p, "# What the lab measured by hand (a template for `legtrack import --template`).\n"
                         "# The sensors' mountings on the segments are not known.\n" + dumps(notes))
    written["lab_notes"] = str(p)
    written.update(session_shift_s=shift, camera_offset_s=None if camera_offset_s is None else float(camera_offset_s),
                   camera_drift_ppm=None if camera_drift_ppm is None else float(camera_drift_ppm),
                   reference_offset_s=round(off_r + lead + (1.0 + 1e-6 * d_r) * shift, 9), reference_drift_ppm=d_r,
                   reference_heading_deg=heading, reference_vertical_axis="z", device_ids=[thigh_id, shank_id],
                   field_uT=field_norm)
    atomic_write_text(out / "export.json", json.dumps(written, indent=2) + "\n")
    return written

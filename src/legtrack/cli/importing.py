"""``legtrack import xsens|csv ...``: a session folder from a lab's own files.

``import xsens FILES... --thigh ID --shank ID --out SESSION`` reads MT Manager exports;
``import csv --mapping MAP.toml --thigh FILE --shank FILE --out SESSION`` reads any IMU CSV
through a mapping file. Both take the rest of ``session.toml`` from a template and the
command line, optionally a video (with ``frames.csv`` or ``--fps``/``--t0``) and an
optical reference (C3D, TRC, Vicon Nexus CSV) with a label map. See
``docs/real-recordings.md``.
"""
from __future__ import annotations

from .calibrate import _floats


def _common(p) -> None:
    p.add_argument("--out", required=True, metavar="SESSION", help="session folder to write (must not exist)")
    p.add_argument("--force", action="store_true", help="replace an existing folder (once the new one is complete)")
    p.add_argument("--template", metavar="TOML", help="a session.toml with the keys the files do not hold "
                                                     "(subject, lever arms, camera, markers...); the options win")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="any session.toml key, a TOML value (e.g. --set subject.thigh_length_m=0.41); repeatable")
    p.add_argument("--name", help="session name (default: the folder's name)")
    p.add_argument("--side", choices=("right", "left"), help="instrumented leg")
    p.add_argument("--thigh-length", type=float, metavar="M", help="hip to knee joint centre, metres")
    p.add_argument("--shank-length", type=float, metavar="M", help="knee to ankle joint centre, metres")
    p.add_argument("--thigh-knee", metavar="X,Y,Z", help="knee joint centre in the thigh sensor's frame, metres "
                                                         "(imu.thigh.p_sensor_knee_m)")
    p.add_argument("--shank-knee", metavar="X,Y,Z", help="knee joint centre in the shank sensor's frame, metres")
    p.add_argument("--field-ut", type=float, default=None, metavar="UT",
                   help="local earth field, total intensity in uT (default: the template's, else 48.3 = "
                        "|[20, 0, 44]|); look it up with the NOAA or BGS World Magnetic Model calculator")
    p.add_argument("--dip-deg", type=float, default=None, metavar="DEG",
                   help="its inclination below the horizontal, degrees (default: the template's, else 65.6)")
    c = p.add_argument_group("camera (optional)")
    c.add_argument("--video", metavar="FILE", help="the video; intrinsics, pose and [markers] from the template/--set")
    c.add_argument("--frames", metavar="CSV", help="frames.csv (frame,time_s) on the camera's clock")
    c.add_argument("--fps", type=float, help="without --frames: frame rate (frame i at t0 + i / fps)")
    c.add_argument("--t0", type=float, metavar="S", help="without --frames: time of frame 0, camera clock")
    c.add_argument("--camera-clock", choices=("session", "own", "unknown"),
                   help="how the camera's times relate to the IMUs' (see the session format's Clocks)")
    c.add_argument("--camera-offset-s", type=float, metavar="S", help="with --camera-clock own: time_offset_s")
    c.add_argument("--camera-drift-ppm", type=float, metavar="PPM", help="with --camera-clock own: clock_drift_ppm")
    r = p.add_argument_group("optical reference (optional)")
    r.add_argument("--reference", metavar="FILE", help="markers: .c3d, .trc, a Vicon Nexus .csv or a Qualisys QTM "
                                                           "3D .tsv export")
    r.add_argument("--labels", default="hip=hip,knee=knee,ankle=ankle", metavar="MAP",
                   help="joint centres from the file's labels: hip=RHJC,knee=RKNE+RKNM,ankle=RAJC "
                        "('+': the mean of markers); default hip=hip,knee=knee,ankle=ankle")
    r.add_argument("--reference-up", metavar="AXIS", help="the lab's axis that points up: z (Vicon, Qualisys), "
                                                          "y (OpenSim), -z ...; sets q_world_reference")
    r.add_argument("--reference-heading-deg", type=float, default=None, metavar="H",
                   help="with --reference-up: compass heading of the lab's first horizontal axis, degrees "
                        "clockwise from magnetic north (default 0; or run `legtrack calibrate reference-world "
                        "--heading-from-imus` afterwards)")
    r.add_argument("--reference-position", metavar="X,Y,Z", help="p_world_reference_m (default: template, else 0,0,0)")
    r.add_argument("--reference-clock", choices=("session", "own", "unknown"), help="as --camera-clock")
    r.add_argument("--reference-offset-s", type=float, metavar="S", help="with --reference-clock own")
    r.add_argument("--reference-drift-ppm", type=float, metavar="PPM", help="with --reference-clock own")
    p.add_argument("--apply-clocks", action="store_true",
                   help="convert the times of a clock declared own (with offset and drift) to the session clock "
                        "on writing, and declare it session (for trackers that do not read the Clocks keys)")
    p.add_argument("--quiet", action="store_true", help="print only the session folder")


def register(subparsers) -> None:
    p = subparsers.add_parser("import", help="a session folder from Xsens, CSV, C3D/TRC/Nexus files",
                              description="Import a lab's recording into a session folder (legtrack-session/1): "
                                          "IMUs, optionally a video and an optical reference. Writes a summary "
                                          "(import_summary.md/.json) and checks the folder with legtrack validate.")
    sub = p.add_subparsers(dest="source", metavar="SOURCE")
    x = sub.add_parser("xsens", help="Xsens MT Manager .txt exports",
                       description="Xsens MT Manager exports (.txt, any delimiter). Name the two sensors by device "
                                   "id (--thigh/--shank), with a file prefix, or with OpenSense's "
                                   "myIMUMappings.xml.")
    x.add_argument("files", nargs="*", metavar="FILE", help="the exports (or give --prefix / --opensense-mapping)")
    x.add_argument("--thigh", metavar="ID", help="device id of the thigh sensor (e.g. 00B421AF)")
    x.add_argument("--shank", metavar="ID", help="device id of the shank sensor")
    x.add_argument("--prefix", metavar="PATH", help="files PREFIX_<ID>.txt (OpenSense's trial prefix, with its folder)")
    x.add_argument("--opensense-mapping", metavar="XML", help="OpenSense myIMUMappings.xml: the trial prefix, and "
                                                              "femur_<side>_imu / tibia_<side>_imu as thigh / shank")
    x.add_argument("--rate-hz", type=float, metavar="HZ",
                   help="update rate, for exports without SampleTimeFine and without '// Update Rate'")
    x.add_argument("--gyr-unit", choices=("auto", "rad/s", "deg/s"), default="auto",
                   help="unit of the Gyr columns (default auto: as the file states, else MT Manager's rad/s unless "
                        "the on-board orientation, the accelerometer or the magnitude show deg/s, then converted)")
    _common(x)
    x.set_defaults(func=run_xsens, _parser=x)
    c = sub.add_parser("csv", help="any IMU CSV through a TOML mapping file",
                       description="IMU CSV files through a mapping file (columns, units, time, axes): see "
                                   "examples/apdm_format7.toml and docs/real-recordings.md.")
    c.add_argument("--mapping", required=True, metavar="TOML", help="the mapping file")
    c.add_argument("--thigh", required=True, metavar="FILE", help="the thigh sensor's file")
    c.add_argument("--shank", required=True, metavar="FILE", help="the shank sensor's file (may be the same)")
    _common(c)
    c.set_defaults(func=run_csv, _parser=c)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


# ---------------------------------------------------------------------------- sensors

def _norm_id(s: str) -> str:
    return s.strip().lstrip("_").upper()


def _opensense(path, side: str):
    """``(prefix_path, thigh_id, shank_id)`` from an OpenSense ``myIMUMappings.xml``."""
    import xml.etree.ElementTree as ET
    from pathlib import Path

    from ..errors import InputError
    f = str(path)
    try:
        root = ET.parse(f).getroot()
    except (ET.ParseError, OSError) as e:
        raise InputError(f, "", f"not a readable XML file ({e})") from None
    prefix = root.findtext(".//trial_prefix")
    if not prefix or not prefix.strip():
        raise InputError(f, "trial_prefix", "missing: expected <trial_prefix>name</trial_prefix>")
    ids = {}
    for s in root.iter("ExperimentalSensor"):
        model = (s.findtext("name_in_model") or "").strip()
        ids[model] = _norm_id(s.get("name", ""))
    s0 = side[0]
    want = {"thigh": f"femur_{s0}_imu", "shank": f"tibia_{s0}_imu"}
    for seg, m in want.items():
        if m not in ids:
            raise InputError(f, "ExperimentalSensors", f"no sensor with name_in_model {m} (the {seg} of a "
                                                       f"{side} leg); found {', '.join(ids) or 'none'}")
    return Path(f).parent / prefix.strip(), ids[want["thigh"]], ids[want["shank"]]


def _xsens_files(args) -> dict:
    from pathlib import Path

    from ..errors import InputError, UsageError
    from ..io.xsens import read_xsens_txt
    if args.opensense_mapping:
        prefix, tid, sid = _opensense(args.opensense_mapping, args.side or "right")
        tid, sid = _norm_id(args.thigh) if args.thigh else tid, _norm_id(args.shank) if args.shank else sid
    else:
        if not (args.thigh and args.shank):
            raise UsageError("name the sensors: --thigh ID --shank ID (device ids), or --opensense-mapping XML")
        prefix, tid, sid = (Path(args.prefix) if args.prefix else None), _norm_id(args.thigh), _norm_id(args.shank)
    if tid == sid:
        raise UsageError(f"the thigh and the shank are the same sensor {tid}")
    ids = {"thigh": tid, "shank": sid}
    if prefix is not None and not args.files:
        paths = {}
        for seg, i in ids.items():
            cand = sorted(prefix.parent.glob(f"{prefix.name}_{i}.txt")) or \
                sorted(p for p in prefix.parent.glob(f"{prefix.name}*.txt") if p.stem.upper().endswith(i))
            if not cand:
                raise InputError(f"{prefix}_{i}.txt", "", f"missing file: no export of the {seg} sensor {i} "
                                                          f"with prefix {prefix.name}")
            paths[seg] = cand[0]
        return {seg: read_xsens_txt(p) for seg, p in paths.items()}
    if not args.files:
        raise UsageError("give the export files, or --prefix / --opensense-mapping")
    read = [read_xsens_txt(p) for p in args.files]
    out = {}
    for seg, i in ids.items():
        hit = [x for x in read if x.device_id and x.device_id.upper() == i]
        if not hit:
            have = ", ".join(f"{x.path.name} ({x.device_id or 'no id'})" for x in read)
            raise UsageError(f"no file of the {seg} sensor {i} among {have}")
        if len(hit) > 1:
            raise UsageError(f"{len(hit)} files of the {seg} sensor {i}: {', '.join(x.path.name for x in hit)}")
        out[seg] = hit[0]
    return out


# ---------------------------------------------------------------------------- session.toml

def _build_doc(args, notes: list) -> tuple[dict, float]:
    """The session.toml document (template, then options) and the field magnitude (uT) to scale with."""
    from pathlib import Path

    import numpy as np

    from ..calibration.frames import q_world_reference_from_heading
    from ..errors import UsageError
    from ..io.imu_import import DEFAULT_DIP_DEG, DEFAULT_FIELD_UT, field_vector_uT
    from ..io.session_import import complete_doc, merge, parse_set, read_template, set_key
    doc = read_template(args.template) if args.template else {}
    over: dict = {}
    for key, attr in (("subject.side", "side"), ("subject.thigh_length_m", "thigh_length"),
                      ("subject.shank_length_m", "shank_length"), ("name", "name")):
        v = getattr(args, attr)
        if v is not None:
            set_key(over, key, v)
    for seg in ("thigh", "shank"):
        v = getattr(args, f"{seg}_knee")
        if v is not None:
            set_key(over, f"imu.{seg}.p_sensor_knee_m", _floats(v, 3, f"--{seg}-knee"))
    old = np.asarray(doc.get("world", {}).get("magnetic_field_uT", []), float)
    if args.field_ut is not None or args.dip_deg is not None or old.shape != (3,):
        if old.shape == (3,) and np.linalg.norm(old) > 0:
            f0, d0 = float(np.linalg.norm(old)), float(np.degrees(np.arctan2(old[2], np.hypot(old[0], old[1]))))
        else:
            f0, d0 = DEFAULT_FIELD_UT, DEFAULT_DIP_DEG
            if args.field_ut is None:
                notes.append(f"--field-ut not given: world.magnetic_field_uT from {f0:.1f} uT (a central-"
                             f"European field; a normalised magnetometer is scaled with it); look up the local "
                             f"total intensity (NOAA/BGS WMM calculator)")
        fu = f0 if args.field_ut is None else args.field_ut
        if not fu > 0:
            raise UsageError(f"--field-ut must be positive, got {fu}")
        dip = d0 if args.dip_deg is None else args.dip_deg
        set_key(over, "world.magnetic_field_uT", [float(x) for x in field_vector_uT(fu, dip)])
    else:
        fu = float(np.linalg.norm(old))
    if "gravity_m_s2" not in doc.get("world", {}):
        set_key(over, "world.gravity_m_s2", 9.81)
    cam: dict = {}
    if args.video:
        if args.frames is None and args.fps is not None:
            cam["fps"] = args.fps
        if args.t0 is not None:
            cam["t0_s"] = args.t0
    elif args.frames or args.fps or args.t0 is not None:
        raise UsageError("--frames, --fps and --t0 need --video")
    ref: dict = {}
    if args.reference_heading_deg is not None and not args.reference_up:
        raise UsageError("--reference-heading-deg goes with --reference-up AXIS")
    if args.reference_up:
        try:
            q = q_world_reference_from_heading(args.reference_up, args.reference_heading_deg or 0.0)
        except ValueError as e:
            raise UsageError(f"--reference-up: {e}") from None
        ref["q_world_reference"] = [float(x) for x in q]
    if args.reference_position:
        ref["p_world_reference_m"] = _floats(args.reference_position, 3, "--reference-position")
    for name, sect, target in (("camera", cam, args.video), ("reference", ref, args.reference)):
        clock = getattr(args, f"{name}_clock")
        off, drift = getattr(args, f"{name}_offset_s"), getattr(args, f"{name}_drift_ppm")
        if (off is not None or drift is not None) and clock != "own":
            raise UsageError(f"--{name}-offset-s and --{name}-drift-ppm go with --{name}-clock own")
        if clock is not None:
            sect["clock"] = clock
        if off is not None:
            sect["time_offset_s"] = off
        if drift is not None:
            sect["clock_drift_ppm"] = drift
        if sect and not target:
            raise UsageError(f"the --{name}-* options need --{'video' if name == 'camera' else 'reference'} FILE")
    if cam:
        over["camera"] = cam
    if ref:
        over["reference"] = ref
    for item in args.set:
        k, v = parse_set(item)
        set_key(over, k, v)
    doc = merge(doc, over)
    if args.reference and "q_world_reference" not in doc.get("reference", {}):
        raise UsageError("the reference's orientation is unknown: give --reference-up AXIS (z for Vicon/Qualisys, "
                         "y for OpenSim) or reference.q_world_reference in the template")
    name = args.name or doc.get("name") or Path(args.out).name
    return complete_doc(doc, name, notes), fu


def _reference(args):
    from pathlib import Path

    from ..errors import UsageError
    from ..io.optical import joints_from_markers, parse_label_map, read_markers
    from ..io.session_import import _reference_summary
    if not args.reference:
        return None
    try:
        label_map = parse_label_map(args.labels)
    except ValueError as e:
        raise UsageError(f"--labels: {e}") from None
    t, pts, rate, unit = read_markers(args.reference)
    ref = joints_from_markers(args.reference, t, pts, label_map)
    fmt = {".c3d": "C3D", ".trc": "TRC", ".csv": "Vicon Nexus CSV", ".tsv": "Qualisys TSV"}[
        Path(args.reference).suffix.lower()]
    rs = _reference_summary(args.reference, ref, rate, unit, label_map, fmt)
    if args.reference_up:
        rs["vertical_axis"] = args.reference_up
    return ref, rs


def _frames(args):
    from ..errors import UsageError
    from ..io.session_io import read_frames_csv
    if not args.video:
        return None
    if args.frames:
        return read_frames_csv(args.frames)
    if args.fps is None:
        raise UsageError("--video needs --frames CSV, or --fps (and --t0)")
    return None


def _apply_clocks(doc: dict, reference, frame_times, notes: list):
    """``--apply-clocks``: device times declared ``own`` with an offset -> session times, ``clock = "session"``."""
    from dataclasses import replace

    from ..io.model import ClockConfig
    for name in ("camera", "reference"):
        sect = doc.get(name)
        if not isinstance(sect, dict) or sect.get("clock") != "own" or "time_offset_s" not in sect:
            continue
        off, drift = float(sect.pop("time_offset_s")), float(sect.pop("clock_drift_ppm", 0.0))
        to_session = ClockConfig("own", off, drift).to_session
        sect["clock"] = "session"
        if name == "camera":
            if frame_times is not None:
                frame_times = to_session(frame_times)
            else:
                sect["t0_s"] = float(to_session(sect.get("t0_s", 0.0)))
                if "fps" in sect:
                    sect["fps"] = float(sect["fps"]) * (1.0 + 1e-6 * drift)
        elif reference is not None:
            ref, rs = reference
            reference = (replace(ref, time_s=to_session(ref.time_s)), rs)
        notes.append(f"{name} times converted to the session clock (offset {off:g} s, drift {drift:g} ppm)")
    return reference, frame_times


def _finish(args, imus, notes) -> int:
    from ..io.session_import import summary_lines, write_imported_session
    doc = args._doc
    reference, frames = _reference(args), _frames(args)
    if args.apply_clocks:
        reference, frames = _apply_clocks(doc, reference, frames, notes)
    summary = write_imported_session(args.out, doc, imus, reference=reference, video=args.video,
                                     frame_times_s=frames, force=args.force, notes=notes)
    if args.quiet:
        print(args.out)
    else:
        print("\n".join(summary_lines(summary)[2:]))
        print(f"wrote {args.out} (summary: {args.out}/import_summary.md)")
    return 1 if summary["validate"] else 0


def _ranges(doc) -> dict:
    imu = doc.get("imu", {})
    return {seg: {"gyr": imu.get(seg, {}).get("gyr_range_rad_s"), "acc": imu.get(seg, {}).get("acc_range_m_s2")}
            for seg in ("thigh", "shank")}


def run_xsens(args) -> int:
    from ..io.imu_import import imus_from_xsens
    from ..errors import UsageError
    if args.rate_hz is not None and not args.rate_hz > 0:
        raise UsageError(f"--rate-hz must be positive, got {args.rate_hz}")
    notes: list = []
    args._doc, field_uT = _build_doc(args, notes)
    exports = _xsens_files(args)
    imus = imus_from_xsens(exports, field_uT=field_uT, rate_hz=args.rate_hz, ranges=_ranges(args._doc),
                           gyr_unit=args.gyr_unit)
    return _finish(args, imus, notes)


def run_csv(args) -> int:
    from ..io.imu_import import imus_from_csv
    notes: list = []
    args._doc, field_uT = _build_doc(args, notes)
    imus = imus_from_csv({"thigh": args.thigh, "shank": args.shank}, args.mapping, field_uT=field_uT,
                         ranges=_ranges(args._doc))
    return _finish(args, imus, notes)


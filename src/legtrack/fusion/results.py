"""The result record of :func:`legtrack.fusion.run_fusion` and its files."""
from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..io.csvio import write_numeric_csv
from ..io.results import write_joints_csv
from .faults import FLAG_NAMES
from .params import FusionParams

__all__ = ["FusionResult", "params_dict"]


@dataclass
class FusionResult:
    """Output of :func:`run_fusion`.

    Attributes
    ----------
    mode : str ``"imu"`` or ``"fusion"``.
    time_s : (N,) thigh IMU sample times, s.
    q_world_thigh, q_world_shank : (N, 4) segment orientations (segment -> world, NED).
    p_world_joints_m : (N, 3, 3) hip, knee, ankle, world, m (NaN without a hip).
    hip_source : ``"camera"``, ``"reference"`` or ``"none"``.
    x : (N, n) the filter state after each thigh sample (n = 20, or 24 with the mounting states: columns 20-23 thigh (t_y, t_z), shank (t_y, t_z), rad; 3 more, last, with the camera-pose states: ``delta`` (north, east, down), rad); p_diag : (N, n) diag of P.
    diagnostics : dict ``update type -> dict of arrays``; types ``imu_thigh``,
        ``imu_shank`` (time_s, innovation (.,7), S_diag (.,7), nis, gate_open = quaternion
        part used), ``knee`` (time_s, innovation (.,3), S (.,3,3), nis, gate_open) and
        ``camera`` (time_s, kind, innovation (.,6), S (.,6,6), nis, gate_open = accepted);
        with the mounting states ``mount`` (time_s, theta_rad (N, 2, 2) per segment
        (thigh, shank) x (t_y, t_z), sd_rad the same shape; docs/model.md, section 6a);
        with the camera-pose states ``camera_pose`` (time_s, delta_rad (N, 3) the rotation
        of the written ``q_world_camera``, world frame, sd_rad (N, 3); section 6b).
        ``faults`` (one boolean array per :data:`FLAG_NAMES` entry, per output row) and
        ``health`` (time_s, segment, reasons: one row per filter-health recovery).
    params : FusionParams
    timings_s : dict
    flags : (N,) uint32 per output row, bit ``i`` = :data:`FLAG_NAMES` ``[i]`` (None when
        not computed).
    fault_counts : dict
        Summary counts (rejected samples by cause, gaps, camera losses, recoveries; see
        docs/model.md, "Faults and filter health").
    warnings : list of str
        The same faults in words (also issued as :class:`FusionWarning`).
    """

    mode: str
    time_s: np.ndarray
    q_world_thigh: np.ndarray
    q_world_shank: np.ndarray
    p_world_joints_m: np.ndarray
    hip_source: str
    x: np.ndarray
    p_diag: np.ndarray
    diagnostics: dict
    params: FusionParams
    timings_s: dict = field(default_factory=dict)
    flags: np.ndarray | None = None
    fault_counts: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)

    def write(self, out_dir, mode: str | None = None, extra_flag_columns: dict | None = None) -> dict:
        """Write ``joints_<mode>.csv``, ``orientations_<mode>.csv``, ``diagnostics_<mode>.npz``
        and, when flags were computed, ``fusion_flags_<mode>.csv`` (``time_s, flags`` and one
        0/1 column per :data:`FLAG_NAMES` entry, one row per output row). Every file is
        written to a hidden temporary file beside it and renamed into place.

        Parameters
        ----------
        out_dir : path
        mode : str, optional
            The file names' mode; default ``self.mode``.
        extra_flag_columns : dict of str -> (N,) int array, optional
            More integer columns of ``fusion_flags_<mode>.csv``, after the flag bits, in the
            dict's order (e.g. :func:`legtrack.kinematics.hip_gap.flag_columns`).

        Returns ``{kind: path}``.
        """
        mode = mode or self.mode
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        paths = {"joints": out / f"joints_{mode}.csv", "orientations": out / f"orientations_{mode}.csv",
                 "diagnostics": out / f"diagnostics_{mode}.npz"}
        write_joints_csv(paths["joints"], self.time_s, self.p_world_joints_m)
        cols = ("time_s",) + tuple(f"{s}_q{c}" for s in ("thigh", "shank") for c in "wxyz")
        write_numeric_csv(paths["orientations"], cols,
                          np.column_stack([self.time_s, self.q_world_thigh, self.q_world_shank]))
        flat = {f"{k}/{name}": v for k, d in self.diagnostics.items() for name, v in d.items()}
        flat["meta/hip_source"] = np.array(self.hip_source)
        flat["meta/params"] = np.array(json.dumps(params_dict(self.params)))
        if self.flags is not None:
            flat["meta/flags"] = np.asarray(self.flags, np.uint32)
            flat["meta/flag_names"] = np.array(FLAG_NAMES)
        flat["meta/fault_counts"] = np.array(json.dumps(self.fault_counts))
        tmp = out / f".{paths['diagnostics'].stem}.{os.getpid()}.tmp.npz"
        try:
            np.savez_compressed(tmp, **flat)
            os.replace(tmp, paths["diagnostics"])
        finally:
            if tmp.exists():
                tmp.unlink()
        if self.flags is not None:
            paths["flags"] = out / f"fusion_flags_{mode}.csv"
            fl = np.asarray(self.flags, np.int64)
            bits = (fl[:, None] >> np.arange(len(FLAG_NAMES))[None, :]) & 1
            extra = dict(extra_flag_columns or {})
            cols = [self.time_s, fl, bits] + [np.asarray(v, np.int64) for v in extra.values()]
            write_numeric_csv(paths["flags"], ("time_s", "flags") + FLAG_NAMES + tuple(extra),
                              np.column_stack(cols), int_columns=tuple(range(1, 2 + len(FLAG_NAMES) + len(extra))))
        return paths


def params_dict(p: FusionParams) -> dict:
    """The parameters as a JSON-ready dict (non-finite floats as strings)."""
    d = asdict(p)
    return {k: (v if not isinstance(v, float) or np.isfinite(v) else str(v)) for k, v in d.items()}

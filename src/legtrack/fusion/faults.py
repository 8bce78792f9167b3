"""Faults of a batch run: the per-row flags, the counts and the messages in words.

:data:`FLAG_NAMES` / :data:`FLAG` name the bits of ``FusionResult.flags``;
:func:`fault_summary` computes the flags and ``fault_counts`` from the screening masks and
the filter-health log, :func:`fault_messages` says what happened (docs/model.md, "Faults
and filter health").
"""
from __future__ import annotations

import numpy as np

from .layout import H_GAP, HEALTH_REASONS

__all__ = ["FLAG_NAMES", "FLAG", "FusionWarning", "fault_summary", "fault_messages", "gaps", "since_last",
           "any_in_interval"]

#: Per output row fault flags (bit i = ``FLAG_NAMES[i]``); docs/model.md, "Faults and filter health".
FLAG_NAMES = ("thigh_rejected", "thigh_acc_rejected", "thigh_mag_rejected",
              "shank_rejected", "shank_acc_rejected", "shank_mag_rejected",
              "thigh_predicted", "shank_predicted", "recording_gap",
              "camera_lost", "camera_frame_rejected", "recovered", "not_started")
FLAG = {name: 1 << i for i, name in enumerate(FLAG_NAMES)}


class FusionWarning(UserWarning):
    """Sensor faults or filter-health recoveries during :func:`legtrack.fusion.run_fusion`."""


def gaps(t, gap_s):
    """Number and total length (s) of inter-sample intervals longer than ``gap_s``."""
    if t.shape[0] < 2:
        return 0, 0.0
    d = np.diff(t)
    g = d > gap_s
    return int(g.sum()), float(d[g].sum())


def since_last(t_events, t_rows):
    """For each row time: time since the latest event at or before it (inf if none)."""
    if t_events.shape[0] == 0:
        return np.full(t_rows.shape[0], np.inf)
    j = np.searchsorted(t_events, t_rows, side="right") - 1
    out = np.full(t_rows.shape[0], np.inf)
    ok = j >= 0
    out[ok] = t_rows[ok] - t_events[j[ok]]
    return out


def any_in_interval(t_events, t_rows) -> np.ndarray:
    """(N,) an event in ``(t_rows[i-1], t_rows[i]]`` (the first row: ``(-inf, t_rows[0]]``)."""
    out = np.zeros(t_rows.shape[0], bool)
    if t_events.shape[0] == 0 or t_rows.shape[0] == 0:
        return out
    j = np.searchsorted(t_rows, t_events, side="left")
    j = j[j < t_rows.shape[0]]
    out[j] = True
    return out


def fault_summary(mode, t_out, rows_idx, valid_th, raw, scr, recs, params, health, cam_diag, cam_counts):
    """Per output row flags (uint32) and the ``fault_counts`` dict."""
    N = t_out.shape[0]
    flags = np.zeros(N, np.uint32)
    t_rows = t_out[rows_idx]
    counts: dict = {"output_rows": int(N), "output_nan_rows": int(N - valid_th.sum())}
    for s, name in enumerate(("thigh", "shank")):
        sc, t_raw = scr[s], raw[s].time_s
        for k in ("nonfinite", "gyr_saturated", "acc_saturated", "acc_nonfinite", "mag_absent", "mag_rejected"):
            counts[f"{name}_{k}"] = int(sc[k].sum())
        counts[f"{name}_samples"] = int(t_raw.shape[0])
        counts[f"{name}_time_rejected"] = int((~sc["time_ok"]).sum())
        counts[f"{name}_gaps"], counts[f"{name}_gap_s"] = gaps(recs[s].time_s, params.imu_gap_s)
        rej = sc["time_ok"] & ~sc["keep"]
        acc_rej = sc["keep"] & ~sc["acc_ok"]
        mag_rej = sc["mag_rejected"]
        for suffix, mask in (("rejected", rej), ("acc_rejected", acc_rej), ("mag_rejected", mag_rej)):
            if s == 0:
                hit = mask[rows_idx]
            else:
                hit = any_in_interval(t_raw[mask & sc["time_ok"]], t_rows)
            flags[rows_idx[hit]] |= FLAG[f"{name}_{suffix}"]
        pred = since_last(recs[s].time_s, t_rows) > params.imu_gap_s
        flags[rows_idx[pred]] |= FLAG[f"{name}_predicted"]
    if t_rows.shape[0] > 1:
        gap = np.zeros(t_rows.shape[0], bool)
        gap[1:] = np.diff(t_rows) > params.imu_gap_s
        flags[rows_idx[gap]] |= FLAG["recording_gap"]
        counts["recording_gaps"] = int(gap.sum())
    else:
        counts["recording_gaps"] = 0
    if mode == "fusion" and cam_diag is not None:
        tc, ok, kind = cam_diag["time_s"], cam_diag["gate_open"], cam_diag["kind"]
        lost = since_last(np.sort(np.concatenate([t_rows[:1], tc[ok]])), t_rows) > params.camera_lost_s
        flags[rows_idx[lost]] |= FLAG["camera_lost"]
        flags[rows_idx[any_in_interval(tc[(kind > 0) & ~ok], t_rows)]] |= FLAG["camera_frame_rejected"]
        counts.update(cam_counts)
        counts["camera_frames"] = int(tc.shape[0])
        counts["camera_empty"] = int((kind == 0).sum())
        counts["camera_gated"] = int(((kind > 0) & ~ok).sum())
        edges = np.diff(lost.astype(np.int8))
        counts["camera_lost_intervals"] = int((edges == 1).sum() + (1 if lost.shape[0] and lost[0] else 0))
        if t_rows.shape[0] > 1:
            dt = np.diff(t_rows)
            counts["camera_lost_s"] = float(np.sum(dt[lost[1:]]))
        else:
            counts["camera_lost_s"] = 0.0
    if health:
        ht = np.array([h[0] for h in health], float)
        flags[rows_idx[any_in_interval(ht, t_rows)]] |= FLAG["recovered"]
    counts["health_recoveries"] = int(sum(1 for h in health if h[1] >= 0 and h[2] != H_GAP))
    counts["health_cross_repairs"] = int(sum(1 for h in health if h[1] < 0))
    for bit, name in HEALTH_REASONS.items():
        counts[f"health_{name}"] = int(sum(1 for h in health if h[2] & bit))
    not_started = np.ones(N, bool)
    not_started[rows_idx] = False
    flags[not_started & scr[0]["time_ok"]] |= FLAG["not_started"]
    return flags, counts


def fault_messages(mode, c) -> list:
    """The fault counts in words (only what happened)."""
    msgs = []
    for seg in ("thigh", "shank"):
        parts = []
        for key, text in (("nonfinite", "non-finite"), ("gyr_saturated", "gyro saturated"),
                          ("time_rejected", "unusable time")):
            if c.get(f"{seg}_{key}", 0):
                parts.append(f"{c[f'{seg}_{key}']} {text}")
        if parts:
            msgs.append(f"fusion ({mode}): {seg} IMU: samples rejected ({', '.join(parts)}); predicted through")
        parts = []
        for key, text in (("acc_saturated", "saturated"), ("acc_nonfinite", "non-finite")):
            if c.get(f"{seg}_{key}", 0):
                parts.append(f"{c[f'{seg}_{key}']} {text}")
        if parts:
            msgs.append(f"fusion ({mode}): {seg} IMU: accelerometer samples rejected ({', '.join(parts)}); "
                        f"gyro-only updates there")
        if c.get(f"{seg}_mag_rejected", 0):
            msgs.append(f"fusion ({mode}): {seg} IMU: {c[f'{seg}_mag_rejected']} magnetometer samples rejected "
                        f"(norm or dip off the world field: a local disturbance)")
        if c.get(f"{seg}_gaps", 0):
            msgs.append(f"fusion ({mode}): {seg} IMU: {c[f'{seg}_gaps']} gap(s) in the samples, "
                        f"{c[f'{seg}_gap_s']:.2f} s in total, bridged by prediction")
    if c.get("health_gap_reset", 0):
        msgs.append(f"fusion ({mode}): {c['health_gap_reset']} segment re-initialisation(s) after IMU gaps "
                    f"longer than the reset threshold")
    if c.get("camera_lost_intervals", 0):
        msgs.append(f"fusion ({mode}): camera lost {c['camera_lost_intervals']} time(s), "
                    f"{c['camera_lost_s']:.2f} s in total (no accepted frame)")
    if c.get("camera_out_of_order", 0) or c.get("camera_duplicated", 0):
        msgs.append(f"fusion ({mode}): camera frames rejected: {c.get('camera_out_of_order', 0)} out of order, "
                    f"{c.get('camera_duplicated', 0)} repeated")
    if c.get("health_recoveries", 0) or c.get("health_cross_repairs", 0):
        why = ", ".join(f"{k[7:]} {v}" for k, v in c.items()
                        if k.startswith("health_") and k not in ("health_recoveries", "health_cross_repairs",
                                                                 "health_gap_reset") and v)
        msgs.append(f"fusion ({mode}): filter health: {c['health_recoveries']} segment re-initialisation(s), "
                    f"{c['health_cross_repairs']} covariance repair(s) ({why})")
    return msgs

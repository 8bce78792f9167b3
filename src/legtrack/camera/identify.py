"""Assigning blobs to the hip, knee and ankle markers.

Each frame, every assignment hypothesis (each marker gets one candidate blob or none,
no blob used twice) gets a cost, a sum of normalised squared terms:

- continuity: distance from the constant-velocity prediction of that marker, in units of
  a gate that grows while the marker is missing (at least ``stale_min_cost`` then: a
  stale prediction must not outbid a fresh one for the same blob);
- size: log-ratio of the blob's area to the marker's expected area (from its tracked
  depth, or, before any depth is known, from the other blobs of the hypothesis);
- geometry: the pixel distance between neighbouring markers must not exceed the
  segment's length at the blobs' depth (``f * D / Z``) and not be much shorter (the leg
  stays near the image plane), and the hip is above the knee (the ankle above the knee is
  penalised only mildly: running flexes the knee past 90 degrees);
- a missing marker costs ``missing_cost``.

The cheapest hypothesis wins. A missing marker carries one reason: ``out_of_view`` (its
prediction left the image), ``rejected_shape`` (a blob sat where it was expected but had
the wrong size or shape), ``ambiguous`` (another hypothesis almost as cheap assigns it a
different blob) or ``not_found``. Split pieces (a marker cut by a thin occluder) are merged
into one candidate when together they fit the expected marker. Blobs that fit no marker
(a green object in the background, a reflection) are left unassigned.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numba import njit

from .._jit import inner
from .detect import Blobs, _median_sorted, _sort_in_place

MARKERS = ("hip", "knee", "ankle")
FOUND, NOT_FOUND, AMBIGUOUS = "ok", "not_found", "ambiguous"
REJECTED_SHAPE, OUT_OF_VIEW = "rejected_shape", "out_of_view"
#: Set by the tracker (:class:`legtrack.camera.track.CameraTracker`), not here: the marker's
#: blob touches the image border (cut by it: centroid and area both wrong).
AT_BORDER = "at_border"
REASONS = (FOUND, NOT_FOUND, AMBIGUOUS, REJECTED_SHAPE, OUT_OF_VIEW, AT_BORDER)


@dataclass(frozen=True)
class IdentifyParams:
    """Parameters of the blob-to-marker assignment.

    Attributes
    ----------
    gate_px : float
        Continuity scale: 1 sigma of the prediction error of a marker seen in the previous
        frame, pixels. Default 8.
    gate_growth_px : float
        Added to the continuity scale per missing frame, pixels. Default 6.
    gate_speed_frac : float
        Added to the continuity scale per pixel of predicted motion per frame (a fast
        marker swings and reverses: its constant-velocity prediction is worse). Default 0.4.
    gate_accel_frac : float
        Added per pixel/frame of the last frame-to-frame velocity change. Default 1.
    continuity_cap_missing : float
        Largest continuity cost of a marker that was missing in the previous frame (its
        prediction is stale: the leg geometry then decides). Default 6.
    stale_min_cost : float
        Least continuity cost of a marker missing in the previous frame: its grown gate
        would otherwise make any blob near its stale prediction nearly free, and a
        neighbour's marker seen in the previous frame (running: the ankle swinging past
        where the hidden knee was) is then taken for it. Default 2.
    stale_gate_sigmas : float
        A marker missing in the previous frame (but for at most ``max_missing_frames``)
        takes no blob farther than this many gate sigmas from its stale prediction: the cap
        ``continuity_cap_missing`` lets the leg geometry decide near the prediction, not
        anywhere in the image (running: a hidden hip took the knee swinging up beside it,
        100 px away). Default 5.
    max_missing_frames : int
        After this many missing frames a marker is re-acquired without continuity. Default 10.
    area_log_sigma : float
        1 sigma of ``log(area / other markers' areas)`` before any depth is known. Default 0.25.
    area_log_sigma_coasted : float
        ... when the marker's own depth has coasted through a gap: its expected area then
        comes from the leg's other markers (within ~10 cm of depth of each other). Default 0.15.
    area_log_sigma_tracked : float
        1 sigma of ``log(area / expected area)`` when the marker's depth is tracked (a partly
        occluded marker is smaller and its centroid is off: it is rejected). Default 0.1.
    max_elongation : float
        Largest principal-axis ratio of a blob of a sharp marker; motion blur adds
        ``speed / side``. Default 2.5.
    length_tol : float
        A segment may look this much longer (relative) than its length at the depth. Default 0.15.
    min_length_frac : float
        ... and this much shorter (out-of-plane tilt). Default 0.55.
    length_sigma : float
        Soft preference for a segment's pixel length at its in-plane value (1 sigma of the
        ratio). Default 0.1.
    missing_cost : float
        Cost of declaring a marker missing. Default 12.
    explained_missing_cost : float
        Cost of declaring a marker missing when an unusable blob (wrong size or shape, e.g.
        a partly occluded marker) lies where the other markers say it should be. Default 5.
    min_hip_ankle_frac : float
        Shortest hip-ankle pixel distance relative to the sum of both segments' lengths
        (a knee flexed by 120 degrees gives 0.5). Default 0.45.
    acquire_cost : float
        Cost of a marker assigned without a prediction (favours continuity). Default 1.
    ambiguity_margin : float
        A marker is ambiguous when a hypothesis within this cost of the best assigns it a
        different blob more than ``ambiguity_px`` away. Default 1.5.
    ambiguity_px : float
        Default 3.
    max_options : int
        Most candidates considered per marker (cheapest first), bounding the hypotheses
        to ``(max_options + 1)^3`` in a cluttered frame. Default 6.
    """

    gate_px: float = 8.0
    gate_growth_px: float = 6.0
    gate_speed_frac: float = 0.4
    gate_accel_frac: float = 1.0
    continuity_cap_missing: float = 6.0
    stale_min_cost: float = 2.0
    stale_gate_sigmas: float = 5.0
    max_missing_frames: int = 10
    area_log_sigma: float = 0.25
    area_log_sigma_tracked: float = 0.1
    area_log_sigma_coasted: float = 0.15
    max_elongation: float = 2.5
    length_tol: float = 0.15
    min_length_frac: float = 0.55
    length_sigma: float = 0.1
    missing_cost: float = 12.0
    explained_missing_cost: float = 5.0
    min_hip_ankle_frac: float = 0.45
    acquire_cost: float = 1.0
    ambiguity_margin: float = 1.5
    ambiguity_px: float = 3.0
    max_options: int = 6


@dataclass
class MarkerPrediction:
    """What the tracker expects of one marker in the next frame.

    Attributes
    ----------
    uv_px : ndarray (2,) or None
        Predicted centroid; None when the marker is lost.
    n_missing : int
        Frames since it was last seen.
    area_px : float or None
        Expected blob area (px^2), from the tracked depth; None when unknown.
    speed_px : float
        Predicted motion per frame (px), for the motion-blur allowance on shape.
    accel_px : float
        Last change of the motion per frame (px/frame), widens the gate.
    area_log_sigma : float or None
        1 sigma of ``log(area / area_px)``; None: ``IdentifyParams.area_log_sigma_tracked``.
    """

    uv_px: np.ndarray | None = None
    n_missing: int = 0
    area_px: float | None = None
    speed_px: float = 0.0
    area_log_sigma: float | None = None
    accel_px: float = 0.0


@dataclass(frozen=True)
class Assignment:
    """Result of identification for one frame.

    Attributes
    ----------
    blob : tuple of 3 int
        Candidate index per marker (hip, knee, ankle) or -1.
    reason : tuple of 3 str
        ``"ok"`` or why the marker is missing (see module docstring).
    candidates : Blobs
        The candidate blobs (detections plus merged split pieces), indices refer to these.
    cost : float
        Cost of the chosen hypothesis.
    local : bool
        The same answer would come from any superset of these candidates lying outside
        every marker's gate (see :meth:`MarkerIdentifier.assign`): what a search window
        needs to stand for the whole frame.
    """

    blob: tuple
    reason: tuple
    candidates: Blobs
    cost: float
    local: bool = False


def _merge(blobs: Blobs, idx) -> tuple:
    a = blobs.area_px[idx]
    w = a / a.sum()
    u = float(np.sum(w * blobs.u_px[idx]))
    v = float(np.sum(w * blobs.v_px[idx]))
    cov = np.zeros((2, 2))
    for i, wi in zip(idx, w):
        du = np.array([blobs.u_px[i] - u, blobs.v_px[i] - v])
        cov += wi * (blobs.cov_px2[i] + np.outer(du, du))
    bb = blobs.bbox[idx]
    box = np.array([bb[:, 0].min(), bb[:, 1].min(), bb[:, 2].max(), bb[:, 3].max()])
    return (u, v, float(a.sum()), float(blobs.n_thresholded_px[idx].sum()),
            float(np.sum(w * blobs.contrast_dn[idx])), float(np.sum(w * blobs.background_dn[idx])),
            float(np.max(blobs.noise_dn[idx])), cov, box)


def _with_merged(blobs: Blobs, preds) -> Blobs:
    """Add merged candidates for pieces of one marker lying near its prediction."""
    extra = []
    use = [pr for pr in preds if pr.uv_px is not None and pr.area_px is not None]
    if len(blobs) < 2 or not use:
        return blobs
    # pieces are smaller than 0.8 of the expected area: no prediction with two such blobs, no
    # merge (the usual frame; a plain loop, without the arrays below)
    areas = blobs.area_px.tolist()
    if all(sum(a < 0.8 * float(pr.area_px) for a in areas) < 2 for pr in use):
        return blobs
    # every prediction at once (the same comparisons as one by one)
    pu = np.array([float(pr.uv_px[0]) for pr in use])[:, None]
    pv = np.array([float(pr.uv_px[1]) for pr in use])[:, None]
    pa = np.array([float(pr.area_px) for pr in use])[:, None]
    reach = np.array([float(np.sqrt(pr.area_px)) * 1.5 + pr.speed_px for pr in use])[:, None]
    near_all = (np.hypot(blobs.u_px - pu, blobs.v_px - pv) < reach) & (blobs.area_px < 0.8 * pa)
    for k in np.flatnonzero(near_all.sum(axis=1) >= 2):
        pr = use[k]
        side = np.sqrt(pr.area_px)
        near = np.flatnonzero(near_all[k])
        m = _merge(blobs, near)
        span = max(m[8][2] - m[8][0], m[8][3] - m[8][1])
        if 0.5 * pr.area_px <= m[2] <= 1.5 * pr.area_px and span <= 2.5 * side + pr.speed_px + 12:
            extra.append(m)
    if not extra:
        return blobs
    cols = list(zip(*extra))
    return Blobs(np.r_[blobs.u_px, cols[0]], np.r_[blobs.v_px, cols[1]], np.r_[blobs.area_px, cols[2]],
                 np.r_[blobs.n_thresholded_px, cols[3]], np.r_[blobs.contrast_dn, cols[4]],
                 np.r_[blobs.background_dn, cols[5]], np.r_[blobs.noise_dn, cols[6]],
                 np.concatenate([blobs.cov_px2, np.array(cols[7])]), np.concatenate([blobs.bbox, np.array(cols[8])]),
                 blobs.threshold_dn)


class MarkerIdentifier:
    """Assigns candidate blobs to (hip, knee, ankle).

    Parameters
    ----------
    params : IdentifyParams
    f_px : float
        Focal length (geometric mean of fx, fy), pixels.
    marker_area_m2 : float
        Real marker area (side^2), m^2.
    pair_distance_m : (float, float)
        3D distance between the hip and knee markers, and between the knee and ankle markers.
    image_wh : (int, int)
        Image width and height, pixels.
    use_numba : bool
        Search the hypotheses with the compiled kernel (default) or the readable Python
        reference (the same answers; the tests compare them).
    """

    def __init__(self, params: IdentifyParams, f_px: float, marker_area_m2: float, pair_distance_m, image_wh,
                 use_numba: bool = True):
        self.p = params
        self.f_px = float(f_px)
        self.marker_area_m2 = float(marker_area_m2)
        self.pair_distance_m = tuple(float(x) for x in pair_distance_m)
        self.image_wh = tuple(int(x) for x in image_wh)
        self.use_numba = use_numba
        p = params
        self._kernel_params = np.array([
            p.missing_cost, p.explained_missing_cost, p.min_length_frac, p.length_tol, p.area_log_sigma,
            p.length_sigma, p.min_hip_ankle_frac, p.gate_px, p.gate_speed_frac, p.gate_accel_frac, p.gate_growth_px,
            p.stale_gate_sigmas, p.stale_min_cost, p.continuity_cap_missing, p.acquire_cost, p.max_elongation,
            p.ambiguity_margin, p.ambiguity_px], float)
        self._D = np.array(self.pair_distance_m, float)

    def assign(self, blobs: Blobs, preds) -> Assignment:
        """Choose the cheapest hypothesis for this frame's blobs given the three predictions."""
        if self.use_numba:
            return self._assign_compiled(blobs, preds)
        return self.assign_reference(blobs, preds)

    def _assign_compiled(self, blobs: Blobs, preds) -> Assignment:
        p = self.p
        cand = _with_merged(blobs, preds)
        has_uv = np.zeros(3, np.bool_)
        pu, pv, parea, speed, accel = np.zeros(3), np.zeros(3), np.full(3, np.nan), np.zeros(3), np.zeros(3)
        psig = np.full(3, p.area_log_sigma_tracked)
        n_missing = np.zeros(3, np.int64)
        for m, pr in enumerate(preds):
            if pr.uv_px is not None:
                has_uv[m] = True
                pu[m], pv[m] = pr.uv_px[0], pr.uv_px[1]
            if pr.area_px is not None:
                parea[m] = pr.area_px
            if pr.area_log_sigma is not None:
                psig[m] = pr.area_log_sigma
            speed[m], accel[m], n_missing[m] = pr.speed_px, pr.accel_px, pr.n_missing
        W, H = self.image_wh
        chosen, codes, cost, local = _assign_kernel(
            np.ascontiguousarray(cand.u_px, float), np.ascontiguousarray(cand.v_px, float),
            np.ascontiguousarray(cand.area_px, float), np.ascontiguousarray(cand.elongation, float), has_uv, pu, pv,
            n_missing, parea, speed, accel, psig, self.f_px, self.marker_area_m2, self._D, float(W), float(H),
            self._kernel_params, int(p.max_missing_frames), int(p.max_options))
        return Assignment(tuple(int(b) for b in chosen), tuple(_REASON_OF_CODE[c] for c in codes), cand, float(cost),
                          bool(local))

    def assign_reference(self, blobs: Blobs, preds) -> Assignment:
        """:meth:`assign` in plain Python (readable; the compiled kernel gives the same answers)."""
        p = self.p
        cand = _with_merged(blobs, preds)
        n = len(cand)
        elong = cand.elongation
        # depth of each candidate from its area (facing the camera); for geometry checks
        z_area = self.f_px * np.sqrt(self.marker_area_m2 / np.maximum(cand.area_px, 1e-6))
        options = []
        unary = []
        near_rejected = [False] * 3
        for m, pr in enumerate(preds):
            opts = [-1]
            costs = [p.missing_cost]
            tracked = pr.uv_px is not None and pr.n_missing <= p.max_missing_frames
            sig = (p.gate_px + p.gate_speed_frac * pr.speed_px + p.gate_accel_frac * pr.accel_px
                   + p.gate_growth_px * pr.n_missing)
            for i in range(n):
                side = np.sqrt(max(cand.area_px[i], 1.0))
                allow = p.max_elongation + pr.speed_px / side
                c = 0.0
                if tracked:
                    d = np.hypot(cand.u_px[i] - pr.uv_px[0], cand.v_px[i] - pr.uv_px[1])
                    c += (d / sig) ** 2
                    if pr.n_missing >= 1 and d > p.stale_gate_sigmas * sig:
                        continue
                    if pr.n_missing >= 1:
                        c = min(max(c, p.stale_min_cost), p.continuity_cap_missing)
                    if c > p.missing_cost:
                        continue
                else:
                    c += p.acquire_cost
                shape_bad = elong[i] > allow
                area_c = 0.0
                if pr.area_px is not None:
                    sa = p.area_log_sigma_tracked if pr.area_log_sigma is None else pr.area_log_sigma
                    area_c = (np.log(cand.area_px[i] / pr.area_px) / sa) ** 2
                if shape_bad or area_c > p.missing_cost:
                    if tracked:
                        near_rejected[m] = True
                    continue
                opts.append(i)
                costs.append(c + area_c)
            if len(opts) > p.max_options + 1:
                keep = [0] + [k + 1 for k in np.argsort(costs[1:], kind="stable")[:p.max_options]]
                opts = [opts[k] for k in keep]
                costs = [costs[k] for k in keep]
            options.append(opts)
            unary.append(costs)
        usable = set(i for o in options for i in o if i >= 0)
        # blobs that fit no marker but could be a partly hidden or smeared one (not larger)
        known = [pr.area_px for pr in preds if pr.area_px is not None]
        ref = np.median(known) if known else (np.median(cand.area_px) if n else 0.0)
        self._unusable = [i for i in range(n) if i not in usable and cand.area_px[i] < 1.3 * ref]
        best = None
        hyps = []
        for combo in itertools.product(*[range(len(o)) for o in options]):
            b = tuple(options[m][k] for m, k in enumerate(combo))
            used = [x for x in b if x >= 0]
            if len(used) != len(set(used)):
                continue
            c = sum(unary[m][k] for m, k in enumerate(combo))
            pc, slack = self._pair_cost(cand, z_area, b, preds)
            c += pc
            hyps.append((c, b, slack))
            if best is None or c < best[0]:
                best = (c, b)
        cost, chosen = best
        local = self._local(hyps, cost, chosen)
        reasons = []
        chosen = list(chosen)
        for m in range(3):
            if chosen[m] >= 0:
                amb = False
                for c, b, _ in hyps:
                    if c - cost < p.ambiguity_margin and b[m] >= 0 and b[m] != chosen[m]:
                        if np.hypot(cand.u_px[b[m]] - cand.u_px[chosen[m]],
                                    cand.v_px[b[m]] - cand.v_px[chosen[m]]) > p.ambiguity_px:
                            amb = True
                            break
                if amb:
                    chosen[m] = -1
                    reasons.append(AMBIGUOUS)
                else:
                    reasons.append(FOUND)
                continue
            pr = preds[m]
            W, H = self.image_wh
            if pr.uv_px is not None and pr.n_missing <= p.max_missing_frames and not (
                    0 <= pr.uv_px[0] < W and 0 <= pr.uv_px[1] < H):
                reasons.append(OUT_OF_VIEW)
            elif near_rejected[m]:
                reasons.append(REJECTED_SHAPE)
            else:
                reasons.append(NOT_FOUND)
        return Assignment(tuple(chosen), tuple(reasons), cand, float(cost), local)

    def _local(self, hyps, cost: float, chosen) -> bool:
        """Whether blobs outside the markers' gates could change the answer.

        Such blobs cannot be any marker's option (the options lie within the gates), but an
        unusable one can refund a missing marker (:meth:`_explained`): ``slack = (lo, hi)``
        bounds how much a hypothesis' cost can move with more blobs. The answer stands when
        the chosen hypothesis cannot move and no movable one can come within
        ``ambiguity_margin`` of it (so neither the choice nor an ambiguity changes).
        """
        m = self.p.ambiguity_margin
        for c, b, (lo, hi) in hyps:
            if b == chosen:
                if lo != 0.0 or hi != 0.0:
                    return False
            elif (lo != 0.0 or hi != 0.0) and c - lo < cost + m:
                return False
        return True

    def _pair_cost(self, cand: Blobs, z_area, b, preds):
        """Geometry cost of hypothesis ``b`` and its slack ``(lo, hi)``: how much less (more) it
        could cost with more candidates outside the gates (refunds, :meth:`_explained`)."""
        p = self.p
        c = 0.0
        areas = [cand.area_px[i] for i in b if i >= 0]
        if len(areas) >= 2 and all(pr.area_px is None for pr in preds):
            la = np.log(areas)
            c += float(np.sum(((la - np.median(la)) / p.area_log_sigma) ** 2))
        for (i, j), D in zip(((b[0], b[1]), (b[1], b[2])), self.pair_distance_m):
            if i < 0 or j < 0:
                continue
            z = 0.5 * (z_area[i] + z_area[j])
            L = self.f_px * D / z
            d = np.hypot(cand.u_px[i] - cand.u_px[j], cand.v_px[i] - cand.v_px[j])
            rho = d / L
            c += ((rho - 1) / p.length_sigma) ** 2  # the leg stays near a plane parallel to the image
            if rho > 1 + p.length_tol:
                c += ((rho - 1 - p.length_tol) / 0.05) ** 2
            elif rho < p.min_length_frac:
                c += ((p.min_length_frac - rho) / 0.1) ** 2
        if b[0] >= 0 and b[2] >= 0 and b[1] < 0:
            z = 0.5 * (z_area[b[0]] + z_area[b[2]])
            L = self.f_px * sum(self.pair_distance_m) / z
            rho = np.hypot(cand.u_px[b[0]] - cand.u_px[b[2]], cand.v_px[b[0]] - cand.v_px[b[2]]) / L
            if rho > 1 + p.length_tol:
                c += ((rho - 1 - p.length_tol) / 0.05) ** 2
            elif rho < p.min_hip_ankle_frac:
                c += ((p.min_hip_ankle_frac - rho) / 0.05) ** 2
            dv = cand.v_px[b[0]] - cand.v_px[b[2]]  # hip above ankle: dv < 0
            if dv > -0.2 * L:
                c += ((dv + 0.2 * L) / (0.1 * L)) ** 2
        refund, slack = self._explained(cand, z_area, b)
        c -= refund
        if b[0] >= 0 and b[1] >= 0:
            L = self.f_px * self.pair_distance_m[0] / z_area[b[0]]
            dv = cand.v_px[b[0]] - cand.v_px[b[1]]  # hip above knee: dv < 0
            if dv > -0.2 * L:
                c += ((dv + 0.2 * L) / (0.1 * L)) ** 2
        if b[1] >= 0 and b[2] >= 0:
            L = self.f_px * self.pair_distance_m[1] / z_area[b[1]]
            dv = cand.v_px[b[1]] - cand.v_px[b[2]]  # knee above ankle: dv < 0 (mild)
            if dv > 0.3 * L:
                c += ((dv - 0.3 * L) / (0.3 * L)) ** 2
        return c, slack

    def _explained(self, cand: Blobs, z_area, b):
        """Cost refund for missing markers with an unusable blob (one that fits no marker's size or
        shape) where their neighbours in the chain place them, and its slack ``(lo, hi)``.

        A missing marker with a present neighbour and no refund could get one from a blob
        not among the candidates (``lo``: refund that could be added). With two such markers
        (hip and ankle around a knee) the greedy pairing depends on the blobs' order, so
        a refund granted could also be lost (``hi``)."""
        p = self.p
        refund = 0.0
        free = self._unusable
        taken = set()
        gain = p.missing_cost - p.explained_missing_cost
        n_open, n_granted = 0, 0
        for m in range(3):
            if b[m] >= 0:
                continue
            # neighbours in the chain: (blob, 3D distance, is the missing marker the upper one)
            nb = []
            if m > 0:
                nb.append((b[m - 1], self.pair_distance_m[m - 1], False))
            if m < 2:
                nb.append((b[m + 1], self.pair_distance_m[m], True))
            nb = [e for e in nb if e[0] >= 0]
            if not nb:
                continue
            n_open += 1
            for i in free:
                if i in taken or not nb:
                    continue
                fits = True
                for j, D, upper in nb:  # the blob must fit every present neighbour
                    L = self.f_px * D / z_area[j]
                    d = np.hypot(cand.u_px[i] - cand.u_px[j], cand.v_px[i] - cand.v_px[j])
                    dv = cand.v_px[i] - cand.v_px[j]  # the missing marker below its neighbour: dv > 0
                    if m == 0 or (m == 1 and not upper):
                        side_ok = dv < -0.2 * L if upper else dv > 0.2 * L
                    else:
                        side_ok = dv < 0.3 * L if upper else dv > -0.3 * L
                    fits &= bool(side_ok and p.min_length_frac * L < d < (1 + p.length_tol) * L)
                if fits:
                    refund += gain
                    taken.add(i)
                    n_granted += 1
                    break
        lo = gain * (n_open - n_granted)
        hi = gain * n_granted if n_open >= 2 else 0.0
        return refund, (float(lo), float(hi))


# ----------------------------------------------------------------------------------------
# The hypothesis search compiled (MarkerIdentifier.assign with use_numba=False is the
# readable reference; the tests compare the two frame by frame).
# ----------------------------------------------------------------------------------------

_REASON_OF_CODE = (FOUND, NOT_FOUND, AMBIGUOUS, REJECTED_SHAPE, OUT_OF_VIEW)


@inner()
def _median_small(a, n):
    """``np.median`` of ``a[:n]`` (n >= 1)."""
    b = np.empty(n)
    for i in range(n):
        b[i] = a[i]
    _sort_in_place(b, n)
    return _median_sorted(b, n)


@inner()
def _explained_kernel(u, v, z_area, b, free, nfree, f_px, D, pr):
    """:meth:`MarkerIdentifier._explained`: (refund, lo, hi)."""
    missing_cost, explained_cost, min_len, len_tol = pr[0], pr[1], pr[2], pr[3]
    gain = missing_cost - explained_cost
    refund = 0.0
    taken = np.zeros(nfree, np.bool_)
    n_open = 0
    n_granted = 0
    for m in range(3):
        if b[m] >= 0:
            continue
        nb_j = np.empty(2, np.int64)
        nb_d = np.empty(2)
        nb_up = np.empty(2, np.bool_)
        k = 0
        if m > 0 and b[m - 1] >= 0:
            nb_j[k], nb_d[k], nb_up[k] = b[m - 1], D[m - 1], False
            k += 1
        if m < 2 and b[m + 1] >= 0:
            nb_j[k], nb_d[k], nb_up[k] = b[m + 1], D[m], True
            k += 1
        if k == 0:
            continue
        n_open += 1
        for q in range(nfree):
            if taken[q]:
                continue
            i = free[q]
            fits = True
            for e in range(k):
                j, upper = nb_j[e], nb_up[e]
                L = f_px * nb_d[e] / z_area[j]
                d = np.hypot(u[i] - u[j], v[i] - v[j])
                dv = v[i] - v[j]
                if m == 0 or (m == 1 and not upper):
                    side_ok = dv < -0.2 * L if upper else dv > 0.2 * L
                else:
                    side_ok = dv < 0.3 * L if upper else dv > -0.3 * L
                fits = fits and side_ok and min_len * L < d < (1 + len_tol) * L
            if fits:
                refund += gain
                taken[q] = True
                n_granted += 1
                break
    lo = gain * (n_open - n_granted)
    hi = gain * n_granted if n_open >= 2 else 0.0
    return refund, lo, hi


@inner()
def _pair_cost_kernel(u, v, area, z_area, b, all_area_unknown, free, nfree, f_px, D, pr):
    """:meth:`MarkerIdentifier._pair_cost`: (cost, lo, hi)."""
    area_log_sigma, length_sigma, len_tol, min_len, min_hip_ankle = pr[4], pr[5], pr[3], pr[2], pr[6]
    c = 0.0
    if all_area_unknown:
        la = np.empty(3)
        na = np.int64(0)   # (a literal 0 would compile a second _median_small)
        for m in range(3):
            if b[m] >= 0:
                la[na] = np.log(area[b[m]])
                na += 1
        if na >= 2:
            med = _median_small(la, na)
            s = 0.0
            for q in range(na):
                s += ((la[q] - med) / area_log_sigma) ** 2
            c += s
    for k in range(2):
        i, j = b[k], b[k + 1]
        if i < 0 or j < 0:
            continue
        z = 0.5 * (z_area[i] + z_area[j])
        L = f_px * D[k] / z
        d = np.hypot(u[i] - u[j], v[i] - v[j])
        rho = d / L
        c += ((rho - 1) / length_sigma) ** 2
        if rho > 1 + len_tol:
            c += ((rho - 1 - len_tol) / 0.05) ** 2
        elif rho < min_len:
            c += ((min_len - rho) / 0.1) ** 2
    if b[0] >= 0 and b[2] >= 0 and b[1] < 0:
        z = 0.5 * (z_area[b[0]] + z_area[b[2]])
        L = f_px * (D[0] + D[1]) / z
        rho = np.hypot(u[b[0]] - u[b[2]], v[b[0]] - v[b[2]]) / L
        if rho > 1 + len_tol:
            c += ((rho - 1 - len_tol) / 0.05) ** 2
        elif rho < min_hip_ankle:
            c += ((min_hip_ankle - rho) / 0.05) ** 2
        dv = v[b[0]] - v[b[2]]
        if dv > -0.2 * L:
            c += ((dv + 0.2 * L) / (0.1 * L)) ** 2
    refund, lo, hi = _explained_kernel(u, v, z_area, b, free, nfree, f_px, D, pr)
    c -= refund
    if b[0] >= 0 and b[1] >= 0:
        L = f_px * D[0] / z_area[b[0]]
        dv = v[b[0]] - v[b[1]]
        if dv > -0.2 * L:
            c += ((dv + 0.2 * L) / (0.1 * L)) ** 2
    if b[1] >= 0 and b[2] >= 0:
        L = f_px * D[1] / z_area[b[1]]
        dv = v[b[1]] - v[b[2]]
        if dv > 0.3 * L:
            c += ((dv - 0.3 * L) / (0.3 * L)) ** 2
    return c, lo, hi


@njit(cache=True)
def _assign_kernel(u, v, area, elong, has_uv, pu, pv, n_missing, parea, speed, accel, psig, f_px, marker_area_m2,
                   D, W, H, pr, max_missing, max_options):
    """:meth:`MarkerIdentifier.assign` on arrays. ``parea`` NaN: no expected area. ``pr``: the
    float parameters (see :meth:`MarkerIdentifier._kernel_params`). Returns (chosen (3,),
    reason codes (3,) indexing :data:`_REASON_OF_CODE`, cost, local)."""
    missing_cost = pr[0]
    gate_px, gsf, gaf, growth = pr[7], pr[8], pr[9], pr[10]
    stale_sig, stale_min, cap = pr[11], pr[12], pr[13]
    acquire, max_elong, margin, amb_px = pr[14], pr[15], pr[16], pr[17]
    n = u.shape[0]
    z_area = np.empty(n)
    for i in range(n):
        a = area[i]
        z_area[i] = f_px * np.sqrt(marker_area_m2 / (a if not a < 1e-6 else 1e-6))   # (np.maximum: NaN stays)
    opts = np.full((3, n + 1), -1, np.int64)
    costs = np.zeros((3, n + 1))
    nopt = np.zeros(3, np.int64)
    near_rejected = np.zeros(3, np.bool_)
    for m in range(3):
        costs[m, 0] = missing_cost
        k = 1
        tracked = has_uv[m] and n_missing[m] <= max_missing
        sig = gate_px + gsf * speed[m] + gaf * accel[m] + growth * n_missing[m]
        for i in range(n):
            side = np.sqrt(max(area[i], 1.0))
            allow = max_elong + speed[m] / side
            c = 0.0
            if tracked:
                d = np.hypot(u[i] - pu[m], v[i] - pv[m])
                c += (d / sig) ** 2
                if n_missing[m] >= 1 and d > stale_sig * sig:
                    continue
                if n_missing[m] >= 1:
                    c = min(max(c, stale_min), cap)
                if c > missing_cost:
                    continue
            else:
                c += acquire
            shape_bad = elong[i] > allow
            area_c = 0.0
            if not np.isnan(parea[m]):
                area_c = (np.log(area[i] / parea[m]) / psig[m]) ** 2
            if shape_bad or area_c > missing_cost:
                if tracked:
                    near_rejected[m] = True
                continue
            opts[m, k] = i
            costs[m, k] = c + area_c
            k += 1
        if k > max_options + 1:
            # options 1..k-1 by cost, a stable insertion sort with NaN last (the order of
            # np.argsort(kind="mergesort"), without compiling numba's sort and its shape checks)
            for a in range(2, k):
                ca = costs[m, a]
                oa = opts[m, a]
                j = a - 1
                while j >= 1 and (ca < costs[m, j] or (ca == ca and costs[m, j] != costs[m, j])):
                    costs[m, j + 1] = costs[m, j]
                    opts[m, j + 1] = opts[m, j]
                    j -= 1
                costs[m, j + 1] = ca
                opts[m, j + 1] = oa
            k = max_options + 1
        nopt[m] = k
    usable = np.zeros(n, np.bool_)
    for m in range(3):
        for k in range(1, nopt[m]):
            usable[opts[m, k]] = True
    known = np.empty(3)
    nk = np.int64(0)
    for m in range(3):
        if not np.isnan(parea[m]):
            known[nk] = parea[m]
            nk += 1
    if nk > 0:
        ref = _median_small(known, nk)
    elif n > 0:
        ref = _median_small(area, n)
    else:
        ref = 0.0
    free = np.empty(n, np.int64)
    nfree = np.int64(0)   # (a literal 0 would compile second copies of the cost kernels)
    for i in range(n):
        if not usable[i] and area[i] < 1.3 * ref:
            free[nfree] = i
            nfree += 1
    nh_max = nopt[0] * nopt[1] * nopt[2]
    hc = np.empty(nh_max)
    hb = np.empty((nh_max, 3), np.int64)
    hlo = np.empty(nh_max)
    hhi = np.empty(nh_max)
    nh = 0
    best_c = np.inf
    best = -1
    b = np.empty(3, np.int64)
    all_unknown = nk == 0
    for k0 in range(nopt[0]):
        for k1 in range(nopt[1]):
            for k2 in range(nopt[2]):
                b[0], b[1], b[2] = opts[0, k0], opts[1, k1], opts[2, k2]
                if (b[0] >= 0 and (b[0] == b[1] or b[0] == b[2])) or (b[1] >= 0 and b[1] == b[2]):
                    continue
                c = 0.0 + costs[0, k0] + costs[1, k1] + costs[2, k2]
                pc, lo, hi = _pair_cost_kernel(u, v, area, z_area, b, all_unknown, free, nfree, f_px, D, pr)
                c += pc
                hc[nh] = c
                hb[nh, 0], hb[nh, 1], hb[nh, 2] = b[0], b[1], b[2]
                hlo[nh], hhi[nh] = lo, hi
                if best < 0 or c < best_c:
                    best_c, best = c, nh
                nh += 1
    chosen = hb[best].copy()
    local = True
    for h in range(nh):
        movable = hlo[h] != 0.0 or hhi[h] != 0.0
        if h == best or (hb[h, 0] == chosen[0] and hb[h, 1] == chosen[1] and hb[h, 2] == chosen[2]):
            if movable:
                local = False
        elif movable and hc[h] - hlo[h] < best_c + margin:
            local = False
    reasons = np.zeros(3, np.int64)
    for m in range(3):
        if chosen[m] >= 0:
            for h in range(nh):
                bm = hb[h, m]
                if hc[h] - best_c < margin and bm >= 0 and bm != chosen[m]:
                    if np.hypot(u[bm] - u[chosen[m]], v[bm] - v[chosen[m]]) > amb_px:
                        chosen[m] = -1
                        reasons[m] = 2
                        break
            continue
        if has_uv[m] and n_missing[m] <= max_missing and not (0 <= pu[m] < W and 0 <= pv[m] < H):
            reasons[m] = 4
        elif near_rejected[m]:
            reasons[m] = 3
        else:
            reasons[m] = 1
    return chosen, reasons, best_c, local

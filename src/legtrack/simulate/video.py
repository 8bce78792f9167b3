"""Per-frame camera truth and the rendered video (streamed to the encoder, chunk by chunk)."""
from __future__ import annotations


import cv2
import numpy as np

from ..errors import UsageError
from ..rotations import quat_rotate
from .render import (COLOR_DISTRACTOR, COLOR_FAR_LEG, COLOR_GLARE, COLOR_MARKER, COLOR_NEAR_LEG, COLOR_SHOE,
                     COLOR_SKIN, COLOR_TRUNK, Camera, capsule_outline, exact_coverages, fill_coverage, foot_points,
                     limb_points, make_background, make_textured_background, marker_corners, polygon_overlap_fraction,
                     segment_points, vignette_map)
from .truth import DROPOUT, MARKER_LOSS, OCCLUSION, OUT_OF_VIEW, VISIBLE

FRAME_CHUNK = 60
NOISE_BANK = 16
#: Under a steady light (no lighting drift), keep the lit background plus each noise frame (per
#: bank frame and sign, at most ``2 * NOISE_BANK`` frames of memory) so that a frame adds one
#: noise frame instead of two; False adds both every frame. The same frames either way.
KEEP_NOISY_BACKGROUND = True
#: The most memory those kept frames may take (bytes; 118 MB at 640 x 480): larger videos add both.
NOISY_BACKGROUND_BUDGET_BYTES = 256 * 2 ** 20
THIGH_R = (0.085, 0.058)
SHANK_R = (0.052, 0.036)


def _camera(cfg) -> Camera:
    return Camera(cfg.K, cfg.distortion, cfg.q_world_camera, cfg.p_world_camera_m, cfg.width_px, cfg.height_px)


def _joint_segments(p) -> tuple:
    """The segment each marker (hip, knee, ankle) rides on."""
    return ("thigh", p.knee_marker_segment, "shank")


def _marker_geometry(model, t, side_m):
    """Marker corners (N, 3, 4, 3), centres (N, 3, 3), joints (N, 3, 3), segment quats, ang."""
    joints, q, _, markers, ang, _, _ = model.positions(t)
    seg = _joint_segments(model.p)
    corners = np.stack([marker_corners(markers[:, j], q[seg[j]], side_m) for j in range(3)], axis=1)
    return corners, markers, joints, q, ang


def _arm_polys(model, t, ang, toward_cam):
    sh, el, tip = model.arm(t, ang)
    return [limb_points(sh, el, 0.05, 0.042, toward_cam), limb_points(el, tip, 0.042, 0.048, toward_cam)]


def render_frames(video_path, model, p, cam_cfg, frame_t, rng_render, rng_drop, progress: bool = False,
                  frame_callback=None) -> dict:
    """Per-frame marker truth; renders ``video_path`` (``p.video_codec``) unless it is ``None``.

    Returns the per-frame truth arrays (see :class:`~legtrack.simulate.Truth`).
    """
    cam = _camera(cam_cfg)
    F = len(frame_t)
    W, H = cam.w, cam.h
    toward_cam = -cam.R_wc[:, 2]        # world direction from the subject to the camera
    drop = np.zeros((F, 3), bool)
    if p.dropouts:
        for j in range(3):
            drop[:, j] = _burst_mask(rng_drop, F, p.dropout_rate_hz / p.fps, p.dropout_mean_frames)
        drop[p.camera_session_time_s(np.asarray(frame_t, float)) < p.static_s] = False   # the standing start stays clean (calibration uses it)
    out = {"frame_time_s": np.asarray(frame_t, float),
           "frame_true_time_s": p.camera_true_time_s(np.asarray(frame_t, float)), "uv_px": np.zeros((F, 3, 2)),
           "visible": np.zeros((F, 3), bool), "not_visible_reason": np.zeros((F, 3), np.int8),
           "visible_fraction": np.ones((F, 3)), "p_camera_markers_m": np.zeros((F, 3, 3)),
           "p_camera_joints_m": np.zeros((F, 3, 3))}

    writer = None
    if video_path is not None:
        writer = cv2.VideoWriter(str(video_path), cv2.VideoWriter_fourcc(*p.video_codec), float(p.fps), (W, H))
        if not writer.isOpened():
            raise UsageError(f"cannot open a video writer for {video_path} (OpenCV {p.video_codec})")
        # the floor seen at the wall, 1.5 m behind the subject
        far = model.p_hip0_world + toward_cam * (-1.5)
        horizon_v = float(cam.project(np.array([far[0], far[1], 0.0]))[0][1])
        if p.background not in ("plain", "textured"):
            raise UsageError(f"background must be 'plain' or 'textured', got {p.background!r}")
        draw = make_textured_background if p.background == "textured" else make_background
        bg = draw(W, H, horizon_v, rng_render)
        if p.distractor:
            fwd = quat_rotate(model.q_world_body, np.array([1.0, 0.0, 0.0]))
            c = model.p_hip0_world + 0.75 * fwd - 1.0 * toward_cam
            c[2] = -0.25
            up = np.array([0.0, 0.0, -1.0])
            pts = np.array([c + 0.1 * fwd + 0.1 * up, c - 0.1 * fwd + 0.1 * up, c - 0.1 * fwd - 0.1 * up,
                            c + 0.1 * fwd - 0.1 * up])
            fill_coverage(bg, cam.project(pts)[0], COLOR_DISTRACTOR)
        # the vignetting over the 3 channels as a whole array: products with the frame run in
        # contiguous inner loops (a broadcast over the channel axis is several times slower)
        vig = np.repeat(vignette_map(W, H, p.vignetting), 3, axis=2)
        ph = rng_render.uniform(0, 2 * np.pi, 2)
        # Pixel noise: every frame adds (+-A_i +- B_j) / sqrt(2) from a bank of NOISE_BANK
        # unit-variance Gaussian frames (i, j and the signs random per frame): 4 * NOISE_BANK^2
        # distinct patterns at the cost of two additions (a fresh draw costs ~25 ms a frame).
        bank = (rng_render.standard_normal((NOISE_BANK, H, W, 3), dtype=np.float32) * np.float32(
            p.pixel_noise_dn / np.sqrt(2.0))) if p.pixel_noise_dn > 0 else None
        # per-frame buffers (each frame's image is computed in them, operation for operation)
        frame = np.empty((H, W, 3), np.float32)
        vig_gain = np.empty_like(vig)
        lit, lit_gain = np.empty_like(frame), None   # the background times vig_gain, for gain lit_gain
        lit_noisy = {}                               # (i, sign > 0) -> lit +- A_i, while the light is steady
        keep_noisy = KEEP_NOISY_BACKGROUND and 2 * NOISE_BANK * frame.nbytes <= NOISY_BACKGROUND_BUDGET_BYTES
    # the light: 1 m above the camera; shading is normalised to the standing pose
    light = toward_cam * p.camera_distance_m + np.array([0.0, 0.0, -1.0])
    light /= np.linalg.norm(light)
    _, q0 = model.positions(np.zeros(1))[:2]
    seg = _joint_segments(p)
    shade0 = np.array([_shade(quat_rotate(q0[seg[j]], np.array([0.0, 0.0, 1.0])), light)[0]
                       for j in range(3)])
    n_sub = max(int(p.blur_subframes), 1) if p.exposure_s > 0 else 1
    thigh_xy = capsule_outline(p.thigh_length_m, *THIGH_R)
    shank_xy = capsule_outline(p.shank_length_m, *SHANK_R)

    bar = None
    if progress and writer is not None:
        from tqdm import tqdm
        bar = tqdm(total=F, unit="frame", desc="rendering")
    try:
        for f0 in range(0, F, FRAME_CHUNK):
            f1 = min(F, f0 + FRAME_CHUNK)
            tm = p.camera_true_time_s(np.asarray(frame_t[f0:f1], float))   # what the camera really sees
            n = len(tm)
            corners, centres, joints, _, ang = _marker_geometry(model, tm, p.marker_side_m)
            uvc, zc = cam.project(corners)                       # (n, 3, 4, 2), (n, 3, 4)
            uvm = cam.project(centres)[0]
            out["uv_px"][f0:f1] = uvm
            out["p_camera_markers_m"][f0:f1] = cam.to_camera(centres)
            out["p_camera_joints_m"][f0:f1] = cam.to_camera(joints)
            hidden = np.zeros(n, bool)
            for a, b in p.marker_loss_s:
                hidden |= (tm >= a) & (tm < b)
            arm = _arm_polys(model, tm, ang, toward_cam) if p.arm_occluder else []
            arm_uv = [cam.project(a)[0] for a in arm]
            for i in range(n):
                for j in range(3):
                    q = uvc[i, j]
                    inside = (np.all(zc[i, j] > 0.05) and np.all(q[:, 0] >= -0.5) and np.all(q[:, 0] <= W - 0.5)
                              and np.all(q[:, 1] >= -0.5) and np.all(q[:, 1] <= H - 0.5))
                    frac = polygon_overlap_fraction(q, [a[i] for a in arm_uv]) if arm_uv else 0.0
                    out["visible_fraction"][f0 + i, j] = 1.0 - frac
                    if not inside:
                        r = OUT_OF_VIEW
                    elif hidden[i]:
                        r = MARKER_LOSS
                    elif frac >= 0.5:
                        r = OCCLUSION
                    elif drop[f0 + i, j]:
                        r = DROPOUT
                    else:
                        r = VISIBLE
                    out["not_visible_reason"][f0 + i, j] = r
            if writer is None:
                continue
            # sub-frame times over the exposure
            offs = (np.arange(n_sub) + 0.5) / n_sub * p.exposure_s - 0.5 * p.exposure_s if n_sub > 1 else np.zeros(1)
            ts = (tm[:, None] + offs[None, :]).ravel()
            sc, _, sj, sq, sang = _marker_geometry(model, ts, p.marker_side_m)
            s_uv_mk = cam.project(sc)[0].reshape(n, n_sub, 3, 4, 2)
            # Lambertian shading of each marker (coloured on both faces): light from above the camera
            shade = np.stack([_shade(quat_rotate(sq[seg[j]], np.array([0.0, 0.0, 1.0])), light)
                              for j in range(3)], axis=-1).reshape(n, n_sub, 3) / shade0
            polys = []   # list of (uv (n, n_sub, K, 2), colour) in drawing order
            oj, oq_th, oq_sh, o_ank = model.other_leg(ts)
            for (pj, qth, qsh, ank, col) in ((oj, oq_th, oq_sh, o_ank, COLOR_FAR_LEG),):
                polys.append((segment_points(pj[:, 0], qth, thigh_xy), col))
                polys.append((segment_points(pj[:, 1], qsh, shank_xy), col))
                polys.append((foot_points(pj[:, 2], qsh, ank), COLOR_SHOE))
            fwd = quat_rotate(model.q_world_body, np.array([1.0, 0.0, 0.0]))
            upw = np.array([0.0, 0.0, -1.0])
            hipc = sj[:, 0] - 0.05 * toward_cam          # the trunk: 5 cm behind the hip's plane
            trunk = np.stack([hipc + 0.13 * fwd - 0.06 * upw, hipc + 0.14 * fwd + 0.8 * upw,
                              hipc - 0.15 * fwd + 0.8 * upw, hipc - 0.14 * fwd - 0.06 * upw], axis=1)
            polys.append((trunk, COLOR_TRUNK))
            polys.append((segment_points(sj[:, 0], sq["thigh"], thigh_xy), COLOR_NEAR_LEG))
            polys.append((segment_points(sj[:, 1], sq["shank"], shank_xy), COLOR_NEAR_LEG))
            polys.append((foot_points(sj[:, 2], sq["shank"], sang["ankle_angle"][0]), COLOR_SHOE))
            polys = [(cam.project(P)[0].reshape((n, n_sub) + P.shape[1:2] + (2,)), col) for P, col in polys]
            arm_sub = []
            if p.arm_occluder:
                arm_sub = [cam.project(a)[0].reshape((n, n_sub) + a.shape[1:2] + (2,))
                           for a in _arm_polys(model, ts, sang, toward_cam)]
            for i in range(n):
                # union box of everything that moves (drawn per sub-frame), the rest is background
                allpts = [P[i].reshape(-1, 2) for P, _ in polys] + [s_uv_mk[i].reshape(-1, 2)] + \
                         [a[i].reshape(-1, 2) for a in arm_sub]
                allpts = np.concatenate(allpts)
                u0 = int(np.clip(np.floor(allpts[:, 0].min()) - 2, 0, W)); u1 = int(np.clip(np.ceil(allpts[:, 0].max()) + 3, 0, W))
                v0 = int(np.clip(np.floor(allpts[:, 1].min()) - 2, 0, H)); v1 = int(np.clip(np.ceil(allpts[:, 1].max()) + 3, 0, H))
                t = tm[i]
                gain = 1.0 + p.lighting_drift * (0.6 * np.sin(2 * np.pi * t / 23.0 + ph[0]) +
                                                 0.4 * np.sin(2 * np.pi * t / 7.3 + ph[1]))
                steady = gain == lit_gain
                if not steady:                               # (the same light as the last frame: kept)
                    np.multiply(vig, np.float32(gain), out=vig_gain)
                    np.multiply(bg, vig_gain, out=lit)
                    lit_gain = gain
                    lit_noisy.clear()
                if bank is not None:
                    ia, ib = rng_render.integers(0, NOISE_BANK, 2)
                    sa, sb = rng_render.choice([-1.0, 1.0], 2)
                # Under a steady light the background outside the moving box is (lit +- A_i) +- B_j:
                # the first sum is kept per (i, sign) (at most 2 NOISE_BANK frames), one addition a frame.
                pre = None
                if bank is not None and steady and keep_noisy:
                    pre = lit_noisy.get((int(ia), sa > 0))
                    if pre is None:
                        pre = (np.add if sa > 0 else np.subtract)(lit, bank[ia])
                        lit_noisy[int(ia), sa > 0] = pre
                if pre is None:
                    np.copyto(frame, lit)                    # the background, lit (the moving box below)
                else:
                    (np.add if sb > 0 else np.subtract)(pre, bank[ib], out=frame)
                if u1 > u0 and v1 > v0:
                    acc = np.zeros((v1 - v0, u1 - u0, 3), np.float32)
                    reg = np.empty_like(acc)
                    origin = np.array([u0, v0], float)
                    drawn = [(s, j) for s in range(n_sub) for j in range(3 * (not hidden[i]))]  # covered: not drawn
                    mk_cov = dict(zip(drawn, exact_coverages([s_uv_mk[i, s, j] - origin for s, j in drawn],
                                                             reg.shape[:2])))
                    for s in range(n_sub):
                        np.copyto(reg, bg[v0:v1, u0:u1])
                        for P, col in polys:
                            fill_coverage(reg, P[i, s] - origin, col, exact=False)
                        for j in range(3 * (not hidden[i])):
                            col = COLOR_GLARE if drop[f0 + i, j] else np.minimum(COLOR_MARKER * shade[i, s, j], 255.0)
                            fill_coverage(reg, s_uv_mk[i, s, j] - origin, col, coverage=mk_cov[s, j])
                        for a in arm_sub:
                            fill_coverage(reg, a[i, s] - origin, COLOR_SKIN, exact=False)
                        acc += reg
                    np.divide(acc, n_sub, out=acc)
                    box = frame[v0:v1, u0:u1]
                    np.multiply(acc, vig_gain[v0:v1, u0:u1], out=box)
                    if pre is not None:                      # the box's noise, in the same order
                        (np.add if sa > 0 else np.subtract)(box, bank[ia, v0:v1, u0:u1], out=box)
                        (np.add if sb > 0 else np.subtract)(box, bank[ib, v0:v1, u0:u1], out=box)
                if bank is not None and pre is None:
                    if sa > 0:
                        frame += bank[ia]
                    else:
                        frame -= bank[ia]
                    if sb > 0:
                        frame += bank[ib]
                    else:
                        frame -= bank[ib]
                np.add(frame, np.float32(0.5), out=frame)
                np.clip(frame, 0, 255, out=frame)
                img = frame.astype(np.uint8)
                if frame_callback is not None:
                    frame_callback(f0 + i, img)
                writer.write(img)
            if bar is not None:
                bar.update(n)
    finally:
        if writer is not None:
            writer.release()
        if bar is not None:
            bar.close()
    out["visible"] = out["not_visible_reason"] == VISIBLE
    return out


def _shade(normal_world, light) -> np.ndarray:
    """Brightness factor ``0.6 + 0.4 |n . l|`` of a two-sided matte surface (ambient + diffuse)."""
    return 0.6 + 0.4 * np.abs(np.asarray(normal_world) @ light)


def _burst_mask(rng, n: int, rate_per_sample: float, mean_len: float) -> np.ndarray:
    """Boolean (n,) mask of bursts: starts ~ Bernoulli(rate), lengths ~ geometric(mean_len)."""
    mask = np.zeros(n, bool)
    if rate_per_sample <= 0 or n == 0:
        return mask
    starts = np.flatnonzero(rng.random(n) < rate_per_sample)
    lens = rng.geometric(1.0 / max(mean_len, 1.0), len(starts))
    for s, L in zip(starts, lens):
        mask[s:s + L] = True
    return mask

"""Markers cut by the image border: left out (``at_border``) instead of measured with a pulled
centroid and a too small area."""
from __future__ import annotations

import dataclasses

import numpy as np

from legtrack.camera import CameraParams, CameraTracker
from legtrack.camera.detect import MarkerDetector
from legtrack.camera.geometry import project
from legtrack.camera.synth import leg_markers_camera, render, render_leg_frame
from legtrack.camera.track import blob_at_border
from legtrack.io.model import Subject

from test_camera_track import OFFS, _cam, _markers


def _blob(u, side=20.0, shape=(480, 640)):
    img = render(shape, squares=[(u, 240.0, side, 0.0)], seed=3, blur_sigma_px=0.7)
    b = MarkerDetector().detect(img)
    assert len(b) == 1
    return b


def test_a_blob_cut_by_the_border_touches_it_one_inside_does_not():
    W, H = 640, 480
    # inside by 5 px (left edge of the image at u = -0.5): not at the border
    b = _blob(-0.5 + 5 + 10)
    assert not blob_at_border(b, [0], W, H, 1.0)[0]
    # cut in half by the left border: its centroid and area shrink, its extent still reaches the edge
    b = _blob(-0.5, side=20.0)
    assert b.area_px[0] < 0.6 * 400 and b.u_px[0] > 3.0
    assert blob_at_border(b, [0], W, H, 1.0)[0]
    # cut at the right border, by a quarter
    b = _blob(W - 0.5 - 5, side=20.0)
    assert blob_at_border(b, [0], W, H, 1.0)[0]
    # touching from inside (0.3 px gap)
    b = _blob(-0.5 + 0.3 + 10)
    assert blob_at_border(b, [0], W, H, 1.0)[0]


def _walk_out(params):
    """The synthetic leg carried to the right, its hip marker leaving the image through the right border."""
    cam, mk = _cam(), _markers()
    t = np.arange(40) / 30.0
    pj, pm, Rt, Rs = leg_markers_camera(t, offsets_m=OFFS)
    shift = np.zeros((len(t), 1, 3))
    # hip marker centre at u = 319.5 + 600 * x / z: from u ~ 560 to ~ 660 over the frames
    shift[:, 0, 0] = np.linspace(0.88, 1.25, len(t))
    pj, pm = pj + shift, pm + shift
    tr = CameraTracker(cam, mk, Subject(), params=params)
    out = []
    for i in range(len(t)):
        img = render_leg_frame(cam, pm[i], [Rt[i], Rt[i], Rs[i]], seed=i, blur_sigma_px=0.7)
        r = tr.process(img, t[i])
        h = 0.025
        sq = np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]])
        u_max = float(project(pm[i, 0] + sq @ Rt[i].T, cam)[:, 0].max())   # the hip marker's rightmost corner
        out.append((u_max, r.status[0], r.p_camera_joints_m[0, 2] - pj[i, 0, 2]))
    return out


def test_the_hip_leaving_the_view_is_not_measured_cut():
    res = _walk_out(CameraParams())
    for u_max, status, dz in res:
        if u_max > 640 - 0.5:                    # cut by the right border
            assert status != "ok", (u_max, status, dz)
        if status == "ok":
            assert abs(dz) < 0.15, (u_max, dz)
    assert any(s == "at_border" for _, s, _ in res)
    # without the border test a cut marker is measured (here the shape test catches the
    # frames cut deeper; on the rendered sessions it does not always)
    old = _walk_out(dataclasses.replace(CameraParams(), border_px=None))
    assert any(u_max > 640 - 0.5 and s == "ok" for u_max, s, _ in old)

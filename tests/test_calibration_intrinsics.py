"""Intrinsic calibration from a rendered checkerboard video with a known camera."""
from __future__ import annotations

import numpy as np
import pytest

from legtrack.calibration.intrinsics import IntrinsicsParams, calibrate_intrinsics, select_views, view_descriptors
from legtrack.errors import InputError
from legtrack.simulate.checkerboard import (CheckerboardCamera, CheckerboardParams, board_object_points,
                                            render_checkerboard_video)

CAM = CheckerboardCamera()  # fx 610, fy 605, cx 322, cy 236.5, k1 -0.22, k2 0.07


@pytest.fixture(scope="module")
def board_video(tmp_path_factory):
    path = tmp_path_factory.mktemp("board") / "board.mp4"
    return render_checkerboard_video(path, n_frames=40, camera=CAM, seed=3, n_duplicates=5,
                                     params=CheckerboardParams(supersample=2))


def test_renderer_puts_corners_where_the_camera_projects_them(board_video):
    import cv2
    from legtrack.io.video import read_first_frame
    frame = read_first_frame(board_video.path)
    assert frame.shape == (480, 640, 3)
    grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    found, c = cv2.findChessboardCorners(grey, (9, 6))
    assert found
    c = cv2.cornerSubPix(grey, c, (5, 5), (-1, -1), (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 1e-3))
    obj = board_object_points(9, 6, 0.025)
    uv, _ = cv2.projectPoints(obj, cv2.Rodrigues(board_video.R_camera_board[0])[0], board_video.p_camera_board_m[0],
                              CAM.K, np.array(CAM.distortion))
    uv = uv.reshape(-1, 2)
    c = c.reshape(-1, 2)
    # OpenCV may number the corners from either end of the board.
    err = min(np.abs(c - uv).max(), np.abs(c[::-1] - uv).max())
    assert err < 0.3


def test_focal_length_recovered_within_one_percent(board_video):
    res = calibrate_intrinsics(board_video.path, IntrinsicsParams())
    assert abs(res.fx_px / CAM.fx_px - 1) < 0.01
    assert abs(res.fy_px / CAM.fy_px - 1) < 0.01
    assert abs(res.cx_px - CAM.cx_px) < 3.0 and abs(res.cy_px - CAM.cy_px) < 3.0
    assert abs(res.distortion[0] - CAM.distortion[0]) < 0.03
    assert res.rms_px < 0.3
    assert res.coverage > 0.6  # random poses reach most of the image
    assert res.n_frames_found == 40
    # the repeated poses are skipped as near-duplicates
    assert res.n_distinct <= 40 - 4
    assert len(res.frames_used) == 30
    # a ray seen at a pixel by the true camera lands at the same pixel in the recovered model, over the
    # image, up to a common shift (a principal-point error is absorbed by the board rotations)
    import cv2
    pts = np.array([[x, y] for x in (20, 320, 620) for y in (20, 240, 460)], float).reshape(-1, 1, 2)
    xy = cv2.undistortPoints(pts, CAM.K, np.array(CAM.distortion)).reshape(-1, 2)
    rays = np.column_stack([xy, np.ones(len(xy))])
    uv, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), res.K, res.distortion)
    d = uv.reshape(-1, 2) - pts.reshape(-1, 2)
    assert np.max(np.abs(d - d.mean(axis=0))) < 1.0


def test_too_few_views_is_a_clear_error(tmp_path):
    v = render_checkerboard_video(tmp_path / "few.mp4", n_frames=2, n_duplicates=0, seed=5,
                                  params=CheckerboardParams(supersample=2))
    with pytest.raises(InputError, match=r"found the board in 2 frames; need at least 8 views with varied tilt"):
        calibrate_intrinsics(v.path, IntrinsicsParams())


def test_fronto_parallel_views_are_refused(tmp_path):
    v = render_checkerboard_video(tmp_path / "flat.mp4", n_frames=10, n_duplicates=0, seed=6, max_tilt_deg=3.0,
                                  params=CheckerboardParams(supersample=2))
    with pytest.raises(InputError, match=r"tilted views"):
        calibrate_intrinsics(v.path, IntrinsicsParams())


def test_missing_video_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="not found"):
        calibrate_intrinsics(tmp_path / "nope.mp4")


def test_select_views_skips_duplicates_and_spreads():
    rng = np.random.default_rng(0)
    D = np.column_stack([rng.uniform(0.2, 0.8, 50), rng.uniform(0.2, 0.8, 50), rng.uniform(0.2, 0.5, 50),
                         rng.normal(0, 0.1, 50), rng.normal(0, 0.1, 50)])
    D = np.vstack([D, D[:10] + 1e-3])  # ten near-duplicates
    chosen, n_distinct = select_views(D, 20, 0.02)
    assert n_distinct == 50
    assert len(chosen) == 20 and len(set(chosen.tolist())) == 20
    assert np.all(chosen < 50)
    # farthest-point choice covers the extremes of the image better than the first 20 views
    spread = lambda idx: np.ptp(D[idx, 0]) + np.ptp(D[idx, 1])  # noqa: E731
    assert spread(chosen) >= spread(np.arange(20)) - 1e-9


def test_view_descriptors_of_a_fronto_parallel_board():
    cols, rows = 9, 6
    u, v = np.meshgrid(100 + 20 * np.arange(cols), 50 + 20 * np.arange(rows))
    c = np.stack([u, v], -1).reshape(1, -1, 2).astype(float)
    d = view_descriptors(c, cols, rows, 640, 480)[0]
    assert d[0] == pytest.approx((100 + 260) / 2 / 640)
    assert d[1] == pytest.approx((50 + 150) / 2 / 480)
    assert d[2] == pytest.approx(np.sqrt(160 * 100 / (640 * 480)))
    assert d[3] == pytest.approx(0.0) and d[4] == pytest.approx(0.0)


def test_blurred_video_with_partial_views(tmp_path):
    """Frames with the board half out of view are skipped; blur costs accuracy, not the 1 %."""
    v = render_checkerboard_video(tmp_path / "blur.mp4", n_frames=18, camera=CAM, seed=21, n_duplicates=0,
                                  n_partial=4, params=CheckerboardParams(supersample=2, blur_px=0.8, noise_grey=3.0))
    res = calibrate_intrinsics(v.path, IntrinsicsParams())
    assert res.n_frames_read == 18
    assert res.n_frames_found == 18 - 4
    assert abs(res.fx_px / CAM.fx_px - 1) < 0.01 and abs(res.fy_px / CAM.fy_px - 1) < 0.01

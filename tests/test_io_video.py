"""The one video reader (legtrack.io.video): frames, order, read-ahead thread, errors."""
from __future__ import annotations

import threading

import numpy as np
import pytest

from legtrack.errors import InputError
from legtrack.io.video import VideoReader, iter_frames, read_first_frame, video_info


def _write(path, n=12, wh=(64, 48), codec="MJPG"):
    import cv2
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*codec), 30.0, wh)
    assert w.isOpened()
    for k in range(n):
        img = np.zeros((wh[1], wh[0], 3), np.uint8)
        img[:, :, 1] = 10 * (k % 25)   # frame k is recognisable by its green level
        w.write(img)
    w.release()
    return path


def _level(frame):
    return int(round(float(frame[:, :, 1].mean()) / 10.0))


def test_frames_in_order_with_and_without_the_reader_thread(tmp_path):
    p = _write(tmp_path / "v.avi")
    plain = list(iter_frames(p))
    ahead = list(iter_frames(p, read_ahead=3))
    assert [i for i, _ in plain] == list(range(12)) == [i for i, _ in ahead]
    assert [_level(f) for _, f in plain] == list(range(12))
    for (_, a), (_, b) in zip(plain, ahead):
        np.testing.assert_array_equal(a, b)


def test_selected_frames_and_first_frame(tmp_path):
    p = _write(tmp_path / "v.avi")
    with VideoReader(p, read_ahead=2) as v:
        got = [(i, _level(f)) for i, f in v.frames([1, 4, 9])]
    assert got == [(1, 1), (4, 4), (9, 9)]
    assert _level(read_first_frame(p)) == 0
    info = video_info(p)
    assert (info.width_px, info.height_px, info.codec) == (64, 48, "MJPG")
    with VideoReader(p) as v:
        assert v.count_frames() == 12


def test_stopping_early_ends_the_reader_thread(tmp_path):
    p = _write(tmp_path / "v.avi", n=40)
    before = threading.active_count()
    gen = iter_frames(p, read_ahead=2)
    assert next(gen)[0] == 0
    gen.close()
    assert threading.active_count() == before


def test_count_and_size_mismatch_name_the_frame(tmp_path):
    p = _write(tmp_path / "v.avi")
    with pytest.raises(InputError, match=r"v.avi: frame 12: could not decode frame \(video has 12 frames, "
                                         r"frames.csv lists 15\)"):
        list(VideoReader(p, expected_frames=15, count_from="frames.csv").frames())
    with pytest.raises(InputError, match="frame 10: video has more frames than expected"):
        list(VideoReader(p, expected_frames=10, read_ahead=4).frames())
    with pytest.raises(InputError, match="frame 0: frame is 64x48 px, session.toml says 640x480"):
        list(VideoReader(p, size_wh=(640, 480), size_from="session.toml", read_ahead=4).frames())


def test_missing_and_garbage_files(tmp_path):
    with pytest.raises(InputError, match="nope.mp4: missing video file"):
        VideoReader(tmp_path / "nope.mp4")
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(np.random.default_rng(1).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    with pytest.raises(InputError, match="bad.mp4: frame 0"):
        list(iter_frames(bad, read_ahead=2))

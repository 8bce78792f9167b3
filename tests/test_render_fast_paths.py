"""The renderer's fast paths give the same pixels, bit for bit, as the plain formulas."""
from __future__ import annotations

import hashlib

import cv2
import numpy as np
import pytest

from legtrack.simulate import simulate_session
from legtrack.simulate import video as video_mod
from legtrack.simulate.render import SHIFT, fill_coverage, polygon_coverage


def _fill_reference(img, uv, color, exact):
    """``fill_coverage`` written with the alpha and the colour broadcast over the channel axis."""
    H, W = img.shape[:2]
    u0 = max(int(np.floor(uv[:, 0].min() - 1)), 0); u1 = min(int(np.ceil(uv[:, 0].max() + 2)), W)
    v0 = max(int(np.floor(uv[:, 1].min() - 1)), 0); v1 = min(int(np.ceil(uv[:, 1].max() + 2)), H)
    if u1 <= u0 or v1 <= v0:
        return
    if exact:
        a = polygon_coverage(uv - [u0, v0], (v1 - v0, u1 - u0))
    else:
        a8 = np.zeros((v1 - v0, u1 - u0), np.uint8)
        ss = np.round((uv - [u0, v0]) * (1 << SHIFT)).astype(np.int32).reshape(-1, 1, 2)
        cv2.fillPoly(a8, [ss], 255, lineType=cv2.LINE_AA, shift=SHIFT)
        a = a8.astype(np.float32) * np.float32(1.0 / 255.0)
    sub = img[v0:v1, u0:u1]
    blend = np.subtract(color.astype(np.float32), sub)
    blend *= a[..., None]
    sub += blend


@pytest.mark.parametrize("exact", [True, False])
def test_fill_coverage_equals_the_broadcast_formula_bit_for_bit(exact):
    rng = np.random.default_rng(3)
    img = (rng.random((60, 80, 3)) * 255).astype(np.float32)
    ref, before = img.copy(), img.copy()
    for _ in range(40):
        c = rng.uniform([-10, -10], [90, 70])          # some polygons cross the image's border
        ang = np.sort(rng.uniform(0, 2 * np.pi, 5))
        uv = c + rng.uniform(2, 25) * np.stack([np.cos(ang), np.sin(ang)], -1)   # convex
        color = rng.uniform(0, 255, 3)
        fill_coverage(img, uv, color, exact=exact)
        _fill_reference(ref, uv, color, exact)
    assert np.array_equal(img.view(np.uint32), ref.view(np.uint32))
    assert (img != before).mean() > 0.3           # the polygons cover a good part of the image


def test_fill_coverage_refuses_an_image_whose_channels_are_not_contiguous():
    img = np.zeros((3, 40, 30), np.float32).transpose(1, 2, 0)
    with pytest.raises(ValueError, match="contiguous"):
        fill_coverage(img, np.array([[2.0, 2.0], [10.0, 2.0], [10.0, 10.0]]), np.ones(3))


def _frame_hashes(tmp_path, name, **kw):
    hashes = []
    simulate_session(tmp_path / name, scenario="run", seed=4, duration_s=1.5, static_s=0.5, variety="fixed",
                     frame_callback=lambda i, img: hashes.append(hashlib.sha256(img.tobytes()).hexdigest()), **kw)
    return hashes


@pytest.mark.parametrize("realism", ["clean", "lab"])
def test_the_steady_light_background_gives_the_same_frames(tmp_path, monkeypatch, realism):
    """Under a steady light (the clean preset) the noisy background is kept per noise frame and
    sign; with that off, every frame adds its noise in full: the same frames, bit for bit."""
    kept = _frame_hashes(tmp_path, "kept", realism=realism)
    monkeypatch.setattr(video_mod, "KEEP_NOISY_BACKGROUND", False)
    plain = _frame_hashes(tmp_path, "plain", realism=realism)
    assert len(kept) == 45 and kept == plain
    assert len(set(kept)) == len(kept)          # every frame its own noise


def test_coverages_computed_together_equal_each_alone_bit_for_bit():
    from legtrack.simulate.render import polygon_coverages
    rng = np.random.default_rng(8)
    uvs, shapes = [], []
    for _ in range(9):
        shp = (int(rng.integers(8, 25)), int(rng.integers(8, 25)))
        c = rng.uniform(2, 6, 2) + rng.uniform(0, 1, 2) * (np.array(shp[::-1]) - 8)
        ang = np.sort(rng.uniform(0, 2 * np.pi, 4))[::int(rng.choice([-1, 1]))]   # either winding
        uvs.append(c + rng.uniform(2, 7) * np.stack([np.cos(ang), np.sin(ang)], -1))
        shapes.append(shp)
    together = polygon_coverages(uvs, shapes)
    for uv, shp, cov in zip(uvs, shapes, together):
        alone = polygon_coverage(uv, shp)
        assert cov.shape == shp and cov.dtype == np.float32
        assert np.array_equal(cov.view(np.uint32), alone.view(np.uint32))
    assert sum(float(c.sum()) for c in together) > 9 * 10.0      # polygons of some area, inside their grids

"""The live view (``--view``): the camera image with the markers and the fused leg drawn
(:func:`legtrack.camera.overlay.draw_frame`), above a scrolling plot of hip and knee
flexion. :meth:`LiveView.compose` draws the picture (tested headless); :meth:`LiveView.show`
puts it in an OpenCV window.
"""
from __future__ import annotations

from collections import deque

import numpy as np

from ..camera import geometry as cgeo
from ..camera.overlay import draw_frame

__all__ = ["LiveView"]

_PLOT_H = 160
_HIP, _KNEE = (0, 200, 255), (255, 0, 255)


class LiveView:
    """Parameters: ``camera`` (CameraConfig, the projection), ``window_s`` the plot's span, s."""

    def __init__(self, camera, window_s: float = 10.0, title: str = "legtrack live"):
        self.cam, self.window_s, self.title = camera, float(window_s), title
        self.hist = deque()            # (t, hip_deg, knee_deg)
        self.last_joints = None
        self._shown = False

    def add_rows(self, rows) -> None:
        for r in rows:
            self.hist.append((r.time_s, float(r.angles_deg[0]), float(r.angles_deg[1])))
            self.last_joints = r.p_world_joints_m
        while self.hist and self.hist[-1][0] - self.hist[0][0] > self.window_s:
            self.hist.popleft()

    def compose(self, frame_bgr, frame_result=None, t_s: float = np.nan, frame_index: int = 0) -> np.ndarray:
        """The picture: ``frame_bgr`` (H, W, 3) with the markers (``frame_result``, a
        :class:`~legtrack.camera.track.FrameResult`) and the last fused joints reprojected,
        and the flexion plot below; (H + 160, W, 3) uint8."""
        import cv2
        img = frame_bgr.copy()
        uv = frame_result.uv_px if frame_result is not None else np.full((3, 2), np.nan)
        status = frame_result.status if frame_result is not None else ("not_found",) * 3
        joints = {}
        if self.last_joints is not None and np.all(np.isfinite(self.last_joints)):
            joints["fusion"] = cgeo.project(cgeo.world_to_camera(self.last_joints, self.cam), self.cam)
        draw_frame(img, uv, status, joints, frame_index, t_s)
        plot = np.zeros((_PLOT_H, img.shape[1], 3), np.uint8)
        if len(self.hist) > 1:
            h = np.array(self.hist)
            t1 = h[-1, 0]
            x = (img.shape[1] - 1) * (1.0 - (t1 - h[:, 0]) / self.window_s)
            lo, hi = -20.0, 100.0           # deg
            for col, k in ((_HIP, 1), (_KNEE, 2)):
                y = (_PLOT_H - 1) * (1.0 - (np.clip(h[:, k], lo, hi) - lo) / (hi - lo))
                ok = np.isfinite(y)
                pts = np.stack([x[ok], y[ok]], axis=1).astype(np.int32)
                if pts.shape[0] > 1:
                    cv2.polylines(plot, [pts], False, col, 1, cv2.LINE_AA)
            y0 = int((_PLOT_H - 1) * (1.0 - (0.0 - lo) / (hi - lo)))
            cv2.line(plot, (0, y0), (img.shape[1] - 1, y0), (90, 90, 90), 1)
            cv2.putText(plot, f"hip {h[-1, 1]:+.0f} deg", (8, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, _HIP, 1,
                        cv2.LINE_AA)
            cv2.putText(plot, f"knee {h[-1, 2]:+.0f} deg", (120, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, _KNEE, 1,
                        cv2.LINE_AA)
        return np.vstack([img, plot])

    def show(self, picture) -> bool:
        """Show the picture; False when the user closed the window or pressed q / Esc."""
        import cv2
        cv2.imshow(self.title, picture)
        self._shown = True
        key = cv2.waitKey(1) & 0xFF
        return key not in (ord("q"), 27)

    def close(self) -> None:
        if self._shown:
            import cv2
            cv2.destroyWindow(self.title)

"""Camera intrinsics from a video of a printed checkerboard (OpenCV's calibrateCamera).

Pipeline: read the video (at most ``max_candidates`` frames, evenly spread), find the board
in each (``findChessboardCorners`` + ``cornerSubPix``), describe each view by where the
board is in the image, how big it is and how it is tilted, skip near-duplicate views (a
board held still for a second), pick up to ``max_views`` views that cover the descriptor
space (farthest-point sampling), then ``calibrateCameraExtended``; views whose reprojection
error is far above the median are dropped once and the camera is calibrated again.

Pixel coordinates are ``(u, v) = (column, row)``, origin at the centre of the top-left pixel
(OpenCV's convention). The board ``cols x rows`` counts *inner* corners (a board of 10 x 7
squares is ``9x6``).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.video import VideoReader

__all__ = ["IntrinsicsParams", "BoardViews", "IntrinsicsResult", "detect_board_views", "view_descriptors",
           "select_views", "calibrate_intrinsics", "calibrate_intrinsics_from_views", "image_coverage"]


@dataclass(frozen=True)
class IntrinsicsParams:
    """Parameters of the intrinsic calibration.

    Attributes
    ----------
    cols, rows : int
        Inner corners of the board along its two edges (OpenCV ``patternSize``). Default 9 x 6.
    square_m : float
        Printed square edge, metres (measure it: printers scale). Default 0.025 m. Only the
        board poses depend on it, not the intrinsics.
    max_views : int
        Views used by the calibration, chosen for coverage. Default 30.
    min_views : int
        Fewest usable (distinct) views accepted. Default 8.
    max_candidates : int
        Frames examined at most, evenly spread over the video. Default 400.
    duplicate_distance : float
        Views whose descriptor (position, size, tilt; see :func:`view_descriptors`) differs
        from an already accepted view by less than this (max-abs, unitless) are skipped.
        Default 0.02.
    min_tilt_deg : float
        A view counts as tilted when the board normal is at least this far from the optical
        axis. Default 10 deg.
    min_tilted_views : int
        Tilted views required: fronto-parallel views alone do not separate focal length
        from distance. Default 3.
    fix_k3 : bool
        Keep the sixth-order radial term ``k3`` at zero (recommended for ordinary lenses and
        for fewer than ~20 views). Default True.
    outlier_factor : float
        Views with a reprojection RMS above ``outlier_factor * median`` (and above 0.5 px)
        are dropped before a second calibration. Default 3.
    """

    cols: int = 9
    rows: int = 6
    square_m: float = 0.025
    max_views: int = 30
    min_views: int = 8
    max_candidates: int = 400
    duplicate_distance: float = 0.02
    min_tilt_deg: float = 10.0
    min_tilted_views: int = 3
    fix_k3: bool = True
    outlier_factor: float = 3.0

    def __post_init__(self):
        if self.cols < 2 or self.rows < 2:
            raise ValueError("the board needs at least 2 x 2 inner corners")
        if self.cols == self.rows:
            raise ValueError("use a board with different numbers of inner corners along its edges "
                             "(e.g. 9x6): a square board's orientation is ambiguous")
        if self.square_m <= 0:
            raise ValueError("square_m must be positive")


@dataclass(frozen=True)
class BoardViews:
    """Boards found in a video.

    Attributes
    ----------
    frame_index : ndarray (V,) int
        Video frame of each view.
    corners_px : ndarray (V, cols*rows, 2) float32
        Sub-pixel inner corners ``(u, v)``, OpenCV order.
    width_px, height_px : int
        Image size.
    n_frames_read : int
        Frames examined.
    """

    frame_index: np.ndarray
    corners_px: np.ndarray
    width_px: int
    height_px: int
    n_frames_read: int


@dataclass(frozen=True)
class IntrinsicsResult:
    """A calibrated camera and how well the model fits.

    Attributes
    ----------
    width_px, height_px : int
    fx_px, fy_px, cx_px, cy_px : float
        Pinhole intrinsics, pixels.
    distortion : ndarray (5,)
        OpenCV ``k1, k2, p1, p2, k3``.
    rms_px : float
        RMS reprojection error over all corners of the views used, pixels.
    frames_used : ndarray (V,) int
        Video frames of the views used.
    per_view_rms_px : ndarray (V,)
    tilt_deg : ndarray (V,)
        Angle between each board's normal and the optical axis.
    n_frames_read, n_frames_found, n_distinct : int
        Frames examined, frames with the board, distinct views among those.
    std_f_px : float
        OpenCV's standard deviation estimate of ``fx`` (pixels).
    R_camera_board : ndarray (V, 3, 3), p_camera_board_m : ndarray (V, 3)
        Board poses of the views used.
    coverage : float
        Fraction of the cells of an 8 x 6 grid over the image that contain a corner of a
        view used (1: corners everywhere, including the image corners where distortion is
        largest).
    """

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    distortion: np.ndarray
    rms_px: float
    frames_used: np.ndarray
    per_view_rms_px: np.ndarray
    tilt_deg: np.ndarray
    n_frames_read: int
    n_frames_found: int
    n_distinct: int
    std_f_px: float
    R_camera_board: np.ndarray
    p_camera_board_m: np.ndarray
    coverage: float = float("nan")

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])


def detect_board_views(video, params: IntrinsicsParams = IntrinsicsParams()) -> BoardViews:
    """Find the board in (up to ``max_candidates``, evenly spread) frames of a video.

    Parameters
    ----------
    video : path
        Any file OpenCV reads.
    params : IntrinsicsParams

    Returns
    -------
    BoardViews
    """
    import cv2
    pattern = (params.cols, params.rows)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 1e-3)
    idx, corners = [], []
    size = None
    read = 0
    with VideoReader(video, read_ahead=2) as reader:
        n_total = reader.info.frame_count or 0
        step = max(1, int(np.ceil(n_total / params.max_candidates))) if n_total > 0 else 1
        for i, frame in reader.frames(range(0, step * params.max_candidates, step)):
            read += 1
            grey = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
            size = grey.shape[::-1]
            found, c = cv2.findChessboardCorners(grey, pattern, flags)
            if found:
                # Search window ~ a third of the smallest corner spacing, at least 2 px.
                cc = c.reshape(params.rows, params.cols, 2)
                spacing = min(np.min(np.linalg.norm(np.diff(cc, axis=0), axis=-1)),
                              np.min(np.linalg.norm(np.diff(cc, axis=1), axis=-1)))
                win = int(np.clip(spacing / 3.0, 2, 11))
                c = cv2.cornerSubPix(grey, c, (win, win), (-1, -1), crit)
                idx.append(i)
                corners.append(c.reshape(-1, 2))
    if size is None:
        raise InputError(str(video), "", "no frame could be decoded")
    return BoardViews(np.array(idx, dtype=int), np.array(corners, dtype=np.float32).reshape(-1, params.cols * params.rows, 2),
                      int(size[0]), int(size[1]), read)


def view_descriptors(corners_px, cols: int, rows: int, width_px: int, height_px: int) -> np.ndarray:
    """Where and how a board appears, ``(V, 5)``, for coverage and duplicate tests.

    Columns: centre ``u / width``, centre ``v / height``, ``sqrt(area / image area)`` of the
    outer corner quadrilateral, and two tilt measures: ``log`` of the ratio of opposite
    edges of that quadrilateral (top/bottom and left/right; 0 for a fronto-parallel board).
    """
    c = np.asarray(corners_px, float).reshape(-1, rows, cols, 2)
    tl, tr, br, bl = c[:, 0, 0], c[:, 0, -1], c[:, -1, -1], c[:, -1, 0]
    centre = (tl + tr + br + bl) / 4.0

    def cross(a, b):
        return a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]

    area = 0.5 * np.abs(cross(br - tl, bl - tr))
    n = np.linalg.norm
    top, bottom = n(tr - tl, axis=1), n(br - bl, axis=1)
    left, right = n(bl - tl, axis=1), n(br - tr, axis=1)
    return np.column_stack([centre[:, 0] / width_px, centre[:, 1] / height_px,
                            np.sqrt(area / (width_px * height_px)),
                            np.log(top / bottom), np.log(left / right)])


def select_views(descriptors, max_views: int, duplicate_distance: float):
    """Skip near-duplicates, then pick up to ``max_views`` views covering the descriptor space.

    Returns
    -------
    chosen : ndarray (<= max_views,) int
        Indices into ``descriptors``, in the order picked.
    n_distinct : int
        Views left after skipping near-duplicates.
    """
    D = np.asarray(descriptors, float)
    if len(D) == 0:
        return np.zeros(0, int), 0
    distinct = []
    for i in range(len(D)):
        if not distinct or np.min(np.max(np.abs(D[distinct] - D[i]), axis=1)) >= duplicate_distance:
            distinct.append(i)
    distinct = np.array(distinct)
    X = D[distinct]
    # Scale each descriptor column to comparable spread (tilt ratios are small numbers).
    scale = np.array([1.0, 1.0, 1.0, 0.5, 0.5])
    X = X / scale
    # Start with the most tilted view, then always add the view farthest from those chosen.
    first = int(np.argmax(np.abs(X[:, 3]) + np.abs(X[:, 4])))
    chosen = [first]
    dmin = np.linalg.norm(X - X[first], axis=1)
    while len(chosen) < min(max_views, len(X)):
        nxt = int(np.argmax(dmin))
        chosen.append(nxt)
        dmin = np.minimum(dmin, np.linalg.norm(X - X[nxt], axis=1))
    return distinct[np.array(chosen)], len(distinct)


def _calibrate(obj, img, size, flags):
    import cv2
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
    rms, K, dist, rvecs, tvecs, std_in, _, per_view = cv2.calibrateCameraExtended(
        obj, img, size, None, None, flags=flags, criteria=crit)
    return rms, K, dist.ravel(), rvecs, tvecs, std_in.ravel(), per_view.ravel()


def calibrate_intrinsics_from_views(views: BoardViews, params: IntrinsicsParams = IntrinsicsParams(),
                                    source: str = "video") -> IntrinsicsResult:
    """Calibrate from boards already found (see :func:`detect_board_views`).

    Raises
    ------
    InputError
        Too few usable views, or views without enough tilt to determine the focal length.
    """
    import cv2
    need = f"need at least {params.min_views} views with varied tilt"
    n_found = len(views.frame_index)
    if n_found < params.min_views:
        hint = "" if n_found else (f" (is the board {params.cols}x{params.rows} inner corners, i.e. "
                                   f"{params.cols + 1}x{params.rows + 1} squares, fully in view and lit evenly?)")
        raise InputError(source, "", f"found the board in {n_found} frame{'s' if n_found != 1 else ''}; {need}{hint}")
    D = view_descriptors(views.corners_px, params.cols, params.rows, views.width_px, views.height_px)
    chosen, n_distinct = select_views(D, params.max_views, params.duplicate_distance)
    if n_distinct < params.min_views:
        raise InputError(source, "", f"found the board in {n_found} frames but only {n_distinct} distinct views "
                                     f"(the others repeat a pose); {need}")
    objp = _object_points(params)
    size = (views.width_px, views.height_px)
    flags = cv2.CALIB_FIX_K3 if params.fix_k3 else 0
    sel = np.sort(chosen)
    for attempt in range(2):
        obj = [objp] * len(sel)
        img = [views.corners_px[i].reshape(-1, 1, 2) for i in sel]
        rms, K, dist, rvecs, tvecs, std_in, per_view = _calibrate(obj, img, size, flags)
        if attempt == 0:
            med = float(np.median(per_view))
            keep = per_view <= max(params.outlier_factor * med, 0.5)
            if np.all(keep) or keep.sum() < params.min_views:
                break
            sel = sel[keep]
    R = np.array([cv2.Rodrigues(r)[0] for r in rvecs])
    p = np.array([np.asarray(t, float).ravel() for t in tvecs])
    tilt = np.degrees(np.arccos(np.clip(np.abs(R[:, 2, 2]), 0.0, 1.0)))
    n_tilted = int(np.sum(tilt >= params.min_tilt_deg))
    if n_tilted < params.min_tilted_views:
        raise InputError(source, "", f"only {n_tilted} of {len(sel)} views tilt the board by "
                                     f"{params.min_tilt_deg:g} deg or more; need at least "
                                     f"{params.min_tilted_views} tilted views (hold the board at varied angles)")
    d5 = np.zeros(5)
    d5[:min(5, len(dist))] = dist[:5]
    return IntrinsicsResult(
        width_px=views.width_px, height_px=views.height_px, fx_px=float(K[0, 0]), fy_px=float(K[1, 1]),
        cx_px=float(K[0, 2]), cy_px=float(K[1, 2]), distortion=d5, rms_px=float(rms),
        frames_used=views.frame_index[sel], per_view_rms_px=np.asarray(per_view, float), tilt_deg=tilt,
        n_frames_read=views.n_frames_read, n_frames_found=n_found, n_distinct=n_distinct,
        std_f_px=float(std_in[0]), R_camera_board=R, p_camera_board_m=p,
        coverage=image_coverage(views.corners_px[sel], views.width_px, views.height_px))


def image_coverage(corners_px, width_px: int, height_px: int, grid=(8, 6)) -> float:
    """Fraction of the cells of a ``grid`` (columns, rows) over the image holding at least one corner."""
    c = np.asarray(corners_px, float).reshape(-1, 2)
    gx = np.clip((c[:, 0] / width_px * grid[0]).astype(int), 0, grid[0] - 1)
    gy = np.clip((c[:, 1] / height_px * grid[1]).astype(int), 0, grid[1] - 1)
    return float(len(set(zip(gx.tolist(), gy.tolist()))) / (grid[0] * grid[1]))


def _object_points(params: IntrinsicsParams) -> np.ndarray:
    j, i = np.mgrid[0:params.rows, 0:params.cols]
    return np.column_stack([i.ravel(), j.ravel(), np.zeros(i.size)]).astype(np.float32) * np.float32(params.square_m)


def calibrate_intrinsics(video, params: IntrinsicsParams = IntrinsicsParams()) -> IntrinsicsResult:
    """Calibrate a camera from a checkerboard video: detect, select views, calibrate.

    Parameters
    ----------
    video : path
    params : IntrinsicsParams

    Returns
    -------
    IntrinsicsResult

    Raises
    ------
    InputError
        The video cannot be read, or it has too few usable views.
    """
    views = detect_board_views(video, params)
    return calibrate_intrinsics_from_views(views, params, source=str(video))

"""Camera intrinsics, distortion and pose from ChArUco boards or plain chessboards (OpenCV 5).

Pure: images (arrays) in, frozen reports out. Pixel coordinates follow OpenCV (x right, y down,
origin at the centre of the top-left pixel); the OpenCV camera frame is x right, y down, z
forward. `CameraModel` holds the pose world -> camera (``x_cam = R @ x_world + t``, metres), so
with the fixed world frame of DESIGN.md (camera on +Z looking toward -Z, +Y up) the default
camera has ``R = diag(1, -1, -1)``.

OpenCV 5 calls (NOTES.md): ``CharucoDetector.detectBoard``, ``board.matchImagePoints``,
``cv2.calibrateCameraExtended``; chessboards use ``cv2.findChessboardCornersSB``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from rig.errors import CalibrationError, ConfigError

#: Minimum corners for a view to be used (OpenCV needs >= 4 non-collinear; 6 keeps it stable).
MIN_CORNERS = 6
#: Minimum views for an intrinsic calibration (with distortion: 5 k's + 4 intrinsics).
MIN_VIEWS = 3
#: Quality thresholds behind the report's verdict (pixels).
GOOD_RMS_PX = 0.5
GOOD_HOLDOUT_RATIO = 1.5


@dataclass(frozen=True)
class BoardSpec:
    """A calibration target. ``squares`` = (columns, rows) of squares; lengths in metres.

    ``kind`` is "charuco" (OpenCV ``CharucoBoard``) or "chessboard" (inner corners
    ``(columns - 1, rows - 1)``). ``legacy`` selects the pre-4.6 ChArUco layout (NOTES.md).
    """

    kind: str = "charuco"
    squares: tuple[int, int] = (11, 8)
    square_m: float = 0.030
    marker_m: float = 0.022
    dictionary: str = "DICT_5X5_100"
    legacy: bool = False

    def __post_init__(self):
        if self.kind not in ("charuco", "chessboard"):
            raise ConfigError(
                f"calibration board: kind {self.kind!r} is unknown; expected 'charuco' or "
                "'chessboard'"
            )
        if self.square_m <= 0 or (self.kind == "charuco" and not 0 < self.marker_m < self.square_m):
            raise ConfigError(
                f"calibration board: square {self.square_m} m / marker {self.marker_m} m; "
                "expected 0 < marker < square"
            )
        if self.kind == "charuco" and not hasattr(cv2.aruco, self.dictionary):
            raise ConfigError(f"calibration board: no ArUco dictionary named {self.dictionary!r}")

    def charuco_board(self):
        board = cv2.aruco.CharucoBoard(
            tuple(int(s) for s in self.squares),
            float(self.square_m),
            float(self.marker_m),
            cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary)),
        )
        if self.legacy:
            board.setLegacyPattern(True)
        return board

    def corner_points(self) -> np.ndarray:
        """(N, 3) board-frame coordinates (metres, z = 0) of every detectable corner."""
        if self.kind == "charuco":
            return np.asarray(self.charuco_board().getChessboardCorners(), dtype=float)
        cols, rows = self.squares[0] - 1, self.squares[1] - 1
        g = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * self.square_m
        return np.column_stack([g, np.zeros(len(g))])


@dataclass(frozen=True, eq=False)
class BoardDetection:
    """Corners found in one image: pixel positions (N, 2), board points (N, 3) m, ids (N,)."""

    image_points: np.ndarray
    object_points: np.ndarray
    ids: np.ndarray
    image_size: tuple[int, int]  # (width, height)


def _gray(image: np.ndarray) -> np.ndarray:
    """8-bit grey for the detectors from linear float (any scale) or integer images."""
    img = np.asarray(image)
    if img.ndim == 3:
        img = img[..., :3].mean(axis=2) if img.shape[2] >= 3 else img[..., 0]
    if img.dtype == np.uint8:
        return img
    img = img.astype(float)
    top = np.percentile(img, 99.5)
    if not np.isfinite(top) or top <= 0:
        return np.zeros(img.shape, np.uint8)
    # linear radiance is shown to the detector through a display gamma (markers are binary)
    return (np.clip(img / top, 0, 1) ** (1 / 2.2) * 255 + 0.5).astype(np.uint8)


#: ArUco bit reading, tried in order until a pass finds MIN_CORNERS: (pixels per marker cell
#: after perspective removal, error-correction rate). OpenCV's default, 4 px per cell and 0.6,
#: misreads markers whose bits are ~4 px wide and blurred by the lens (a 30 mm board at ~0.9 m):
#: on the simulated bench it decoded 5-18 of 44 markers and lost 3 of 4 turntable views; 8 px
#: cells decode 2-3x more markers there with the same corner residuals (pose RMS ~0.04 px).
#: The ChArUco corners are interpolated between markers consistent with the board, so a
#: misread id that survives the higher correction rate of the fallback pass moves no corner
#: silently: the per-view reprojection error (and outlier rejection) shows it.
ARUCO_PASSES = ((8, 0.8), (8, 1.0))


def detect_board(image: np.ndarray, board: BoardSpec = BoardSpec()) -> BoardDetection | None:
    """Find the board's corners in an (H, W) or (H, W, 3) image; None if too few are found."""
    gray = _gray(image)
    size = (gray.shape[1], gray.shape[0])
    if board.kind == "charuco":
        cb = board.charuco_board()
        corners = ids = None
        for cell_px, correction in ARUCO_PASSES:
            params = cv2.aruco.DetectorParameters()
            params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
            params.perspectiveRemovePixelPerCell = cell_px
            params.errorCorrectionRate = correction
            detector = cv2.aruco.CharucoDetector(cb, cv2.aruco.CharucoParameters(), params)
            corners, ids, _, _ = detector.detectBoard(gray)
            if corners is not None and ids is not None and len(ids) >= MIN_CORNERS:
                break
        if corners is None or ids is None or len(ids) < MIN_CORNERS:
            return None
        obj, img = cb.matchImagePoints(corners, ids)
        return BoardDetection(
            np.asarray(img, float).reshape(-1, 2),
            np.asarray(obj, float).reshape(-1, 3),
            np.asarray(ids).reshape(-1).astype(int),
            size,
        )
    pattern = (board.squares[0] - 1, board.squares[1] - 1)
    found, corners = cv2.findChessboardCornersSB(gray, pattern, flags=cv2.CALIB_CB_ACCURACY)
    if not found:
        return None
    pts = board.corner_points()
    return BoardDetection(np.asarray(corners, float).reshape(-1, 2), pts, np.arange(len(pts)), size)


@dataclass(frozen=True, eq=False)
class CameraModel:
    """A calibrated perspective camera: K (3, 3) px, OpenCV distortion (5,), pose world -> camera
    (R (3, 3), t (3,) m), image size (width, height) px."""

    K: np.ndarray
    dist: np.ndarray
    image_size: tuple[int, int]
    R: np.ndarray = field(default_factory=lambda: np.diag([1.0, -1.0, -1.0]))
    t: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))

    def __post_init__(self):
        object.__setattr__(self, "K", np.asarray(self.K, float).reshape(3, 3))
        object.__setattr__(self, "dist", np.asarray(self.dist, float).reshape(-1))
        object.__setattr__(self, "R", np.asarray(self.R, float).reshape(3, 3))
        object.__setattr__(self, "t", np.asarray(self.t, float).reshape(3))
        object.__setattr__(self, "image_size", tuple(int(s) for s in self.image_size))

    @property
    def centre(self) -> np.ndarray:
        """Camera centre in world coordinates (3,) m."""
        return -self.R.T @ self.t

    def with_pose(self, R: np.ndarray, t: np.ndarray) -> CameraModel:
        return CameraModel(self.K, self.dist, self.image_size, R, t)

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """Pixel coordinates (..., 2) of world points (..., 3), distortion applied."""
        p = np.asarray(points_world, float)
        rvec, _ = cv2.Rodrigues(self.R)
        uv, _ = cv2.projectPoints(p.reshape(-1, 1, 3), rvec, self.t, self.K, self.dist)
        return uv.reshape(*p.shape[:-1], 2)

    def project_camera(self, points_cam: np.ndarray) -> np.ndarray:
        """Pixel coordinates (..., 2) of points (..., 3) given in the camera frame."""
        p = np.asarray(points_cam, float)
        uv, _ = cv2.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.K, self.dist)
        return uv.reshape(*p.shape[:-1], 2)

    def rays_camera(self, uv: np.ndarray) -> np.ndarray:
        """Unit ray directions (..., 3) in the camera frame through pixels uv (..., 2)."""
        uv = np.asarray(uv, float)
        xy = cv2.undistortPoints(
            uv.reshape(-1, 1, 2),
            self.K,
            self.dist,
            criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12),
        ).reshape(-1, 2)
        d = np.column_stack([xy, np.ones(len(xy))])
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return d.reshape(*uv.shape[:-1], 3)

    def rays_world(self, uv: np.ndarray) -> np.ndarray:
        """Unit ray directions (..., 3) in the world frame (from the camera centre)."""
        return self.rays_camera(uv) @ self.R

    def to_dict(self) -> dict:
        return {
            "K": self.K.tolist(),
            "dist": self.dist.tolist(),
            "image_size": list(self.image_size),
            "R": self.R.tolist(),
            "t": self.t.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> CameraModel:
        try:
            return cls(d["K"], d["dist"], tuple(d["image_size"]), d["R"], d["t"])
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationError(f"camera model: malformed entry ({exc})") from exc


@dataclass(frozen=True, eq=False)
class CameraCalibration:
    """Result of `calibrate_camera`. Errors in pixels; std devs in the parameters' units.

    ``per_view_rms`` is over the views used; ``rejected`` lists input indices dropped as outliers;
    ``residuals`` (M, 2) and ``points`` (M, 2) are every used corner's reprojection residual and
    position; ``coverage`` (rows, cols) counts corners per image cell; ``poses`` are
    board -> camera (rvec, tvec) per used view, in input order of ``used``.
    """

    camera: CameraModel
    rms: float
    mean_error: float
    p95_error: float
    per_view_rms: np.ndarray
    used: tuple[int, ...]
    rejected: tuple[int, ...]
    std_intrinsics: dict[str, float]
    holdout_rms: float | None
    holdout_views: tuple[int, ...]
    coverage: np.ndarray
    residuals: np.ndarray
    points: np.ndarray
    poses: tuple[tuple[np.ndarray, np.ndarray], ...]

    @property
    def coverage_fraction(self) -> float:
        """Fraction of coverage cells holding at least one corner."""
        return float(np.mean(self.coverage > 0))

    def advice(self) -> list[str]:
        """What to do about poor quality (empty when the calibration is good)."""
        out = []
        if self.rms > GOOD_RMS_PX:
            out.append(
                f"RMS reprojection error {self.rms:.3f} px > {GOOD_RMS_PX} px: recapture with a "
                "sharper board (focus, shorter exposure, flatter print)"
            )
        if self.holdout_rms is not None and self.holdout_rms > GOOD_HOLDOUT_RATIO * self.rms:
            out.append(
                f"held-out error {self.holdout_rms:.3f} px is {self.holdout_rms / self.rms:.1f}x "
                "the training error: add more, more varied board views (tilt it)"
            )
        if self.coverage_fraction < 0.5:
            out.append(
                f"board corners cover {100 * self.coverage_fraction:.0f}% of the image: add "
                "views with the board near the edges and corners"
            )
        if len(self.used) < 8:
            out.append(f"only {len(self.used)} usable views: capture at least 10")
        return out

    def summary(self) -> dict:
        return {
            "rms_px": self.rms,
            "mean_px": self.mean_error,
            "p95_px": self.p95_error,
            "holdout_rms_px": self.holdout_rms,
            "views_used": len(self.used),
            "views_rejected": list(self.rejected),
            "coverage_fraction": self.coverage_fraction,
            "std": self.std_intrinsics,
        }


_STD_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


def pixel_views(camera: CameraModel | None, mask: np.ndarray) -> np.ndarray | None:
    """Unit directions (P, 3) from the object's pixels (``mask``) toward a calibrated camera
    (world); None without a camera."""
    if camera is None:
        return None
    rows, cols = np.nonzero(mask)
    uv = np.stack([cols, rows], axis=1).astype(float)  # OpenCV: integer coordinates = centres
    rays = camera.rays_camera(uv) @ camera.R  # camera -> world: R^T r, row-vector form
    return -rays / np.linalg.norm(rays, axis=1, keepdims=True)


def _calibrate(dets: Sequence[BoardDetection], size, flags, K0=None, d0=None):
    obj = [d.object_points.astype(np.float32).reshape(-1, 1, 3) for d in dets]
    img = [d.image_points.astype(np.float32).reshape(-1, 1, 2) for d in dets]
    K = np.eye(3) if K0 is None else K0.copy()
    dist = np.zeros(5) if d0 is None else d0.copy()
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    try:
        out = cv2.calibrateCameraExtended(obj, img, size, K, dist, flags=flags, criteria=criteria)
    except cv2.error as exc:
        raise CalibrationError(f"camera calibration: OpenCV failed ({exc.err})") from exc
    rms, K, dist, rvecs, tvecs, std_in, _std_ex, per_view = out
    return rms, K, dist.reshape(-1)[:5], rvecs, tvecs, std_in.reshape(-1), per_view.reshape(-1)


def _view_residuals(det: BoardDetection, rvec, tvec, K, dist) -> np.ndarray:
    proj, _ = cv2.projectPoints(det.object_points.reshape(-1, 1, 3), rvec, tvec, K, dist)
    return proj.reshape(-1, 2) - det.image_points


def calibrate_camera(
    detections: Sequence[BoardDetection | None],
    *,
    holdout_every: int = 4,
    outlier_factor: float = 3.0,
    outlier_floor_px: float = 0.5,
    grid: tuple[int, int] = (6, 8),
    flags: int = 0,
) -> CameraCalibration:
    """Intrinsics + distortion (k1, k2, p1, p2, k3) from board detections, one per view.

    Views with ``None`` (no board) are skipped. Outliers: a view whose RMS exceeds both
    ``outlier_factor`` x the median view RMS and ``outlier_floor_px`` is dropped and the
    calibration rerun, until none is left. Held-out error: every ``holdout_every``-th used view is
    left out of a second calibration and its corners reprojected (pose by solvePnP with the
    trained intrinsics); the reported camera uses all views. Raises CalibrationError with too
    few views.
    """
    idx = [i for i, d in enumerate(detections) if d is not None]
    if len(idx) < MIN_VIEWS:
        raise CalibrationError(
            f"camera calibration: the board was found in {len(idx)} of {len(detections)} views; "
            f"at least {MIN_VIEWS} are needed (10 or more recommended)"
        )
    sizes = {detections[i].image_size for i in idx}
    if len(sizes) != 1:
        raise CalibrationError(f"camera calibration: views have different sizes {sorted(sizes)}")
    size = sizes.pop()
    used = list(idx)
    rejected: list[int] = []
    while True:
        _, K, dist, rvecs, tvecs, std_in, per_view = _calibrate(
            [detections[i] for i in used], size, flags
        )
        limit = max(outlier_factor * float(np.median(per_view)), outlier_floor_px)
        worst = int(np.argmax(per_view))
        if per_view[worst] <= limit or len(used) <= MIN_VIEWS:
            break
        rejected.append(used.pop(worst))

    res = [_view_residuals(detections[i], rvecs[k], tvecs[k], K, dist) for k, i in enumerate(used)]
    allres = np.concatenate(res)
    errs = np.linalg.norm(allres, axis=1)
    pts = np.concatenate([detections[i].image_points for i in used])

    holdout_rms = None
    held: list[int] = []
    if holdout_every >= 2 and len(used) >= MIN_VIEWS + 2:
        held = used[holdout_every - 1 :: holdout_every]
        train = [i for i in used if i not in held]
        if len(train) >= MIN_VIEWS:
            _, Kh, dh, *_ = _calibrate([detections[i] for i in train], size, flags)
            sq = []
            for i in held:
                d = detections[i]
                ok, rv, tv = cv2.solvePnP(
                    d.object_points.reshape(-1, 1, 3), d.image_points.reshape(-1, 1, 2), Kh, dh
                )
                if ok:
                    sq.append(np.sum(_view_residuals(d, rv, tv, Kh, dh) ** 2, axis=1))
            if sq:
                holdout_rms = float(np.sqrt(np.mean(np.concatenate(sq))))
        else:
            held = []

    gr, gc = grid
    cov = np.zeros(grid, int)
    r = np.clip((pts[:, 1] / size[1] * gr).astype(int), 0, gr - 1)
    c = np.clip((pts[:, 0] / size[0] * gc).astype(int), 0, gc - 1)
    np.add.at(cov, (r, c), 1)

    return CameraCalibration(
        camera=CameraModel(K, dist, size),
        rms=float(np.sqrt(np.mean(errs**2))),
        mean_error=float(np.mean(errs)),
        p95_error=float(np.percentile(errs, 95)),
        per_view_rms=np.array([np.sqrt(np.mean(np.sum(e**2, axis=1))) for e in res]),
        used=tuple(used),
        rejected=tuple(sorted(rejected)),
        std_intrinsics={n: float(s) for n, s in zip(_STD_NAMES, std_in, strict=False)},
        holdout_rms=holdout_rms,
        holdout_views=tuple(held),
        coverage=cov,
        residuals=allres,
        points=pts,
        poses=tuple(
            (np.asarray(rv, float).reshape(3), np.asarray(tv, float).reshape(3))
            for rv, tv in zip(rvecs, tvecs, strict=True)
        ),
    )


def board_pose(
    detection: BoardDetection, camera: CameraModel
) -> tuple[np.ndarray, np.ndarray, float]:
    """Board -> camera pose (R (3, 3), t (3,) m) of one view with known intrinsics, and its RMS
    reprojection error (px)."""
    d = detection
    ok, rv, tv = cv2.solvePnP(
        d.object_points.reshape(-1, 1, 3),
        d.image_points.reshape(-1, 1, 2),
        camera.K,
        camera.dist,
        flags=cv2.SOLVEPNP_ITERATIVE,
    )
    if not ok:
        raise CalibrationError("board pose: solvePnP failed on this view")
    rv, tv = cv2.solvePnPRefineLM(
        d.object_points.reshape(-1, 1, 3),
        d.image_points.reshape(-1, 1, 2),
        camera.K,
        camera.dist,
        rv,
        tv,
    )
    res = _view_residuals(d, rv, tv, camera.K, camera.dist)
    R, _ = cv2.Rodrigues(rv)
    return R, tv.reshape(3), float(np.sqrt(np.mean(np.sum(res**2, axis=1))))


def detect_boards(
    images: Sequence[np.ndarray],
    board: BoardSpec = BoardSpec(),
    progress: Callable[[int], None] | None = None,
) -> list[BoardDetection | None]:
    """`detect_board` over many images; ``progress(i)`` is called after each."""
    out = []
    for i, im in enumerate(images):
        out.append(detect_board(im, board))
        if progress is not None:
            progress(i)
    return out


__all__ = [
    "BoardDetection",
    "BoardSpec",
    "CameraCalibration",
    "CameraModel",
    "board_pose",
    "calibrate_camera",
    "detect_board",
    "detect_boards",
    "pixel_views",
]

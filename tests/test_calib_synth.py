"""Synthetic frames for the calibration tests, independent of sim/ (exact geometry by ray casting).

Helpers: a ChArUco board seen through a distorted perspective camera, and chrome / diffuse balls
rendered per pixel with supersampling. Each helper is checked here against a closed form.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from calibrate import BoardSpec, CameraModel

BOARD = BoardSpec()
K_TRUE = np.array([[900.0, 0, 322.0], [0, 900.0, 238.0], [0, 0, 1]])
DIST_TRUE = np.array([-0.12, 0.08, 0.0005, -0.0003, 0.0])
SIZE = (640, 480)


def look_at(eye, target=(0, 0, 0), up=(0, 1, 0)):
    """World -> OpenCV camera pose (R, t) of a camera at ``eye`` looking at ``target``."""
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ eye


def camera(eye=(0.0, 0.0, 1.0), size=SIZE, K=K_TRUE, dist=DIST_TRUE):
    R, t = look_at(eye)
    return CameraModel(K, dist, size, R, t)


def pixel_grid(size, ss=1):
    """Sample positions (H, W, ss*ss, 2) of a ss x ss supersampling grid in every pixel."""
    w, h = size
    o = (np.arange(ss) + 0.5) / ss - 0.5
    ox, oy = np.meshgrid(o, o)
    u = np.arange(w)[None, :, None] + ox.reshape(-1)[None, None, :]
    v = np.arange(h)[:, None, None] + oy.reshape(-1)[None, None, :]
    u, v = np.broadcast_arrays(u, v)
    return np.stack([u, v], axis=-1)


_TEX = {}
_RAYS = {}


def camera_rays(cam: CameraModel, ss: int) -> np.ndarray:
    """Camera-frame unit rays (H*W*ss*ss, 3) of the supersampling grid, cached per camera."""
    key = (cam.K.tobytes(), cam.dist.tobytes(), cam.image_size, ss)
    if key not in _RAYS:
        _RAYS[key] = cam.rays_camera(pixel_grid(cam.image_size, ss).reshape(-1, 2))
    return _RAYS[key]


def board_texture(px_per_square=80):
    if px_per_square not in _TEX:
        cols, rows = BOARD.squares
        img = BOARD.charuco_board().generateImage(
            (cols * px_per_square, rows * px_per_square), marginSize=0, borderBits=1
        )
        _TEX[px_per_square] = img.astype(np.float32) / 255.0
    return _TEX[px_per_square]


def render_board(cam: CameraModel, R_bc, t_bc, *, ss=3, noise=0.0, rng=None, blur=0.0):
    """Linear image (H, W) of the board (pose board -> camera R_bc, t_bc) on a 0.05 background.

    The board frame has x along the columns, y along the rows, origin at a corner: OpenCV's
    ChArUco object points. Ray cast per sub-pixel through the distortion (cv2.undistortPoints).
    """
    w, h = cam.image_size
    d = camera_rays(cam, ss)
    n = R_bc[:, 2]
    s = (n @ t_bc) / (d @ n)
    X = s[:, None] * d
    B = (X - t_bc) @ R_bc  # board coordinates
    tex = board_texture()
    pps = tex.shape[1] / BOARD.squares[0]
    tx = B[:, 0] / BOARD.square_m * pps - 0.5
    ty = B[:, 1] / BOARD.square_m * pps - 0.5
    inside = (s > 0) & (tx >= 0) & (ty >= 0) & (tx <= tex.shape[1] - 1) & (ty <= tex.shape[0] - 1)
    val = np.full(len(d), 0.05, np.float32)
    val[inside] = map_coordinates(tex, [ty[inside], tx[inside]], order=1) * 0.9 + 0.05
    img = val.reshape(h, w, ss * ss).mean(axis=2)
    if blur > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    if noise > 0:
        rng = rng or np.random.default_rng(0)
        img = img + rng.normal(0, noise, img.shape)
    return img


def board_poses(n, seed=0, distance=0.75):
    """n varied board -> camera poses filling the image (tilts up to ~40 deg)."""
    rng = np.random.default_rng(seed)
    poses = []
    cols, rows = BOARD.squares
    centre = np.array([cols * BOARD.square_m / 2, rows * BOARD.square_m / 2, 0])
    for _ in range(n):
        ax = rng.uniform(-0.7, 0.7, 2)
        rv = np.array([ax[0], ax[1], rng.uniform(-0.4, 0.4)])
        R, _ = cv2.Rodrigues(rv)
        off = np.array([rng.uniform(-0.07, 0.07), rng.uniform(-0.05, 0.05), 0])
        t = np.array([0, 0, distance + rng.uniform(-0.1, 0.1)]) + off - R @ centre
        poses.append((R, t))
    return poses


def render_balls(cam: CameraModel, balls, shade, *, ss=3, background=0.0):
    """(H, W, 3) image of spheres: balls = [(centre_world (3,), radius m)], shade(k, P, n, v) ->
    (M, 3) radiance for ball k at surface points P (M, 3) with normals n and toward-camera v.

    Only the pixels in each ball's bounding box are ray cast (ss x ss sub-pixel rays, box filter;
    ``ss`` may be one rate per ball).
    """
    w, h = cam.image_size
    rates = [int(ss)] * len(balls) if np.ndim(ss) == 0 else [int(x) for x in ss]
    out = np.full((h, w, 3), background, float)
    boxes = []
    for c, r in balls:
        u, v = cam.project(np.asarray(c, float))
        rad = cam.K[0, 0] * r / np.linalg.norm(np.asarray(c, float) - cam.centre) * 1.3 + 4
        boxes.append(
            (
                max(0, int(v - rad)),
                min(h, int(v + rad) + 1),
                max(0, int(u - rad)),
                min(w, int(u + rad) + 1),
            )
        )
    for b, ss in zip(boxes, rates, strict=True):
        c0, c1 = b[2], b[3]
        g = pixel_grid((w, h), ss)[b[0] : b[1], c0:c1].reshape(-1, 2)
        d = cam.rays_world(g)
        O = cam.centre
        val = np.full((len(g), 3), background, float)
        best = np.full(len(g), np.inf)
        for k, (c, r) in enumerate(balls):
            oc = O - np.asarray(c, float)
            bb = d @ oc
            disc = bb**2 - (oc @ oc - r * r)
            s = -bb - np.sqrt(np.clip(disc, 0, None))
            sel = np.flatnonzero((disc > 0) & (s > 0) & (s < best))
            P = O + s[sel, None] * d[sel]
            n = (P - c) / r
            val[sel] = shade(k, P, n, -d[sel])
            best[sel] = s[sel]
        hit = np.isfinite(best).reshape(b[1] - b[0], c1 - c0, ss * ss).any(axis=2)
        blk = val.reshape(b[1] - b[0], c1 - c0, ss * ss, 3).mean(axis=2)
        region = out[b[0] : b[1], c0:c1]
        region[hit] = blk[hit]
    return out


def test_render_board_corners_match_projection():
    """The rendered board's detected corners sit where cv2.projectPoints puts them."""
    from calibrate import detect_board

    cam = camera()
    R, t = board_poses(1, seed=3)[0]
    img = render_board(cam, R, t)
    det = detect_board(img, BOARD)
    assert det is not None and len(det.ids) > 40
    rv, _ = cv2.Rodrigues(R)
    proj, _ = cv2.projectPoints(det.object_points, rv, t, cam.K, cam.dist)
    err = np.linalg.norm(proj.reshape(-1, 2) - det.image_points, axis=1)
    assert np.sqrt(np.mean(err**2)) < 0.1


def test_render_balls_centre_pixel_sees_ball_centre():
    cam = camera(dist=np.zeros(5))
    c = np.array([0.05, -0.02, 0.0])
    img = render_balls(cam, [(c, 0.03)], lambda k, P, n, v: np.ones((len(P), 3)), ss=1)
    u, v = cam.project(c)
    assert img[round(v), round(u), 0] == pytest.approx(1.0)
    assert img[0, 0, 0] == 0.0

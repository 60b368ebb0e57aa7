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


def render_balls(cam: CameraModel, balls, shade, *, ss=3, background=0.0, psf=0.0):
    """(H, W, 3) image of spheres: balls = [(centre_world (3,), radius m)], shade(k, P, n, v) ->
    (M, 3) radiance for ball k at surface points P (M, 3) with normals n and toward-camera v.

    Only the pixels in each ball's bounding box are ray cast (ss x ss sub-pixel rays, box filter;
    ``ss`` may be one rate per ball); ``psf`` > 0 blurs with a Gaussian of that sigma (px), the
    lens's point spread.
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
    if psf > 0:
        out = cv2.GaussianBlur(out, (0, 0), psf)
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


# ------------------------------------------------------------------ a whole synthetic bench
CHROME_C = np.array([-0.12, -0.04, 0.05])
DIFFUSE_C = np.array([0.12, -0.04, 0.05])
BALL_R = 0.03
OBJECT_R = 0.06
OBJECT_ALBEDO = 0.5
DIFFUSE_ALBEDO = 0.8
LED_SUBSET = (0, 3, 6, 9, 12, 15, 19, 22)
TURNTABLE_ANGLES = (-40.0, -20.0, 0.0, 20.0, 40.0)


def rotation_y(deg):
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def turntable_board_pose(cam: CameraModel, angle_deg, centre=(0.0, 0.0, 0.16)):
    """Board -> camera pose of a board standing on the turntable, facing the camera at 0 deg."""
    R0 = np.diag([1.0, -1.0, -1.0])  # board x -> +X, y -> -Y (down), z -> -Z
    cols, rows = BOARD.squares
    half = np.array([cols * BOARD.square_m / 2, rows * BOARD.square_m / 2, 0.0])
    Ry = rotation_y(angle_deg)
    R_bw = Ry @ R0
    origin = Ry @ np.asarray(centre, float) - R_bw @ half
    return cam.R @ R_bw, cam.R @ origin + cam.t


def _led_shade(L, intensity=1.0, led_r=0.02):
    def shade(k, P, n, v):
        if k == 0:  # chrome: the mirror ray hits the LED sphere
            d = 2 * np.sum(n * v, 1, keepdims=True) * n - v
            oc = P - L
            b = np.sum(d * oc, 1)
            hit = (b * b - (np.sum(oc * oc, 1) - led_r**2) > 0) & (b < 0)
            return np.where(hit, intensity / (np.pi * led_r**2), 0.0)[:, None] * np.ones(3)
        albedo = DIFFUSE_ALBEDO if k == 1 else OBJECT_ALBEDO
        to = L - P
        d2 = np.sum(to * to, 1)
        cos = np.clip(np.sum(n * to, 1) / np.sqrt(d2), 0, None)
        return (albedo / np.pi * intensity / d2 * cos)[:, None] * np.ones(3)

    return shade


_BENCH = {}


def synthetic_bench(env):
    """Frames of a small synthetic bench seen by `camera()`: 8 board views, one board on the
    turntable at 5 angles, 8 single-LED frames (default bench LEDs) and an environment frame
    (chrome ball mirroring ``env``). Cached per process. Returns a dict of lists of
    (entry, image) pairs ready for a session's processed/index.json."""
    key = id(env)
    if key in _BENCH:
        return _BENCH[key]
    from rig.config import load_config

    cam = camera()
    leds = np.asarray(load_config(None).lightstage.positions_m, float)
    balls = [(CHROME_C, BALL_R), (DIFFUSE_C, BALL_R), (np.zeros(3), OBJECT_R)]
    out = []
    for i, (R, t) in enumerate(board_poses(12, seed=1)):
        img = render_board(cam, R, t, ss=2, noise=0.003, rng=np.random.default_rng(i), blur=0.5)
        out.append(({"block": "camera", "angle_deg": 0.0, "lights": "all", "board_view": i,
                     "environment": False}, img))  # fmt: skip
    for a in TURNTABLE_ANGLES:
        R, t = turntable_board_pose(cam, a)
        img = render_board(cam, R, t, ss=2, noise=0.003, rng=np.random.default_rng(99), blur=0.5)
        out.append(({"block": "axis", "angle_deg": a, "lights": "all", "board_view": 12,
                     "environment": False}, img))  # fmt: skip
    for k in LED_SUBSET:
        img = render_balls(cam, balls, _led_shade(leds[k]), ss=(4, 2, 2), psf=0.6)
        out.append(({"block": "lights", "angle_deg": 0.0, "lights": f"led:{k}",
                     "board_view": None, "environment": False}, img))  # fmt: skip

    def env_shade(k, P, n, v):
        if k == 0:
            return env.lookup(2 * np.sum(n * v, 1, keepdims=True) * n - v)
        return np.full((len(P), 3), 0.5)

    img = render_balls(cam, balls, env_shade, ss=(3, 1, 1))
    out.append(({"block": "environment", "angle_deg": 0.0, "lights": "environment",
                 "board_view": None, "environment": True}, img))  # fmt: skip
    _BENCH[key] = (cam, leds, out)
    return _BENCH[key]


def write_session(sessions_dir, name, frames):
    """A session whose processed/index.json lists the given (entry, image) pairs."""
    import json

    from capture.exr import write_exr
    from capture.session import open_session

    groups = {}
    with open_session(sessions_dir, name, create=True) as s:
        for i, (entry, img) in enumerate(frames):
            g = f"{entry['block']}-{i:02d}"
            rel = f"processed/{g}.exr"
            write_exr(s.path / rel, np.asarray(img, np.float32))
            s.record_file(rel, group=g, what="hdr")
            groups[g] = {**entry, "file": rel}
        s.commit_file("processed/index.json", json.dumps({"groups": groups}).encode())
    return groups


def sphere_pixels_normals(cam: CameraModel, centre, radius, mask):
    """(rows, cols, normals (N, 3)) of the masked pixels' centres on a sphere, by ray casting."""
    rows, cols = np.nonzero(mask)
    d = cam.rays_world(np.column_stack([cols, rows]).astype(float))
    oc = cam.centre - np.asarray(centre, float)
    b = d @ oc
    disc = b * b - (oc @ oc - radius**2)
    ok = disc > 0
    s = -b[ok] - np.sqrt(disc[ok])
    n = (cam.centre + s[:, None] * d[ok] - centre) / radius
    return rows[ok], cols[ok], n

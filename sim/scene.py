"""The simulated scene: a perspective camera, the object on the turntable, probes, board, LEDs.

`SimScene` is frozen data (loaded from TOML with `load_scene`; the embedded default is
``sim/defaults/scene.toml``); the geometry it describes is exposed as small primitives
(`Ellipsoid`, `BoardPlane`) with vectorised ray intersection, used by `sim.camera.SimCamera`.

Frames and units: world frame of DESIGN.md (+Y up, the camera on +Z looking toward -Z), metres,
degrees in the file and in public names ending in ``_deg``. The camera follows OpenCV: pose
world -> camera ``x_c = R x_w + t`` with the camera's x right, y down, z forward; intrinsics K and
distortion (k1, k2, p1, p2, k3). The turntable turns the object about +Y through the origin,
right-handed: a point x goes to ``R_y(angle) x`` with ``R_y = [[c, 0, s], [0, 1, 0], [-s, 0, c]]``.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Any

import cv2
import numpy as np
from scipy import ndimage
from scipy.spatial.transform import Rotation

from reconstruct.brdf import make_brdf
from rig.config import load_config
from rig.errors import ConfigError

SHAPES = ("sphere", "ellipsoid")
#: albedo textures of the object (`SurfaceTexture`): none (homogeneous), longitude stripes,
#: patches (a product of sines in longitude and latitude)
PATTERNS = ("none", "stripes", "patches")
MOUNTS = ("world", "turntable")


def rowdot(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N,) a @ v for a (N, 3) and v (3,), written out: on millions of rows this is as fast as
    BLAS and never starts BLAS threads (which only add CPU on a busy 2-core machine)."""
    return a[..., 0] * v[0] + a[..., 1] * v[1] + a[..., 2] * v[2]


def rowmat(a: np.ndarray, m: np.ndarray) -> np.ndarray:
    """(N, 3) a @ m for a (N, 3) and m (3, 3), written out like `rowdot`."""
    return a[..., 0:1] * m[0] + a[..., 1:2] * m[1] + a[..., 2:3] * m[2]


def rotation_y(angle_deg: float) -> np.ndarray:
    """(3, 3) right-handed rotation about +Y by angle_deg (the turntable's)."""
    a = math.radians(angle_deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def look_at_pose(position, target, up) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV world -> camera pose (R (3, 3), t (3,)) of a camera at position looking at target."""
    c = np.asarray(position, dtype=float)
    z = np.asarray(target, dtype=float) - c
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=float))  # camera x right, y = z cross x down
    if np.linalg.norm(x) < 1e-9:
        raise ConfigError("scene: camera 'up' is parallel to the viewing direction")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    r = np.stack([x, y, z])
    return r, -r @ c


@dataclass(frozen=True, eq=False)
class PinholeCamera:
    """Perspective camera with OpenCV intrinsics K (3, 3), distortion (5,), pose R (3, 3), t (3,).

    Pixel coordinates follow OpenCV: (u, v) = (column, row), pixel centres at integers.
    """

    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray

    @property
    def position(self) -> np.ndarray:
        """(3,) camera centre in world coordinates (m)."""
        return -self.R.T @ self.t

    @property
    def rvec(self) -> np.ndarray:
        """(3,) Rodrigues vector of R (OpenCV)."""
        return cv2.Rodrigues(self.R)[0].reshape(3)

    def project(self, points: np.ndarray) -> np.ndarray:
        """(N, 2) distorted pixel coordinates of world points (N, 3), by cv2.projectPoints."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 1, 3)
        uv, _ = cv2.projectPoints(p, self.rvec, self.t, self.K, self.dist)
        return uv.reshape(-1, 2)

    def distort(self, xn: np.ndarray) -> np.ndarray:
        """(N, 2) distorted normalised coordinates of undistorted ones (N, 2): OpenCV's model
        with (k1, k2, p1, p2, k3), in numpy (cv2.projectPoints is ~10x slower on 10^6 points;
        tests check the two agree)."""
        k1, k2, p1, p2, k3 = self.dist
        x, y = xn[:, 0], xn[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.stack([xd, yd], axis=1)

    def pixel_rays(self, uv: np.ndarray) -> np.ndarray:
        """(N, 3) world unit ray directions through distorted pixel coordinates uv (N, 2).

        cv2.undistortPoints gives a first estimate; fixed-point steps against the forward model
        (`distort`) then make the inverse consistent with cv2.projectPoints to ~1e-9 px.
        """
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        if uv.shape[0] == 0:
            return np.zeros((0, 3))
        xn = cv2.undistortPoints(uv.reshape(-1, 1, 2), self.K, self.dist).reshape(-1, 2)
        target = (uv - self.K[:2, 2]) / np.array([self.K[0, 0], self.K[1, 1]])
        for _ in range(20):
            err = target - self.distort(xn)
            xn = xn + err
            if np.max(np.abs(err)) * self.K[0, 0] < 1e-10:
                break
        d_cam = np.concatenate([xn, np.ones((xn.shape[0], 1))], axis=1)
        d = d_cam @ self.R  # R^T d_cam, row-wise
        return d / np.linalg.norm(d, axis=1, keepdims=True)


@dataclass(frozen=True, eq=False)
class Ellipsoid:
    """An ellipsoid (a sphere when the semi-axes are equal): centre (3,), semi-axes (3,) in m,
    rotation (3, 3) whose columns are its axes in world coordinates."""

    center: np.ndarray
    semi_axes: np.ndarray
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))

    @property
    def bounding_radius(self) -> float:
        return float(np.max(self.semi_axes))

    def intersect(self, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """Nearest positive ray parameter t (N,) of rays origin (3,) or (N, 3) + t dirs (N, 3);
        inf where the ray misses (directions need not be unit; t is in their units)."""
        inv = 1.0 / self.semi_axes
        o = rowmat(np.asarray(origin, dtype=float) - self.center, self.rotation) * inv
        d = rowmat(np.asarray(dirs, dtype=float), self.rotation) * inv
        a = np.sum(d * d, axis=-1)
        b = np.sum(o * d, axis=-1)
        c = np.sum(o * o, axis=-1) - 1.0
        disc = b * b - a * c
        hit = disc >= 0.0
        sq = np.sqrt(np.where(hit, disc, 0.0))
        t0 = (-b - sq) / a
        t1 = (-b + sq) / a
        t = np.where(t0 > 1e-9, t0, t1)
        return np.where(hit & (t > 1e-9), t, np.inf)

    def normal(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) outward world unit normals at surface points (N, 3)."""
        q = rowmat(np.asarray(points, dtype=float) - self.center, self.rotation)
        g = rowmat(q / self.semi_axes**2, self.rotation.T)
        return g / np.linalg.norm(g, axis=-1, keepdims=True)


@dataclass(frozen=True, eq=False)
class BoardPlane:
    """A planar card: origin (3,) = the pattern's top-left corner, axes ex, ey (3,) (board x
    right, y down, world unit vectors), pattern size (w, h) m and a margin m around it."""

    origin: np.ndarray
    ex: np.ndarray
    ey: np.ndarray
    size: tuple[float, float]
    margin: float

    @property
    def normal(self) -> np.ndarray:
        """(3,) unit normal on the printed side (toward the viewer): ey cross ex."""
        n = np.cross(self.ey, self.ex)
        return n / np.linalg.norm(n)

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) board -> world rotation: columns ex, ey, ez = ex cross ey."""
        return np.stack([self.ex, self.ey, np.cross(self.ex, self.ey)], axis=1)

    def intersect(self, origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ray parameter t (N,) (inf for a miss) and board coordinates (N, 2) in m."""
        d = np.asarray(dirs, dtype=float)
        n = self.normal
        dn = rowdot(d, n)
        o = np.asarray(origin, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((self.origin - o) @ n) / dn
        p = o + t[:, None] * d
        rel = p - self.origin
        xy = np.stack([rowdot(rel, self.ex), rowdot(rel, self.ey)], axis=1)
        m = self.margin
        inside = (
            (np.abs(dn) > 1e-12)
            & (t > 1e-9)
            & (xy[:, 0] >= -m)
            & (xy[:, 0] <= self.size[0] + m)
            & (xy[:, 1] >= -m)
            & (xy[:, 1] <= self.size[1] + m)
        )
        return np.where(inside, t, np.inf), xy


@dataclass(frozen=True)
class BoardView:
    """One board pose: mount "world" or "turntable", pattern centre (m), xyz Euler angles (deg)."""

    mount: str
    center: tuple[float, float, float]
    rotation_deg: tuple[float, float, float]


@dataclass(frozen=True)
class BoardSpec:
    """The ChArUco board (OpenCV CharucoBoard(squares, square, marker, dictionary))."""

    squares: tuple[int, int] = (11, 8)
    square: float = 0.030
    marker: float = 0.022
    dictionary: str = "DICT_5X5_100"
    margin: float = 0.012
    white: float = 0.85
    black: float = 0.04
    texels_per_square: int = 128
    blur: float = 0.0005
    views: tuple[BoardView, ...] = ()

    @property
    def size(self) -> tuple[float, float]:
        """(width, height) of the pattern in m."""
        return (self.squares[0] * self.square, self.squares[1] * self.square)

    def opencv_board(self) -> cv2.aruco.CharucoBoard:
        """The cv2.aruco.CharucoBoard this card shows (for detection and object points)."""
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(self.squares, self.square, self.marker, d)

    def texture(self) -> tuple[np.ndarray, float]:
        """Albedo image (rows, cols) float of the printed card and its texels per metre.

        Texel (i, j) centre is at board (x, y) = ((j + 0.5 - M) / s, (i + 0.5 - M) / s) with s
        texels per metre and M = round(margin s) margin texels, i.e. board (0, 0) is the
        pattern's top-left corner. Blurred by a Gaussian of sigma ``blur`` m.
        """
        s = self.texels_per_square / self.square
        m = round(self.margin * s)
        w = self.squares[0] * self.texels_per_square + 2 * m
        h = self.squares[1] * self.texels_per_square + 2 * m
        img = self.opencv_board().generateImage((w, h), marginSize=m, borderBits=1)
        albedo = self.black + (self.white - self.black) * (img.astype(float) / 255.0)
        if self.blur > 0:  # print and lens blur (Gaussian sigma in m); also band-limits aliasing
            albedo = ndimage.gaussian_filter(albedo, self.blur * s, mode="nearest")
        return albedo, s

    def pose(self, view: int, angle_deg: float = 0.0) -> BoardPlane:
        """The card of board view `view` at turntable angle angle_deg."""
        if not 0 <= view < len(self.views):
            raise ConfigError(
                f"board: view {view!r} is not defined; valid views are 0..{len(self.views) - 1}"
            )
        v = self.views[view]
        facing = np.diag([1.0, -1.0, -1.0])  # board x -> +X, y -> -Y (down), z -> -Z
        rot = Rotation.from_euler("xyz", v.rotation_deg, degrees=True).as_matrix() @ facing
        center = np.asarray(v.center, dtype=float)
        if v.mount == "turntable":
            ry = rotation_y(angle_deg)
            rot = ry @ rot
            center = ry @ center
        half = np.array([self.size[0] / 2, self.size[1] / 2, 0.0])
        origin = center - rot @ half
        return BoardPlane(origin, rot[:, 0], rot[:, 1], self.size, self.margin)


@dataclass(frozen=True)
class SurfaceTexture:
    """The object's spatially varying material, over its surface parametrisation: the unit
    direction u of a surface point in the object's own frame (the ellipsoid's points divided by
    its semi-axes; it turns with the turntable), so a map is exact at any angle.

    Albedo (the base material's ``diffuse`` replaced per point): ``diffuse * (1 + amplitude *
    s(u))``, s = sin(frequency * longitude) for ``stripes``, sin(frequency * longitude) *
    sin(frequency * latitude) for ``patches`` (longitude atan2(u_x, u_z) about the object's y
    axis, latitude asin(u_y)). The inlay: the cap ``u . axis >= cos(half_angle)`` is the second
    material ``inlay`` (a reconstruct BRDF model, untextured) instead of the base."""

    pattern: str = "none"
    amplitude: float = 0.0
    frequency: float = 1.0
    inlay: Mapping[str, Any] | None = None
    inlay_axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    inlay_half_angle_deg: float = 0.0

    @property
    def textured(self) -> bool:
        return self.pattern != "none" or self.inlay is not None

    def albedo_factor(self, u: np.ndarray) -> np.ndarray:
        """(N,) factor on the base diffuse at object-frame unit directions u (N, 3)."""
        if self.pattern == "none":
            return np.ones(u.shape[0])
        lon = np.arctan2(u[:, 0], u[:, 2])
        s = np.sin(self.frequency * lon)
        if self.pattern == "patches":
            s = s * np.sin(self.frequency * np.arcsin(np.clip(u[:, 1], -1.0, 1.0)))
        return 1.0 + self.amplitude * s

    def region(self, u: np.ndarray) -> np.ndarray:
        """(N,) 1 on the inlay, 0 on the base material."""
        if self.inlay is None:
            return np.zeros(u.shape[0])
        a = np.asarray(self.inlay_axis, float)
        a = a / np.linalg.norm(a)
        return (rowdot(u, a) >= math.cos(math.radians(self.inlay_half_angle_deg))).astype(float)


@dataclass(frozen=True)
class SimScene:
    """Everything the simulated camera renders (frozen data; see sim/defaults/scene.toml)."""

    width: int
    height: int
    K: tuple[tuple[float, ...], ...]
    dist: tuple[float, ...]
    camera_position: tuple[float, float, float]
    camera_look_at: tuple[float, float, float]
    camera_up: tuple[float, float, float]
    shape: str
    radius: float
    semi_axes: tuple[float, float, float]
    tilt_deg: tuple[float, float, float]
    material: Mapping[str, Any]
    chrome_center: tuple[float, float, float]
    chrome_radius: float
    chrome_reflectance: float
    diffuse_center: tuple[float, float, float]
    diffuse_radius: float
    diffuse_albedo: tuple[float, float, float]
    led_positions: tuple[tuple[float, float, float], ...]
    led_radius: float
    led_intensity: float
    led_color: tuple[float, float, float]
    near_field: bool
    environment: Mapping[str, Any]
    background: float
    supersample_edge: int
    supersample_board: int
    supersample_chrome: int
    psf_sigma_px: float
    board: BoardSpec
    texture: SurfaceTexture = field(default_factory=SurfaceTexture)

    @cached_property
    def camera(self) -> PinholeCamera:
        r, t = look_at_pose(self.camera_position, self.camera_look_at, self.camera_up)
        return PinholeCamera(
            self.width, self.height, np.array(self.K, float), np.array(self.dist, float), r, t
        )

    def object_at(self, angle_deg: float) -> Ellipsoid:
        """The object at turntable angle angle_deg (deg)."""
        if self.shape == "sphere":
            return Ellipsoid(np.zeros(3), np.full(3, self.radius))
        tilt = Rotation.from_euler("xyz", self.tilt_deg, degrees=True).as_matrix()
        return Ellipsoid(np.zeros(3), np.array(self.semi_axes, float), rotation_y(angle_deg) @ tilt)

    def object_directions(self, points: np.ndarray, angle_deg: float) -> np.ndarray:
        """(N, 3) object-frame unit directions u of world surface points (N, 3) of the object at
        turntable angle angle_deg: the texture's parametrisation (`SurfaceTexture`)."""
        tilt = (np.eye(3) if self.shape == "sphere"
                else Rotation.from_euler("xyz", self.tilt_deg, degrees=True).as_matrix())  # fmt: skip
        axes = np.full(3, self.radius) if self.shape == "sphere" else np.array(self.semi_axes)
        q = rowmat(np.asarray(points, float), rotation_y(angle_deg) @ tilt) / axes
        return q / np.linalg.norm(q, axis=1, keepdims=True)

    def base_specular_brdf(self):
        """The base material without its diffuse term (the texture supplies the albedo)."""
        params = {k: v for k, v in self.material.items() if k != "model"}
        params["diffuse"] = (0.0, 0.0, 0.0)
        return make_brdf(self.material["model"], **params)

    def inlay_brdf(self):
        """The inlay's material (None without an inlay)."""
        if self.texture.inlay is None:
            return None
        params = {k: v for k, v in self.texture.inlay.items() if k != "model"}
        return make_brdf(self.texture.inlay["model"], **params)

    def albedo_at(self, points: np.ndarray, angle_deg: float) -> np.ndarray:
        """(N, 3) diffuse albedo at world surface points of the object (the inlay's own there)."""
        u = self.object_directions(points, angle_deg)
        base = np.asarray(self.material.get("diffuse", (0.0, 0.0, 0.0)), float)
        out = self.texture.albedo_factor(u)[:, None] * base
        if self.texture.inlay is not None:
            inlay = np.asarray(self.texture.inlay.get("diffuse", (0.0, 0.0, 0.0)), float)
            r = self.texture.region(u)[:, None]
            out = (1.0 - r) * out + r * inlay
        return out

    @cached_property
    def chrome_ball(self) -> Ellipsoid:
        return Ellipsoid(np.array(self.chrome_center, float), np.full(3, self.chrome_radius))

    @cached_property
    def diffuse_ball(self) -> Ellipsoid:
        return Ellipsoid(np.array(self.diffuse_center, float), np.full(3, self.diffuse_radius))

    @property
    def leds(self) -> np.ndarray:
        """(K, 3) LED positions (m, world)."""
        return np.array(self.led_positions, dtype=float).reshape(-1, 3)

    @property
    def led_radiance(self) -> float:
        """Radiance of an LED sphere at level 1: intensity / (pi r^2)."""
        return self.led_intensity / (math.pi * self.led_radius**2)

    def brdf(self):
        """The object's material as a reconstruct BRDF model."""
        params = {k: v for k, v in self.material.items() if k != "model"}
        return make_brdf(self.material["model"], **params)


def _get(table: Mapping, key: str, kind, where: str, default=None, n: int | None = None):
    if key not in table:
        if default is None:
            raise ConfigError(f"scene: {where}.{key} is missing")
        return default
    value = table[key]
    try:
        if n is not None:
            if len(value) != n:
                raise ValueError
            out = tuple(kind(v) for v in value)
            if kind is float and not all(math.isfinite(v) for v in out):
                raise ValueError
            return out
        out = kind(value)
        if kind is float and not math.isfinite(out):
            raise ValueError
        return out
    except (TypeError, ValueError):
        what = f"{n} numbers" if n else kind.__name__
        raise ConfigError(
            f"scene: {where}.{key}={value!r} is not allowed; expected {what}"
        ) from None


def parse_scene(
    data: Mapping[str, Any], led_positions: np.ndarray, source: str = "<scene>"
) -> SimScene:
    """Validate a parsed scene TOML into a SimScene; LED positions (K, 3) m come from the bench."""
    try:
        cam = data["camera"]
        obj = data["object"]
        chrome = data["chrome_ball"]
        diffuse = data["diffuse_ball"]
        leds = data["leds"]
        env = data["environment"]
        rnd = data.get("render", {})
        board = data["board"]
    except KeyError as exc:
        raise ConfigError(f"{source}: table [{exc.args[0]}] is missing") from None
    width = _get(cam, "width", int, "camera")
    height = _get(cam, "height", int, "camera")
    if width < 16 or height < 16 or width % 2 or height % 2:
        raise ConfigError(
            f"{source}: camera size {width}x{height} is not allowed; expected even sizes >= 16"
        )
    fx, fy = _get(cam, "fx", float, "camera"), _get(cam, "fy", float, "camera")
    cx, cy = _get(cam, "cx", float, "camera"), _get(cam, "cy", float, "camera")
    if fx <= 0 or fy <= 0:
        raise ConfigError(f"{source}: camera focal lengths must be positive, got {fx}, {fy} px")
    shape = _get(obj, "shape", str, "object")
    if shape not in SHAPES:
        raise ConfigError(
            f"{source}: object shape {shape!r} is not known; valid: {', '.join(SHAPES)}"
        )
    material = dict(obj.get("material", {}))
    if "model" not in material:
        raise ConfigError(f"{source}: object.material.model is missing")
    views = []
    for i, v in enumerate(board.get("views", [])):
        mount = v.get("mount", "world")
        if mount not in MOUNTS:
            raise ConfigError(
                f"{source}: board.views[{i}].mount {mount!r} is not known; valid: {', '.join(MOUNTS)}"
            )
        views.append(
            BoardView(
                mount,
                _get(v, "center", float, f"board.views[{i}]", n=3),
                _get(v, "rotation_deg", float, f"board.views[{i}]", (0.0, 0.0, 0.0), n=3),
            )
        )
    squares = _get(board, "squares", int, "board", (11, 8), n=2)
    spec = BoardSpec(
        squares=squares,
        square=_get(board, "square", float, "board", 0.030),
        marker=_get(board, "marker", float, "board", 0.022),
        dictionary=_get(board, "dictionary", str, "board", "DICT_5X5_100"),
        margin=_get(board, "margin", float, "board", 0.012),
        white=_get(board, "white", float, "board", 0.85),
        black=_get(board, "black", float, "board", 0.04),
        texels_per_square=_get(board, "texels_per_square", int, "board", 128),
        blur=_get(board, "blur", float, "board", 0.0005),
        views=tuple(views),
    )
    if not hasattr(cv2.aruco, spec.dictionary):
        raise ConfigError(
            f"{source}: board.dictionary {spec.dictionary!r} is not an OpenCV dictionary"
        )
    texture = _parse_texture(obj, source)
    pos = np.asarray(led_positions, dtype=float).reshape(-1, 3)
    scene = SimScene(
        width=width,
        height=height,
        K=((fx, 0.0, cx), (0.0, fy, cy), (0.0, 0.0, 1.0)),
        dist=_get(cam, "dist", float, "camera", n=5),
        camera_position=_get(cam, "position", float, "camera", n=3),
        camera_look_at=_get(cam, "look_at", float, "camera", (0.0, 0.0, 0.0), n=3),
        camera_up=_get(cam, "up", float, "camera", (0.0, 1.0, 0.0), n=3),
        shape=shape,
        radius=_get(obj, "radius", float, "object", 0.09),
        semi_axes=_get(obj, "semi_axes", float, "object", (0.1, 0.075, 0.065), n=3),
        tilt_deg=_get(obj, "tilt_deg", float, "object", (0.0, 0.0, 0.0), n=3),
        material=MappingProxyType(material),
        chrome_center=_get(chrome, "center", float, "chrome_ball", n=3),
        chrome_radius=_get(chrome, "radius", float, "chrome_ball"),
        chrome_reflectance=_get(chrome, "reflectance", float, "chrome_ball", 1.0),
        diffuse_center=_get(diffuse, "center", float, "diffuse_ball", n=3),
        diffuse_radius=_get(diffuse, "radius", float, "diffuse_ball"),
        diffuse_albedo=_get(diffuse, "albedo", float, "diffuse_ball", n=3),
        led_positions=tuple(tuple(float(x) for x in p) for p in pos),
        led_radius=_get(leds, "radius", float, "leds", 0.015),
        led_intensity=_get(leds, "intensity", float, "leds", 1.0),
        led_color=_get(leds, "color", float, "leds", (1.0, 1.0, 1.0), n=3),
        near_field=bool(leds.get("near_field", True)),
        environment=MappingProxyType(dict(env)),
        background=_get(rnd, "background", float, "render", 0.0),
        supersample_edge=_get(rnd, "supersample_edge", int, "render", 4),
        supersample_board=_get(rnd, "supersample_board", int, "render", 2),
        supersample_chrome=_get(rnd, "supersample_chrome", int, "render", 8),
        psf_sigma_px=_get(rnd, "psf_sigma_px", float, "render", 0.6),
        board=spec,
        texture=texture,
    )
    for name in ("radius", "chrome_radius", "diffuse_radius", "led_radius"):
        if getattr(scene, name) <= 0:
            raise ConfigError(f"{source}: {name} must be a positive length in m")
    if not 0.0 <= scene.psf_sigma_px <= 10.0:
        raise ConfigError(f"{source}: render.psf_sigma_px must be in [0, 10] px")
    for name in ("supersample_edge", "supersample_board", "supersample_chrome"):
        if not 1 <= getattr(scene, name) <= 32:
            raise ConfigError(f"{source}: render.{name} must be an integer in [1, 32]")
    scene.brdf()  # validates the material now, with reconstruct's error listing valid models
    if texture.textured:
        scene.base_specular_brdf()
        scene.inlay_brdf()
    return scene


def _parse_texture(obj: Mapping, source: str) -> SurfaceTexture:
    """[object.texture] and [object.inlay] of a scene TOML (both optional: homogeneous)."""
    tex = obj.get("texture", {})
    pattern = _get(tex, "pattern", str, "object.texture", "none")
    if pattern not in PATTERNS:
        raise ConfigError(
            f"{source}: object.texture.pattern {pattern!r} is not known; valid: "
            + ", ".join(PATTERNS)
        )
    amplitude = _get(tex, "amplitude", float, "object.texture", 0.3)
    if not 0.0 <= amplitude < 1.0:
        raise ConfigError(
            f"{source}: object.texture.amplitude={amplitude} is not allowed; expected [0, 1) "
            "(the albedo must stay positive)"
        )
    frequency = _get(tex, "frequency", float, "object.texture", 3.0)
    if frequency <= 0:
        raise ConfigError(f"{source}: object.texture.frequency must be > 0 (cycles per turn)")
    inlay = obj.get("inlay")
    axis, half = (0.0, 0.0, 1.0), 0.0
    if inlay is not None:
        inlay = dict(inlay)
        axis = _get(inlay, "axis", float, "object.inlay", (0.0, 0.0, 1.0), n=3)
        half = _get(inlay, "half_angle_deg", float, "object.inlay", 25.0)
        if not 0.0 < half < 180.0 or np.linalg.norm(axis) == 0:
            raise ConfigError(
                f"{source}: object.inlay needs a non-zero axis and half_angle_deg in (0, 180)"
            )
        inlay.pop("axis", None)
        inlay.pop("half_angle_deg", None)
        if "model" not in inlay:
            raise ConfigError(f"{source}: object.inlay.model is missing (a reconstruct BRDF model)")
        inlay = MappingProxyType(inlay)
    return SurfaceTexture(pattern, amplitude if pattern != "none" else 0.0, frequency, inlay,
                          axis, half)  # fmt: skip


def load_scene(path: str | Path | None = None, led_positions: np.ndarray | None = None) -> SimScene:
    """Read a scene TOML (None: the embedded default). LED positions (K, 3) m default to the
    default bench's (rig.config.load_config(None).lightstage.led_positions)."""
    if led_positions is None:
        led_positions = load_config(None).lightstage.led_positions
    if path is None:
        text = resources.files("sim").joinpath("defaults/scene.toml").read_text(encoding="utf-8")
        source = "<default scene>"
    else:
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"{p}: cannot read the scene file ({exc.strerror})") from None
        source = str(p)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML ({exc})") from None
    return parse_scene(data, led_positions, source)


__all__ = [
    "BoardPlane",
    "BoardSpec",
    "BoardView",
    "Ellipsoid",
    "PinholeCamera",
    "SimScene",
    "SurfaceTexture",
    "load_scene",
    "look_at_pose",
    "parse_scene",
    "rotation_y",
]

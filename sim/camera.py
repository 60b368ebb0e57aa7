"""The simulated camera: ray-casts the scene state, shades it with reconstruct's BRDFs, and
exposes it through the sensor model into real DNG files.

`SimCamera(scene, state, sensor=SensorModel(), seed=0)` satisfies `rig.devices.roles.Camera`. ``state`` is
anything with ``angle_deg`` (turntable, deg), ``levels`` (K,) LED levels in [0, 1],
``environment_on`` (bool) and ``board_view`` (int | None); it is read at every exposure.

Rendering (`radiance`): one ray per pixel centre through the distorted pinhole camera (pixel ->
cv2.undistortPoints, refined against cv2.projectPoints), nearest hit among the object, the two
balls, the board and the LED spheres. Pixels on silhouettes, on the board and on the chrome ball
are supersampled (s x s stratified sub-pixel rays, box filter; rates in the scene's [render]
table), the rest are shaded once; the image is then blurred by the lens's Gaussian point-spread
function (``psf_sigma_px``), so sub-pixel features (LED highlights, board corners) have
sub-pixel centroids as on a real camera. Shading:

- object / diffuse ball / board: the BRDF (reconstruct.brdf; Lambert for the ball and the board's
  printed albedo) under every lit LED as a point light at its position (direction from the
  surface point, irradiance intensity x level / r^2; or distant from the origin when the scene's
  ``near_field`` is false), plus, when the environment is on, the environment by quadrature
  (reconstruct.render.render). No cast shadows and no
  interreflection (the object is convex; probes do not shadow each other). The environment's
  brightest texels are point lights at full resolution, the rest a downsampled map
  (`shading_lighting`).
- chrome ball: mirror reflection; the reflected ray sees an LED sphere (radiance intensity /
  (pi r^2) x level) or the full-resolution environment (or the background when it is off).
- LED spheres seen directly: their radiance; background: the environment or ``background``.

Geometry (hits, sample sets, chrome reflections) is cached per (turntable angle, board view) and
the environment shading per geometry; the last radiance image is cached per state, so exposure
brackets cost only the sensor and the DNG writer.
"""

from __future__ import annotations

import json
import math
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage

from capture.exr import write_exr
from reconstruct.brdf import Lambert
from reconstruct.envmap import Environment, PointLights
from reconstruct.frames import tangent_frame, to_local
from reconstruct.render import render
from rig.devices.roles import Exposure
from rig.errors import ConfigError, InputError
from sim.dng import write_dng
from sim.environments import make_environment
from sim.scene import Ellipsoid, SimScene, rowdot, rowmat
from sim.sensor import SensorModel

#: the RGB space of everything the scene renders (materials, environments, LED colours), before
#: the sensor: linear sRGB / Rec.709 primaries, D65 white (`reconstruct.colourspace`); recorded
#: in the ground truth next to the material
SCENE_SPACE = "linear-sRGB"

#: target ids in hit maps and masks
BACKGROUND, OBJECT, CHROME, DIFFUSE, BOARD, LED0 = 0, 1, 2, 3, 4, 5
TARGETS = {
    "background": BACKGROUND,
    "object": OBJECT,
    "chrome_ball": CHROME,
    "diffuse_ball": DIFFUSE,
    "board": BOARD,
}


@dataclass(frozen=True)
class SceneState:
    """A snapshot of what the bench is doing (also a handy stand-in state for tests)."""

    angle_deg: float = 0.0
    levels: tuple[float, ...] = ()
    environment_on: bool = False
    board_view: int | None = None


def snapshot(state: Any, n_leds: int) -> SceneState:
    """Read a live state object (angle_deg, levels, environment_on, board_view) into a
    validated SceneState with exactly n_leds levels."""
    try:
        angle = float(state.angle_deg)
        levels = np.asarray(state.levels, dtype=float).reshape(-1)
    except (AttributeError, TypeError, ValueError) as exc:
        raise InputError(
            f"sim camera: the bench state cannot be read ({exc}); it needs angle_deg and levels"
        ) from None
    if levels.size == 0:
        levels = np.zeros(n_leds)
    if levels.size != n_leds or not np.all(np.isfinite(levels)) or np.any(levels < 0):
        raise InputError(
            f"sim camera: LED levels of shape {levels.shape} are not allowed; "
            f"expected {n_leds} values >= 0"
        )
    view = getattr(state, "board_view", None)
    return SceneState(
        angle_deg=angle,
        levels=tuple(float(v) for v in levels),
        environment_on=bool(getattr(state, "environment_on", False)),
        board_view=None if view is None else int(view),
    )


@dataclass(frozen=True, eq=False)
class _Samples:
    """Sub-pixel samples of one geometry, compact: what shading needs and nothing per sample
    that is only needed per pixel."""

    pix: np.ndarray  # (N,) int32 flat pixel index of each sample
    w: np.ndarray  # (N,) box-filter weight 1 / s^2
    tid: np.ndarray  # (N,) int8 target id
    # {target: (sample indices (M,), sample -> representative (M,), representative points,
    # normals and view directions (R, 3))} for the object, the diffuse ball and the board:
    # smooth shading (LEDs, environment) is computed once per (pixel, target) at the pixel's
    # sample on that target nearest its centre and shared by its other samples; coverage and
    # texture stay per sample
    reps: dict
    board_albedo: np.ndarray | None  # (M,) float32 printed albedo of reps[BOARD]'s samples
    board_normal: np.ndarray | None  # (3,) board normal toward the viewer, if shown
    chrome_idx: np.ndarray  # (C,) samples on the chrome ball
    chrome_led: np.ndarray  # (C,) int16 LED hit by their reflection, -1 if none
    chrome_dirs: np.ndarray  # (C, 3) float32 reflected directions
    bg_idx: np.ndarray  # (B,) samples that hit nothing
    bg_dirs: np.ndarray  # (B, 3) float32 their ray directions
    led_idx: dict  # {k: samples that see LED k's sphere directly}
    center_id: np.ndarray  # (H, W) target id at pixel centres
    # samples of the chrome ball's rate binned on a sub-pixel grid (see _fine_grid), or None
    fine: dict | None


class SimCamera:
    """A camera that renders the simulated scene (see the module docstring)."""

    def __init__(
        self,
        scene: SimScene,
        state: Any,
        sensor: SensorModel | None = None,
        seed: int = 0,
        environment: Environment | None = None,
    ):
        self.scene = scene
        self.state = state
        self.sensor = sensor if sensor is not None else SensorModel()
        self.seed = int(seed)
        self.exposures = 0
        self._env = environment
        self._brdf = scene.brdf()
        # a textured object: base specular + per-point albedo, and the inlay's specular part
        self._textured = scene.texture.textured
        if self._textured:
            inlay = scene.inlay_brdf()
            self._spec_brdfs = (
                scene.base_specular_brdf(),
                None if inlay is None else _without_diffuse(inlay),
            )
        self._ball_brdf = Lambert(albedo=scene.diffuse_albedo)
        self._geometry: OrderedDict[tuple, _Samples] = OrderedDict()
        self._env_shading: OrderedDict[tuple, np.ndarray] = OrderedDict()
        self._last: tuple[SceneState, np.ndarray] | None = None
        self._texture: tuple[np.ndarray, float] | None = None
        self._shading: tuple[Environment, PointLights | None] | None = None
        self._static_centres: tuple | None = None  # centre hits of the probes and LEDs
        self._static_sub: dict[int, tuple] = {}  # rate -> (sorted pixels, their sub-samples)
        self._closed = False

    # ------------------------------------------------------------------ environment
    @property
    def environment(self) -> Environment:
        """The full-resolution environment (what the chrome ball and the background show)."""
        if self._env is None:
            spec = self.scene.environment

            env = make_environment(
                str(spec.get("name", "sunny")),
                height=int(spec.get("height", 128)),
                seed=int(spec.get("seed", 0)),
            )
            scale = float(spec.get("scale", 1.0))
            self._env = env if scale == 1.0 else Environment(env.radiance * scale)
        return self._env

    @property
    def shading_lighting(self) -> tuple[Environment, PointLights | None]:
        """The environment split for quadrature: its ``render_lights`` brightest texels (by
        L dw, at full resolution) as point lights, and the rest downsampled (energy-preserving)
        to ``render_height``. Together they hold the map's power exactly; on the default glossy
        sphere under the presets this errs by < 1% (95th percentile) against the full 128-row
        map, where the plain 16-row map errs by up to 12%."""
        if self._shading is None:
            spec = self.scene.environment
            h = int(spec.get("render_height", 16))
            k = int(spec.get("render_lights", 512))
            env = self.environment
            lights = None
            if k > 0:
                power = env.weighted.mean(axis=1)
                idx = np.argsort(power)[::-1][: min(k, power.size)]
                idx = idx[power[idx] > 0]
                if idx.size:
                    lights = PointLights(env.directions[idx], env.weighted[idx])
                    rest = env.radiance.reshape(-1, env.radiance.shape[2]).copy()
                    rest[idx] = 0.0
                    env = Environment(rest.reshape(env.radiance.shape))
            self._shading = (env.downsample(min(h, env.height)), lights)
        return self._shading

    # ------------------------------------------------------------------ role: Camera
    def expose(self, exposure_s: float, dest: str | Path) -> Exposure:
        """Render the current state, expose it for exposure_s seconds, write a DNG to dest."""
        if self._closed:
            raise InputError("sim camera: expose() after close()")
        try:
            t = float(exposure_s)
        except (TypeError, ValueError):
            t = math.nan
        if not (math.isfinite(t) and 0 < t <= 3600):
            raise ConfigError(
                f"sim camera: exposure {exposure_s!r} s is not allowed; expected (0, 3600] s"
            )
        st = snapshot(self.state, len(self.scene.led_positions))
        rad = self.radiance(st)
        rng = np.random.default_rng([self.seed, self.exposures])
        self.exposures += 1
        mosaic = self.sensor.expose_to_raw(rad, t, rng)
        meta = {
            "angle_deg": st.angle_deg,
            "levels": list(st.levels),
            "environment_on": st.environment_on,
            "board_view": st.board_view,
            "exposure_s": t,
            "seed": self.seed,
            "frame_index": self.exposures - 1,
        }
        s = self.sensor
        path = write_dng(
            dest,
            mosaic,
            black_level=s.black_level,
            white_level=s.white_level,
            color_matrix=np.asarray(s.color_matrix),
            as_shot_neutral=s.as_shot_neutral,
            exposure_s=t,
            iso=s.iso,
            description=meta,
        )
        return Exposure(path=Path(path), exposure_s=t, gain=s.gain, metadata=meta)

    def close(self) -> None:
        self._closed = True
        self._geometry.clear()
        self._env_shading.clear()
        self._last = None

    # ------------------------------------------------------------------ rendering
    def radiance(self, state: Any | None = None) -> np.ndarray:
        """(H, W, 3) float64 scene-linear radiance in linear sRGB primaries before the sensor."""
        st = state if isinstance(state, SceneState) else None
        if st is None:
            st = snapshot(self.state if state is None else state, len(self.scene.led_positions))
        if self._last is not None and self._last[0] == st:
            return self._last[1].copy()
        g = self._samples(st.angle_deg, st.board_view)
        values = self._shade(g, st)
        h, w = self.scene.height, self.scene.width
        sigma = self.scene.psf_sigma_px
        weights = g.w.copy()
        fine = g.fine
        if fine is not None:
            weights[fine["samples"]] = 0.0  # these go through the sub-pixel grid below
        img = np.zeros((h * w, 3))
        for c in range(3):
            img[:, c] = np.bincount(g.pix, weights=weights * values[:, c], minlength=h * w)
        img = img.reshape(h, w, 3)
        if sigma > 0:
            # the lens's Gaussian point-spread function on the pixel-integrated image (box then
            # Gaussian); sub-pixel detail (the chrome ball's highlights) is blurred on its
            # sub-pixel grid first so that its centroid is not quantised to pixel centres
            k = _pixel_psf(sigma)
            for axis in (0, 1):
                img = ndimage.correlate1d(img, k, axis=axis, mode="nearest")
            if fine is not None:
                img += _fine_image(
                    fine, values[fine["samples"]] * g.w[fine["samples"], None], h, w, sigma
                )
        self._last = (st, img)
        return img.copy()

    def _board_texture(self) -> tuple[np.ndarray, float]:
        if self._texture is None:
            self._texture = self.scene.board.texture()
        return self._texture

    def _targets(self, angle_deg: float, board_view: int | None):
        sc = self.scene
        prims = [
            (OBJECT, sc.object_at(angle_deg)),
            (CHROME, sc.chrome_ball),
            (DIFFUSE, sc.diffuse_ball),
        ]
        board = None if board_view is None else sc.board.pose(board_view, angle_deg)
        return prims, board

    def _visible_leds(self) -> list[int]:
        """LED spheres inside the camera's field of view (the others cannot be hit directly)."""
        cam = self.scene.camera
        corners = np.array(
            [[0, 0], [cam.width - 1, 0], [0, cam.height - 1], [cam.width - 1, cam.height - 1]],
            dtype=float,
        )
        axis = cam.R[2]
        cos_fov = float(np.min(cam.pixel_rays(corners) @ axis))
        half_fov = math.acos(np.clip(cos_fov, -1.0, 1.0))
        out = []
        for k, p in enumerate(self.scene.leds):
            d = p - cam.position
            dist = np.linalg.norm(d)
            if dist <= self.scene.led_radius:
                continue
            ang = math.acos(np.clip(d @ axis / dist, -1.0, 1.0))
            if ang - math.asin(min(1.0, self.scene.led_radius / dist)) < half_fov + 0.05:
                out.append(k)
        return out

    def _nearest(self, origin, dirs, prims, board, leds):
        """Nearest hit of camera rays (origin (3,), dirs (N, 3) unit): target id (N,), t (N,)
        and board coordinates (N, 2) (nan where the board is not hit). Each primitive is tested
        only on the rays inside the cone that bounds it."""
        n = dirs.shape[0]
        best = np.full(n, np.inf)
        tid = np.zeros(n, dtype=np.int64)
        xy = np.full((n, 2), np.nan)

        def update(ident, idx, t):
            closer = t < best[idx]
            best[idx[closer]] = t[closer]
            tid[idx[closer]] = ident

        spheres = [(ident, prim, prim.center, prim.bounding_radius) for ident, prim in prims]
        spheres += [
            (LED0 + k, _led_sphere(self.scene, k), self.scene.leds[k], self.scene.led_radius)
            for k in leds
        ]
        for ident, prim, c, r in spheres:
            idx = _cone(origin, dirs, c, r)
            if idx.size:
                update(ident, idx, prim.intersect(origin, dirs[idx]))
        if board is not None:
            half = np.array([board.size[0] / 2, board.size[1] / 2, 0.0])
            c = board.origin + board.rotation @ half
            r = float(np.linalg.norm(half[:2])) + board.margin * 1.5
            idx = _cone(origin, dirs, c, r)
            if idx.size:
                t, bxy = board.intersect(origin, dirs[idx])
                xy[idx] = bxy
                update(BOARD, idx, t)
        return tid, best, xy

    def _samples(self, angle_deg: float, board_view: int | None) -> _Samples:
        """The sample set of one geometry (cached per turntable angle and board view).

        Pixel centres are cast first (probes and visible LEDs once per camera, the object and
        the board per geometry); pixels on the board, the chrome ball or a silhouette then get
        s x s sub-pixel rays. Sub-pixel samples of pixels that the object and the board do not
        touch are cast against the fixed primitives only, once, and reused for every geometry.
        """
        key = (round(float(angle_deg), 9), board_view)
        if key in self._geometry:
            self._geometry.move_to_end(key)
            return self._geometry[key]
        sc = self.scene
        h, w = sc.height, sc.width
        origin = sc.camera.position
        prims, board = self._targets(angle_deg, board_view)
        static_prims = [p for p in prims if p[0] != OBJECT]
        dynamic_prims = [p for p in prims if p[0] == OBJECT]
        leds = self._visible_leds()
        centre_dirs = self._centre_rays()
        if self._static_centres is None:
            self._static_centres = self._nearest(origin, centre_dirs, static_prims, None, leds)
        tid_s, t_s, _ = self._static_centres
        tid_d, t_d, xy0 = self._nearest(origin, centre_dirs, dynamic_prims, board, [])
        nearer = t_d < t_s
        tid0 = np.where(nearer, tid_d, tid_s)
        t0 = np.where(nearer, t_d, t_s)
        idmap = tid0.reshape(h, w)
        base = np.ones((h, w), dtype=np.int64)
        base[idmap == BOARD] = sc.supersample_board
        base[idmap == CHROME] = sc.supersample_chrome
        rate = ndimage.maximum_filter(base, size=3, mode="nearest")
        edge = ndimage.maximum_filter(idmap, size=3, mode="nearest") != ndimage.minimum_filter(
            idmap, size=3, mode="nearest"
        )
        rate[edge] = np.maximum(rate[edge], sc.supersample_edge)
        rate = rate.ravel()
        # pixels whose sub-samples may see the object or the board
        touched = ndimage.binary_dilation((tid_d != BACKGROUND).reshape(h, w), iterations=2)
        touched = touched.ravel()
        one = np.flatnonzero(rate == 1)  # shaded once, at the centre ray already cast
        blocks = [
            self._finish(
                origin,
                centre_dirs[one],
                tid0[one],
                t0[one],
                xy0[one],
                one,
                np.ones(one.size),
                np.ones(one.size, np.int64),
                np.zeros(one.size, np.int64),
                prims,
                board,
            )
        ]
        for r in np.unique(rate[rate > 1]):
            sel = rate == r
            stat = np.flatnonzero(sel & ~touched)
            if stat.size:
                blocks.append(self._static_block(stat, int(r), static_prims, leds, prims))
            dyn = np.flatnonzero(sel & touched)
            if dyn.size:
                uv, pix, sub = _subpixel_grid(dyn, int(r), w)
                dirs = self._subpixel_rays(uv)
                tid, t, xy = self._nearest(origin, dirs, prims, board, leds)
                blocks.append(
                    self._finish(
                        origin,
                        dirs,
                        tid,
                        t,
                        xy,
                        pix,
                        np.full(pix.size, 1.0 / (r * r)),
                        np.full(pix.size, r),
                        sub,
                        prims,
                        board,
                    )
                )
        cat = {k: np.concatenate([bl[k] for bl in blocks]) for k in blocks[0]}
        tid = cat["tid"]
        pix = cat["pix"]
        fine = None
        if sc.psf_sigma_px > 0:
            samples = np.flatnonzero(cat["rate"] == sc.supersample_chrome)
            if samples.size and sc.supersample_chrome > 1:
                fine = _fine_grid(
                    pix[samples],
                    cat["sub"][samples],
                    samples,
                    sc.supersample_chrome,
                    w,
                    h,
                    sc.psf_sigma_px,
                )
        # distance of each sample from its pixel's centre (stratified s x s offsets)
        r_all = cat["rate"]
        sub_r, sub_c = np.divmod(cat["sub"], r_all)
        off2 = ((sub_r + 0.5) / r_all - 0.5) ** 2 + ((sub_c + 0.5) / r_all - 0.5) ** 2
        reps = {}
        board_albedo = None
        for ident in (OBJECT, DIFFUSE, BOARD):
            idx = np.flatnonzero(tid == ident)
            if idx.size:
                # representative: the pixel's sample on this target nearest the pixel centre
                idx = idx[np.lexsort((off2[idx], pix[idx]))]
                _, first, inverse = np.unique(pix[idx], return_index=True, return_inverse=True)
                rep = idx[first]
                reps[ident] = (
                    idx.astype(np.int32),
                    inverse.reshape(-1).astype(np.int32),
                    cat["points"][rep],
                    cat["normals"][rep],
                    -cat["dirs"][rep],
                )
                if ident == BOARD:
                    board_albedo = cat["board_albedo"][idx].astype(np.float32)
        chrome_idx = np.flatnonzero(tid == CHROME)
        bg_idx = np.flatnonzero(tid == BACKGROUND)
        led_idx = {int(k - LED0): np.flatnonzero(tid == k) for k in np.unique(tid[tid >= LED0])}
        g = _Samples(
            pix=pix.astype(np.int32),
            w=cat["w"],
            tid=tid.astype(np.int8),
            reps=reps,
            board_albedo=board_albedo,
            board_normal=None if board is None else board.normal,
            chrome_idx=chrome_idx,
            chrome_led=cat["chrome_led"][chrome_idx].astype(np.int16),
            chrome_dirs=cat["chrome_dirs"][chrome_idx].astype(np.float32),
            bg_idx=bg_idx,
            bg_dirs=cat["dirs"][bg_idx].astype(np.float32),
            led_idx=led_idx,
            center_id=idmap,
            fine=fine,
        )
        self._geometry[key] = g
        while len(self._geometry) > 3:
            self._geometry.popitem(last=False)
        return g

    def _static_block(self, pixels, r, static_prims, leds, prims) -> dict:
        """Sub-samples (rate r) of pixels that only the fixed primitives can reach, from (and
        into) a per-camera cache: per rate, sorted pixel indices and their samples in order."""
        n = r * r
        cached = self._static_sub.get(r)
        have = np.zeros(pixels.size, dtype=bool)
        if cached is not None:
            pos = np.searchsorted(cached[0], pixels)
            have = (pos < cached[0].size) & (
                cached[0][np.minimum(pos, cached[0].size - 1)] == pixels
            )
        missing = pixels[~have]
        if missing.size:
            origin = self.scene.camera.position
            uv, pix, sub = _subpixel_grid(missing, r, self.scene.width)
            dirs = self._subpixel_rays(uv)
            tid, t, xy = self._nearest(origin, dirs, static_prims, None, leds)
            block = self._finish(
                origin,
                dirs,
                tid,
                t,
                xy,
                pix,
                np.full(pix.size, 1.0 / n),
                np.full(pix.size, r),
                sub,
                prims,
                None,
            )
            if cached is not None:
                allpix = np.concatenate([cached[0], missing])
                block = {k: np.concatenate([cached[1][k], v]) for k, v in block.items()}
            else:
                allpix = missing
            order = np.argsort(allpix, kind="stable")
            take = (order[:, None] * n + np.arange(n)[None]).ravel()
            cached = (allpix[order], {k: v[take] for k, v in block.items()})
            self._static_sub[r] = cached
        pos = np.searchsorted(cached[0], pixels)
        take = (pos[:, None] * n + np.arange(n)[None]).ravel()
        return {k: v[take] for k, v in cached[1].items()}

    def _finish(self, origin, dirs, tid, t, xy, pix, wts, rate, sub, prims, board) -> dict:
        """Hit points, normals, board albedo and chrome reflections of a block of samples."""
        sc = self.scene
        hit = np.isfinite(t)
        points = np.full(dirs.shape, np.nan)
        points[hit] = origin + t[hit, None] * dirs[hit]
        normals = np.zeros_like(dirs)
        for ident, prim in prims:
            m = tid == ident
            if np.any(m):
                normals[m] = prim.normal(points[m])
        board_albedo = np.zeros(dirs.shape[0])
        m = tid == BOARD
        if board is not None and np.any(m):
            normals[m] = board.normal
            tex, s_per_m = self._board_texture()
            mm = round(sc.board.margin * s_per_m)
            col = xy[m, 0] * s_per_m + mm - 0.5  # texel centres at integers (BoardSpec.texture)
            row = xy[m, 1] * s_per_m + mm - 0.5
            board_albedo[m] = ndimage.map_coordinates(tex, [row, col], order=1, mode="nearest")
        chrome_led = np.full(dirs.shape[0], -1, dtype=np.int64)
        chrome_dirs = np.zeros_like(dirs)
        m = np.flatnonzero(tid == CHROME)
        if m.size:
            d = dirs[m]
            n = normals[m]
            r = d - 2.0 * np.sum(d * n, axis=1, keepdims=True) * n
            chrome_dirs[m] = r
            best = np.full(m.size, np.inf)
            ball_c = np.asarray(sc.chrome_center)
            for k in range(len(sc.led_positions)):
                u = sc.leds[k] - ball_c
                dist = np.linalg.norm(u)
                cone = (
                    math.asin(min(1.0, sc.led_radius / dist))
                    + math.asin(min(1.0, sc.chrome_radius / dist))
                    + 1e-3
                )
                sel = np.flatnonzero(rowdot(r, u / dist) > math.cos(min(cone, math.pi)))
                if sel.size == 0:
                    continue
                tk = _led_sphere(sc, k).intersect(points[m[sel]], r[sel])
                closer = tk < best[sel]
                best[sel[closer]] = tk[closer]
                chrome_led[m[sel[closer]]] = k
        return {
            "pix": pix,
            "w": wts,
            "dirs": dirs,
            "tid": tid,
            "points": points,
            "normals": normals,
            "board_albedo": board_albedo,
            "chrome_led": chrome_led,
            "chrome_dirs": chrome_dirs,
            "rate": rate,
            "sub": sub,
        }

    def _centre_rays(self) -> np.ndarray:
        """(H*W, 3) exact world rays through the pixel centres (computed once)."""
        if not hasattr(self, "_rays0"):
            h, w = self.scene.height, self.scene.width
            vv, uu = np.mgrid[-1 : h + 1, -1 : w + 1]  # one pixel of border for interpolation
            uv = np.stack([uu.ravel(), vv.ravel()], axis=1).astype(float)
            rays = self.scene.camera.pixel_rays(uv).reshape(h + 2, w + 2, 3)
            cam_dirs = rays @ self.scene.camera.R.T
            self._plane = cam_dirs[..., :2] / cam_dirs[..., 2:3]  # undistorted (x/z, y/z)
            self._rays0 = rays[1:-1, 1:-1].reshape(-1, 3).copy()
        return self._rays0

    def _subpixel_rays(self, uv: np.ndarray) -> np.ndarray:
        """(N, 3) world rays at sub-pixel coordinates uv (N, 2), by bilinear interpolation of the
        undistorted normalised coordinates of the pixel-centre grid (the map is smooth: the
        interpolation error is below 1e-4 px for the default distortion; see tests)."""
        self._centre_rays()
        plane = self._plane  # (H + 2, W + 2, 2), one pixel of border
        gh, gw = plane.shape[:2]
        # bilinear, as ndimage.map_coordinates(order=1, mode="nearest"), as four gathers
        row = np.clip(uv[:, 1] + 1.0, 0.0, gh - 1.0)
        col = np.clip(uv[:, 0] + 1.0, 0.0, gw - 1.0)
        r0 = np.minimum(row.astype(np.intp), gh - 2)
        c0 = np.minimum(col.astype(np.intp), gw - 2)
        fr = (row - r0)[:, None]
        fc = (col - c0)[:, None]
        flat = plane.reshape(-1, 2)
        i = r0 * gw + c0
        top = flat[i] + fc * (flat[i + 1] - flat[i])
        bottom = flat[i + gw] + fc * (flat[i + gw + 1] - flat[i + gw])
        xy = top + fr * (bottom - top)
        d_cam = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1)
        d = rowmat(d_cam, self.scene.camera.R)
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def _shade(self, g: _Samples, st: SceneState) -> np.ndarray:
        """(N, 3) radiance of every sample under the state's LEDs and environment."""
        sc = self.scene
        out = np.zeros((g.pix.size, 3))
        levels = np.asarray(st.levels)
        colour = np.asarray(sc.led_color)
        lit = np.flatnonzero(levels > 0)
        # smooth terms: once per (pixel, target) at a representative sample (see _Samples.reps)
        for ident, (idx, inverse, pts, nrm, views) in g.reps.items():
            if lit.size == 0:
                break
            val = np.zeros((pts.shape[0], 3))
            if ident == OBJECT:
                frames = tangent_frame(nrm)
                wo = to_local(frames, views)
                if self._textured:
                    albedo, region = self._surface(pts, st.angle_deg)
            for k in lit:
                wi, irr = _led_light(sc, sc.leds[k], pts)
                cos = np.clip(np.sum(wi * nrm, axis=1), 0.0, None)
                e = (irr * cos)[:, None] * (sc.led_intensity * levels[k] * colour)
                if ident == OBJECT and self._textured:
                    local = to_local(frames, wi)
                    rho = albedo / math.pi + (1.0 - region) * self._spec_brdfs[0].eval(local, wo)
                    if self._spec_brdfs[1] is not None:
                        rho += region * self._spec_brdfs[1].eval(local, wo)
                    val += rho * e
                elif ident == OBJECT:
                    val += self._brdf.eval(to_local(frames, wi), wo) * e
                elif ident == DIFFUSE:
                    val += np.asarray(sc.diffuse_albedo) / math.pi * e
                else:  # board: irradiance / pi, times the printed albedo per sample below
                    val += e / math.pi
            if ident == BOARD:
                out[idx] = val[inverse] * g.board_albedo[:, None]
            else:
                out[idx] = val[inverse]
        # LED spheres seen directly
        for k in lit:
            m = g.led_idx.get(int(k))
            if m is not None:
                out[m] += sc.led_radiance * levels[k] * colour
        # chrome ball: LED reflections per sample (they are sub-pixel)
        on = g.chrome_led >= 0
        out[g.chrome_idx[on]] += (
            sc.chrome_reflectance * sc.led_radiance * levels[g.chrome_led[on]][:, None] * colour
        )
        miss = g.chrome_idx[~on]
        if st.environment_on:
            env = self.environment
            out[miss] += sc.chrome_reflectance * env.lookup(g.chrome_dirs[~on].astype(float))
            out[g.bg_idx] += env.lookup(g.bg_dirs.astype(float))
            out += self._environment_shading(g, st)
        else:
            out[miss] += sc.chrome_reflectance * sc.background
            out[g.bg_idx] += sc.background
        return out

    def _environment_shading(self, g: _Samples, st: SceneState) -> np.ndarray:
        """(N, 3) environment contribution on the object, the diffuse ball and the board,
        by quadrature (reconstruct.render.render) over `shading_lighting`."""
        key = (round(float(st.angle_deg), 9), st.board_view)
        cached = self._env_shading.get(key)
        if cached is not None and cached.shape[0] == g.pix.size:
            return cached
        out = np.zeros((g.pix.size, 3))
        for lighting in self.shading_lighting:
            if lighting is None:
                continue
            for ident, (idx, inverse, _, nrm, views) in g.reps.items():
                if ident == BOARD:
                    if g.board_normal is None:
                        continue
                    cos = np.clip(lighting.directions @ g.board_normal, 0.0, None)
                    irradiance = (lighting.weighted * cos[:, None]).sum(axis=0)
                    out[idx] += (g.board_albedo / math.pi)[:, None] * irradiance
                    continue
                if ident == OBJECT and self._textured:
                    val = self._textured_render(g.reps[OBJECT][2], nrm, lighting, views, st)
                    out[idx] += val[inverse]
                    continue
                brdf = self._brdf if ident == OBJECT else self._ball_brdf
                val = render(brdf, nrm, lighting, views, dtype=np.float32)
                out[idx] += val[inverse]
        self._env_shading[key] = out
        while len(self._env_shading) > 2:
            self._env_shading.popitem(last=False)
        return out

    def _surface(self, points: np.ndarray, angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
        """Albedo (N, 3) and inlay indicator (N, 1) of the textured object at world points."""
        sc = self.scene
        u = sc.object_directions(points, angle_deg)
        return sc.albedo_at(points, angle_deg), sc.texture.region(u)[:, None]

    def _textured_render(self, points, nrm, lighting, views, st) -> np.ndarray:
        """The textured object under distant lighting: albedo x the Lambertian render plus each
        region's specular render (`reconstruct.render.render` of each component)."""
        albedo, region = self._surface(points, st.angle_deg)
        val = albedo * render(Lambert(albedo=(1.0, 1.0, 1.0)), nrm, lighting, views)
        val += (1.0 - region) * render(self._spec_brdfs[0], nrm, lighting, views)
        if self._spec_brdfs[1] is not None:
            val += region * render(self._spec_brdfs[1], nrm, lighting, views)
        return val

    # ------------------------------------------------------------------ ground truth
    def ground_truth(self, state: Any | None = None) -> dict[str, Any]:
        """What the frame of `state` shows, exactly: arrays and plain values (see write_truth).

        Keys: ``camera`` (K, dist, R, t, rvec, position, width, height), ``normals`` (H, W, 3)
        world unit normals of the object at pixel centres (0 outside), ``masks`` {target: (H, W)
        bool at pixel centres}, ``coverage`` {target: (H, W) fraction of the pixel's samples},
        ``views`` (H, W, 3) unit directions toward the camera, ``lights`` (positions (K, 3),
        directions/irradiance per unit level seen from the object centre and from the chrome ball
        centre, levels), ``object`` (rotation (3, 3), shape, material), ``chrome_ball`` /
        ``diffuse_ball`` (center, radius, ...), ``board`` (None or the pose: R board->world,
        origin, rvec/tvec board->camera, corner image points), ``state``.
        """
        st = (
            state
            if isinstance(state, SceneState)
            else snapshot(self.state if state is None else state, len(self.scene.led_positions))
        )
        sc = self.scene
        cam = sc.camera
        h, w = sc.height, sc.width
        g = self._samples(st.angle_deg, st.board_view)
        idmap = g.center_id
        obj = sc.object_at(st.angle_deg)
        dirs0 = self._centre_rays()
        t = obj.intersect(cam.position, dirs0)
        normals = np.zeros((h * w, 3))
        m = (idmap.ravel() == OBJECT) & np.isfinite(t)
        normals[m] = obj.normal(cam.position + t[m, None] * dirs0[m])
        albedo_map = np.zeros((h * w, 3))
        region_map = np.zeros(h * w)
        pts = cam.position + t[m, None] * dirs0[m]
        albedo_map[m] = sc.albedo_at(pts, st.angle_deg)
        region_map[m] = sc.texture.region(sc.object_directions(pts, st.angle_deg))
        masks = {name: idmap == ident for name, ident in TARGETS.items()}
        masks["leds"] = idmap >= LED0
        coverage = {}
        for name, ident in TARGETS.items():
            sel = g.tid == ident
            coverage[name] = np.bincount(g.pix[sel], weights=g.w[sel], minlength=h * w).reshape(
                h, w
            )
        truth: dict[str, Any] = {
            "state": {
                "angle_deg": st.angle_deg,
                "levels": list(st.levels),
                "environment_on": st.environment_on,
                "board_view": st.board_view,
            },
            "camera": camera_truth(sc),
            "normals": normals.reshape(h, w, 3),
            "albedo": albedo_map.reshape(h, w, 3),
            "region": region_map.reshape(h, w),
            "masks": masks,
            "coverage": coverage,
            "views": (-dirs0).reshape(h, w, 3),
            "lights": lights_truth(sc, np.asarray(st.levels)),
            "object": {
                "shape": sc.shape,
                "center": [0.0, 0.0, 0.0],
                "semi_axes": obj.semi_axes.tolist(),
                "rotation": obj.rotation.tolist(),
                "material": dict(sc.material),
                "colour_space": SCENE_SPACE,
                "turntable_axis": [0.0, 1.0, 0.0],
            },
            "chrome_ball": {
                "center": list(sc.chrome_center),
                "radius": sc.chrome_radius,
                "reflectance": sc.chrome_reflectance,
            },
            "diffuse_ball": {
                "center": list(sc.diffuse_center),
                "radius": sc.diffuse_radius,
                "albedo": list(sc.diffuse_albedo),
            },
            "board": None
            if st.board_view is None
            else board_truth(sc, st.board_view, st.angle_deg),
        }
        return truth

    def write_truth(self, directory: str | Path, angles_deg=(0.0,)) -> Path:
        """Write ``scene.json`` (camera, probes, LEDs, board poses, material, environment spec),
        ``environment.exr`` (the full map, linear) and ``normals-<angle>.exr`` per turntable angle
        (world normals, 0 outside the object) into directory; returns scene.json's path."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        sc = self.scene
        normals, maps = {}, {}
        for a in angles_deg:
            gt = self.ground_truth(
                SceneState(angle_deg=float(a), levels=(0.0,) * len(sc.led_positions))
            )
            name = f"normals-{float(a):.2f}deg.exr"
            write_exr(d / name, gt["normals"].astype(np.float32), {"angle_deg": repr(float(a))})
            normals[repr(float(a))] = name
            if sc.texture.textured:  # albedo (linear sRGB) and region maps at pixel centres
                meta = {"angle_deg": repr(float(a)), "rig:space": SCENE_SPACE}
                write_exr(d / f"albedo-{float(a):.2f}deg.exr", gt["albedo"].astype(np.float32),
                          meta)  # fmt: skip
                region = np.repeat(gt["region"][..., None], 3, axis=2).astype(np.float32)
                write_exr(d / f"region-{float(a):.2f}deg.exr", region, meta)
                maps[repr(float(a))] = {"albedo": f"albedo-{float(a):.2f}deg.exr",
                                        "region": f"region-{float(a):.2f}deg.exr"}  # fmt: skip
        env_file = None
        try:
            env = self.environment
        except ImportError:
            env = None
        if env is not None:
            write_exr(
                d / "environment.exr",
                env.radiance.astype(np.float32),
                {"scale": str(sc.environment.get("scale", 1.0))},
            )
            env_file = "environment.exr"
        views = []
        for k, v in enumerate(sc.board.views):
            views.append(
                {
                    "mount": v.mount,
                    "center": list(v.center),
                    "rotation_deg": list(v.rotation_deg),
                    "pose_at_0deg": board_truth(sc, k, 0.0),
                }
            )
        doc = {
            "camera": camera_truth(sc),
            "lights": lights_truth(sc, np.ones(len(sc.led_positions))),
            "object": {
                "shape": sc.shape,
                "radius": sc.radius,
                "semi_axes": list(sc.semi_axes),
                "tilt_deg": list(sc.tilt_deg),
                "material": dict(sc.material),
                "colour_space": SCENE_SPACE,
                "turntable_axis": [0.0, 1.0, 0.0],
                "turntable_origin": [0.0, 0.0, 0.0],
            },
            "chrome_ball": {
                "center": list(sc.chrome_center),
                "radius": sc.chrome_radius,
                "reflectance": sc.chrome_reflectance,
            },
            "diffuse_ball": {
                "center": list(sc.diffuse_center),
                "radius": sc.diffuse_radius,
                "albedo": list(sc.diffuse_albedo),
            },
            "board": {
                "squares": list(sc.board.squares),
                "square": sc.board.square,
                "marker": sc.board.marker,
                "dictionary": sc.board.dictionary,
                "views": views,
            },
            "environment": {**dict(sc.environment), "file": env_file},
            "sensor": sensor_truth(self.sensor),
            "normals": normals,
        }
        if sc.texture.textured:
            tx = sc.texture
            doc["object"]["texture"] = {
                "pattern": tx.pattern, "amplitude": tx.amplitude, "frequency": tx.frequency,
                "inlay": None if tx.inlay is None else dict(tx.inlay),
                "inlay_axis": list(tx.inlay_axis), "inlay_half_angle_deg": tx.inlay_half_angle_deg,
                "maps": maps, "maps_colour_space": SCENE_SPACE,
                "maps_grid": "camera pixel centres at each turntable angle; region 1 = inlay",
            }  # fmt: skip
        path = d / "scene.json"
        tmp = path.with_name(path.name + ".part")
        tmp.write_text(json.dumps(doc, indent=2, sort_keys=True), encoding="utf-8")
        tmp.replace(path)
        return path


def _without_diffuse(brdf):
    """The same analytic model with its diffuse term zeroed (textured shading adds its own)."""
    from dataclasses import replace

    return replace(brdf, diffuse=(0.0, 0.0, 0.0)) if hasattr(brdf, "diffuse") else brdf


def _pixel_psf(sigma: float) -> np.ndarray:
    """1-D taps of the lens PSF for pixel-integrated values: a Gaussian of sigma px convolved with
    the triangle (box x box) that a pixel's unknown sub-pixel content gets, so the pixel-grid path
    and the sub-pixel path (`_fine_image`) apply one PSF and agree exactly on smooth regions."""
    r = math.ceil(5.0 * sigma + 1.0)
    t = np.linspace(-1.0, 1.0, 401)
    tri = 1.0 - np.abs(t)
    d = np.arange(-r, r + 1, dtype=float)
    g = np.exp(-0.5 * ((d[:, None] - t[None, :]) / sigma) ** 2)
    k = (g * tri).sum(axis=1)
    return k / k.sum()


def _subpixel_grid(pixels: np.ndarray, s: int, w: int):
    """Stratified s x s sub-pixel coordinates (N s^2, 2) of flat pixel indices, their pixel
    index (N s^2,) and sub-sample index (row-major within the pixel)."""
    off = (np.arange(s) + 0.5) / s - 0.5
    oy, ox = np.meshgrid(off, off, indexing="ij")
    rows, cols = np.divmod(pixels, w)
    uv = np.stack(
        [(cols[:, None] + ox.ravel()[None]).ravel(), (rows[:, None] + oy.ravel()[None]).ravel()],
        axis=1,
    ).astype(float)
    return uv, np.repeat(pixels, s * s), np.tile(np.arange(s * s), pixels.size)


def _fine_grid(pix, sub, samples, s: int, w: int, h: int, sigma: float) -> dict:
    """Where samples (indices `samples`, pixel `pix`, sub-sample index `sub`, rate s) fall on an
    s-times finer grid over their bounding box, padded by the PSF's reach."""
    rows, cols = np.divmod(pix, w)
    pad = math.ceil(5.0 * sigma) + 2
    r0, r1 = max(rows.min() - pad, 0), min(rows.max() + pad + 1, h)
    c0, c1 = max(cols.min() - pad, 0), min(cols.max() + pad + 1, w)
    sub_r, sub_c = np.divmod(sub, s)
    fr = (rows - r0) * s + sub_r
    fc = (cols - c0) * s + sub_c
    shape = ((r1 - r0) * s, (c1 - c0) * s)
    kernel = _pixel_psf(sigma * s)  # the same construction as the pixel grid's, per fine cell
    return {
        "samples": samples,
        "flat": fr * shape[1] + fc,
        "shape": shape,
        "origin": (r0, c0),
        "rate": s,
        "rows_op": _blur_and_bin(shape[0], s, kernel),
        "cols_op": _blur_and_bin(shape[1], s, kernel),
    }


def _blur_and_bin(n_fine: int, s: int, kernel: np.ndarray) -> np.ndarray:
    """(n_fine // s, n_fine) matrix of one axis of `_fine_image`'s filter: correlate with
    ``kernel`` (odd length, zero outside the grid, as ``ndimage.correlate1d(mode="constant")``)
    and then sum each run of s fine cells into its pixel. Only the pixel outputs are formed, so
    applying it costs 1/s of filtering the fine grid and binning afterwards."""
    r = kernel.size // 2
    fine_out = np.arange(n_fine // s)[:, None] * s + np.arange(s)[None, :]  # (pixels, s)
    tap = np.arange(n_fine)[None, None, :] - fine_out[..., None] + r  # kernel index per input
    inside = (tap >= 0) & (tap < kernel.size)
    return np.where(inside, kernel[np.clip(tap, 0, kernel.size - 1)], 0.0).sum(axis=1)


def _fine_image(fine: dict, contrib: np.ndarray, h: int, w: int, sigma: float) -> np.ndarray:
    """(H, W, 3) image of sub-pixel contributions (N, 3): Gaussian PSF of sigma px applied on
    the fine grid, then integrated over each pixel (box), i.e. the same box x Gaussian filter
    as the rest of the image without quantising positions to pixel centres. Per channel this is
    ``rows_op @ grid @ cols_op.T`` with the separable operators of `_blur_and_bin`."""
    s = fine["rate"]
    fh, fw = fine["shape"]
    out = np.zeros((h, w, 3))
    r0, c0 = fine["origin"]
    rows_op, cols_op = fine["rows_op"], fine["cols_op"]
    for c in range(3):
        grid = np.bincount(fine["flat"], weights=contrib[:, c], minlength=fh * fw)
        out[r0 : r0 + fh // s, c0 : c0 + fw // s, c] = rows_op @ grid.reshape(fh, fw) @ cols_op.T
    return out


def _cone(origin: np.ndarray, dirs: np.ndarray, center: np.ndarray, radius: float) -> np.ndarray:
    """Indices of unit rays from origin that may hit a sphere (center, radius)."""
    v = np.asarray(center, dtype=float) - origin
    dist = float(np.linalg.norm(v))
    if dist <= radius:
        return np.arange(dirs.shape[0])
    cos_cone = math.cos(math.asin(radius / dist) + 1e-6)
    return np.flatnonzero(rowdot(dirs, v / dist) >= cos_cone)


def _led_sphere(scene: SimScene, k: int):
    return Ellipsoid(scene.leds[k], np.full(3, scene.led_radius))


def _led_light(scene: SimScene, position: np.ndarray, points: np.ndarray):
    """Unit directions (N, 3) toward an LED and the 1/r^2 factor (N,) at surface points."""
    if scene.near_field:
        v = position - points
        r2 = np.sum(v * v, axis=1)
        return v / np.sqrt(r2)[:, None], 1.0 / r2
    r2 = float(position @ position)
    d = position / math.sqrt(r2)
    return np.broadcast_to(d, points.shape), np.full(points.shape[0], 1.0 / r2)


def camera_truth(scene: SimScene) -> dict[str, Any]:
    cam = scene.camera
    return {
        "width": cam.width,
        "height": cam.height,
        "K": cam.K.tolist(),
        "dist": cam.dist.tolist(),
        "R": cam.R.tolist(),
        "t": cam.t.tolist(),
        "rvec": cam.rvec.tolist(),
        "position": cam.position.tolist(),
    }


def lights_truth(scene: SimScene, levels: np.ndarray) -> dict[str, Any]:
    """LED positions and, per unit level, the directions and irradiance seen from the object
    centre (the origin) and from the chrome ball's centre."""
    p = scene.leds
    out: dict[str, Any] = {
        "positions": p.tolist(),
        "levels": np.asarray(levels).tolist(),
        "intensity": scene.led_intensity,
        "color": list(scene.led_color),
        "radius": scene.led_radius,
        "sphere_radiance": scene.led_radiance,
        "near_field": scene.near_field,
    }
    for name, c in (("object", np.zeros(3)), ("chrome_ball", np.array(scene.chrome_center))):
        v = p - c
        r = np.linalg.norm(v, axis=1)
        out[f"directions_from_{name}"] = (v / r[:, None]).tolist()
        out[f"irradiance_at_{name}"] = (scene.led_intensity / r**2).tolist()
    return out


def board_truth(scene: SimScene, view: int, angle_deg: float) -> dict[str, Any]:
    """Pose of board view `view` at a turntable angle: board -> world and board -> camera."""
    import cv2

    plane = scene.board.pose(view, angle_deg)
    cam = scene.camera
    r_bw = plane.rotation
    r_bc = cam.R @ r_bw
    t_bc = cam.R @ plane.origin + cam.t
    corners = scene.board.opencv_board().getChessboardCorners().reshape(-1, 3)
    world = corners @ r_bw.T + plane.origin
    return {
        "view": view,
        "mount": scene.board.views[view].mount,
        "angle_deg": float(angle_deg),
        "R_board_to_world": r_bw.tolist(),
        "origin_world": plane.origin.tolist(),
        "rvec": cv2.Rodrigues(r_bc)[0].reshape(3).tolist(),
        "tvec": t_bc.tolist(),
        "corners_px": cam.project(world).tolist(),
    }


def sensor_truth(sensor: SensorModel) -> dict[str, Any]:
    return {
        "black_level": sensor.black_level,
        "white_level": sensor.white_level,
        "gain_dn_per_e": sensor.gain,
        "read_noise_e": sensor.read_noise_e,
        "full_well_e": sensor.full_well_e,
        "electrons_per_unit": sensor.electrons_per_unit,
        "color_matrix": [list(r) for r in sensor.color_matrix],
        "as_shot_neutral": sensor.as_shot_neutral.tolist(),
        "cfa": "RGGB",
    }


__all__ = ["TARGETS", "SceneState", "SimCamera", "snapshot"]

"""Video files and frame sequences as linear images (the edge where multi-frame input is read).

Two encodings are understood:

``linear16``
    What rig writes (`write_video`): lossless FFV1, 16-bit planar RGB (``gbrp16le``) in a
    Matroska file, code value c meaning linear radiance ``c / 65535 * peak``; ``peak`` is stored
    in the container metadata (``RIG_PEAK``, with ``RIG_ENCODING=linear16``). Round trips
    exactly to 16-bit quantisation, so a chrome-ball probe keeps its highlights.
``srgb8``
    Any other video (H.264, MPEG-4, ...): decoded to 8-bit RGB and linearised by a camera
    response (`capture.response`, the one image sets use: ``srgb`` unless another is given,
    e.g. ``gamma:2.2`` or a curve recovered from brackets), scaled to [0, 1]. Clipped
    highlights stay clipped: such a video gives only approximate lighting from a probe, and
    the fit leaves out the object's clipped and near-black pixels of each frame
    (`capture.response.pixel_validity`).

A frame sequence is a directory (or list) of linear OpenEXR files, or of 8/16-bit images (the
PNG frames a ``video:INDEX`` webcam capture writes; linearised by the response, ``srgb`` for
8 bits and ``linear`` for 16 by default), read in name order.
Decoding goes through PyAV (``av``), the only module of rig that imports it.

For multi-frame fits (`probe_video`), a video of a static object with a chrome ball in view is
turned into frames: the ball is located once (`calibrate.sphere.find_sphere`; perspective when
the camera is calibrated), each subsampled frame's lighting is read off the ball
(`calibrate.probe.probe_to_environment`), frames are kept by the novelty of their lighting
(`reconstruct.multiframe.select_by_novelty`), and a lazy `VideoFrames` source decodes the kept
frames again when the fit asks for them (so the pixels of all frames are never held at once).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calibrate.io import read_json
from calibrate.probe import ProbeView, probe_to_environment
from calibrate.sphere import find_sphere, sphere_from_truth
from capture.exr import read_exr
from capture.images import read_image
from capture.response import Response, pixel_validity
from reconstruct.envmap import Environment
from reconstruct.multiframe import Frame, lighting_signature, select_by_novelty
from rig.errors import ConfigError, InputError

ENCODINGS = ("linear16", "srgb8")
VIDEO_SUFFIXES = (".mkv", ".mp4", ".mov", ".avi", ".webm", ".m4v")
_CODE_SUFFIXES = (".png", ".tif", ".tiff", ".jpg", ".jpeg", ".tga")  # 8/16-bit image frames


@dataclass(frozen=True)
class VideoInfo:
    """What a video holds: frame count (0 if the container does not say), rate in frames/s,
    size in pixels, encoding (one of ENCODINGS) and peak radiance of code 65535 (linear16)."""

    path: str
    n_frames: int
    fps: float
    width: int
    height: int
    encoding: str
    peak: float


@dataclass(frozen=True, eq=False)
class VideoFrame:
    """One decoded frame: its index in the file, its time in s, linear RGB (H, W, 3) float32,
    and the bit depth of its code values (8 or 16; None for linear sources: nothing clips)."""

    index: int
    time_s: float
    image: np.ndarray
    bits: int | None = None
    response: object = None  # the capture.response.Response that linearised it


def _open(path: Path):
    import av

    if not path.is_file():
        raise InputError(f"{path}: no such video file")
    try:
        container = av.open(str(path))
    except Exception as exc:  # PyAV raises its own error classes for unreadable files
        raise InputError(f"{path}: not a readable video ({exc})") from exc
    if not container.streams.video:
        container.close()
        raise InputError(f"{path}: has no video stream")
    return container


def _meta(container) -> dict[str, str]:
    meta = {k.upper(): v for k, v in dict(container.metadata).items()}
    stream = container.streams.video[0]
    meta.update({k.upper(): v for k, v in dict(stream.metadata).items()})
    return meta


def video_info(path: str | Path) -> VideoInfo:
    """Frame count, rate, size and encoding of a video file."""
    path = Path(path)
    with _open(path) as container:
        stream = container.streams.video[0]
        meta = _meta(container)
        encoding = meta.get("RIG_ENCODING", "srgb8")
        peak = float(meta.get("RIG_PEAK", "1"))
        rate = stream.average_rate or stream.guessed_rate
        return VideoInfo(
            str(path),
            int(stream.frames or 0),
            float(rate) if rate else 0.0,
            int(stream.codec_context.width),
            int(stream.codec_context.height),
            encoding if encoding in ENCODINGS else "srgb8",
            peak,
        )


def read_video(
    path: str | Path,
    *,
    step: int = 1,
    start: int = 0,
    stop: int | None = None,
    response=None,
) -> Iterator[VideoFrame]:
    """Decode frames start, start + step, ... (< stop) of a video as linear float32 RGB;
    ``response`` (a `capture.response.Response`, default sRGB) linearises ``srgb8`` videos."""
    path = Path(path)
    if step < 1 or start < 0 or (stop is not None and stop < start):
        raise ConfigError(
            f"{path}: frame selection start={start} stop={stop} step={step} is invalid; "
            "need start >= 0, stop >= start, step >= 1"
        )
    info = video_info(path)
    with _open(path) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        for i, frame in enumerate(container.decode(stream)):
            if stop is not None and i >= stop:
                break
            if i < start or (i - start) % step:
                continue
            t = float(frame.time) if frame.time is not None else i / max(info.fps, 1e-9)
            if info.encoding == "linear16":
                code = frame.to_ndarray(format="rgb48le")
                image = code.astype(np.float32) * np.float32(info.peak / 65535.0)
                yield VideoFrame(i, t, image)
            else:
                resp = response or Response("srgb")
                code = frame.to_ndarray(format="rgb24")
                image = resp.to_linear(code.astype(np.float64) / 255.0).astype(np.float32)
                yield VideoFrame(i, t, image, 8, resp)


def write_video(
    path: str | Path,
    images: Iterable[np.ndarray],
    *,
    fps: float = 10.0,
    peak: float | None = None,
    encoding: str = "linear16",
) -> int:
    """Write linear RGB images (H, W, 3) as a video; returns the number of frames written.

    ``linear16``: lossless FFV1 (Matroska; use a ``.mkv`` name), code = round(L / peak * 65535),
    ``peak`` defaults to twice the first image's maximum. ``srgb8``: lossless H.264 in RGB (libx264rgb, crf 0)
    of the sRGB-encoded values clipped to [0, 1], 8 bits. Written to a temporary name, then
    renamed, so a failure never leaves a half-written file.
    """
    import av
    import colour

    path = Path(path)
    if encoding not in ENCODINGS:
        raise ConfigError(f"video encoding {encoding!r} is unknown; valid: {', '.join(ENCODINGS)}")
    if encoding == "linear16" and path.suffix.lower() != ".mkv":
        raise ConfigError(f"{path}: linear16 videos are Matroska files; name it *.mkv")
    if not (math.isfinite(fps) and fps > 0):
        raise ConfigError(f"video rate {fps} frames/s must be > 0")
    tmp = path.with_name(path.name + ".part" + path.suffix)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = 0
    try:
        with av.open(str(tmp), "w") as container:
            stream = None
            for image in images:
                img = np.asarray(image, dtype=np.float64)
                if img.ndim != 3 or img.shape[2] != 3 or not np.all(np.isfinite(img)):
                    raise InputError(
                        f"{path}: frame {n} has shape {img.shape} or non-finite values; "
                        "expected finite (H, W, 3)"
                    )
                if stream is None:
                    h, w = img.shape[:2]
                    if encoding == "linear16":
                        if peak is None:
                            peak = 2.0 * float(img.max()) if img.max() > 0 else 1.0
                        container.metadata["RIG_ENCODING"] = "linear16"
                        container.metadata["RIG_PEAK"] = repr(float(peak))
                        stream = container.add_stream("ffv1", rate=_rate(fps))
                        stream.pix_fmt = "gbrp16le"
                    else:
                        if h % 2 or w % 2:
                            raise InputError(f"{path}: srgb8 video needs an even size, not {w}x{h}")
                        stream = container.add_stream(
                            "libx264rgb", rate=_rate(fps), options={"crf": "0"}
                        )
                        stream.pix_fmt = "rgb24"
                    stream.width, stream.height = w, h
                elif img.shape[:2] != (stream.height, stream.width):
                    raise InputError(
                        f"{path}: frame {n} is {img.shape[1]}x{img.shape[0]}, the first was "
                        f"{stream.width}x{stream.height}; all frames must have one size"
                    )
                if encoding == "linear16":
                    code = np.rint(np.clip(img / peak, 0.0, 1.0) * 65535.0).astype(np.uint16)
                    frame = av.VideoFrame.from_ndarray(code, format="rgb48le")
                else:
                    enc = colour.cctf_encoding(np.clip(img, 0.0, 1.0), function="sRGB")
                    code = np.rint(enc * 255.0).astype(np.uint8)
                    frame = av.VideoFrame.from_ndarray(code, format="rgb24")
                for packet in stream.encode(frame):
                    container.mux(packet)
                n += 1
            if stream is None:
                raise InputError(f"{path}: no frames to write")
            for packet in stream.encode():
                container.mux(packet)
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    return n


@dataclass(frozen=True)
class ProbeSpec:
    """Where the chrome ball is and how to read it: ``roi`` (x0, y0, x1, y1) px or ``near_px``
    (u, v) to pick the ball (None: the largest round blob), ``radius_m`` its radius (with a
    calibrated ``camera``, a `calibrate.camera.CameraModel`), ``reflectance`` of the mirror,
    ``env_height`` of the environment read per frame; ``sphere`` a `calibrate.sphere.SphereFit`
    already known (from ``calibration/probes.json``): then the ball is not searched for."""

    roi: tuple[int, int, int, int] | None = None
    near_px: tuple[float, float] | None = None
    radius_m: float | None = None
    camera: object | None = None
    reflectance: float = 1.0
    env_height: int = 16
    sphere: object | None = None


def parse_probe(text: str, camera=None) -> dict:
    """``auto``, ``x0,y0,x1,y1`` (a region of interest around the ball), ``u,v`` (a pixel on
    the ball) or a ``probes.json`` of `rig calibrate lights` (the ball's calibrated centre and
    radius; needs the calibrated ``camera``) -> keyword arguments of `ProbeSpec`."""
    t = text.strip().lower()
    if t == "auto":
        return {}
    if t.endswith(".json"):
        if camera is None:
            raise ConfigError(f"--probe {text}: a probes.json needs the calibrated --camera")
        doc = read_json(text, "probes")
        try:
            c = doc["chrome_ball"]
            sphere = sphere_from_truth(
                np.asarray(c["center_m"], float), float(c["radius_m"]), camera
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"{text}: no usable chrome_ball entry ({exc})") from exc
        return {"sphere": sphere, "radius_m": float(c["radius_m"])}
    try:
        nums = [float(v) for v in t.split(",")]
    except ValueError:
        nums = []
    if len(nums) == 4 and nums[0] < nums[2] and nums[1] < nums[3] and min(nums) >= 0:
        return {"roi": tuple(round(v) for v in nums)}
    if len(nums) == 2 and min(nums) >= 0:
        return {"near_px": (nums[0], nums[1])}
    raise ConfigError(
        f"--probe {text!r}: expected 'auto', a region 'x0,y0,x1,y1' (pixels, x0 < x1, y0 < y1) "
        "or a pixel 'u,v' on the chrome ball"
    )


def _pixel_views(camera, mask: np.ndarray) -> np.ndarray | None:
    """Unit directions (P, 3) from the object's pixels toward a calibrated camera (world)."""
    if camera is None:
        return None
    rows, cols = np.nonzero(mask)
    uv = np.stack([cols, rows], axis=1).astype(float)  # OpenCV: integer coordinates = centres
    rays = camera.rays_camera(uv) @ camera.R  # camera -> world: R^T r, row-vector form
    return -rays / np.linalg.norm(rays, axis=1, keepdims=True)


class VideoFrames:
    """A lazy `reconstruct.multiframe.FrameSource` over chosen frames of a video: frame ``i``
    is video frame ``indices[i]`` (decoded on demand, in order where possible), its object
    pixels, the normals, views and the lighting read from the ball. Picklable and cheap: it
    carries paths, the masked normals and the small per-frame environments, not the pixels."""

    def __init__(self, source, indices, environments, normals, mask, views, *, step=1,
                 response=None):  # fmt: skip
        self.source = source
        self.response = response
        self.indices = [int(i) for i in indices]
        self.environments = [np.asarray(e, dtype=np.float32) for e in environments]
        self.normals = np.asarray(normals, dtype=float)
        self.mask = np.asarray(mask, dtype=bool)
        self.views = None if views is None else np.asarray(views, dtype=float)
        self.n_rows = len(self.indices) * int(self.mask.sum())
        self._reader = None
        self._pos = -1
        self._current = None
        self._frame = None

    def __len__(self) -> int:
        return len(self.indices)

    def __getstate__(self):
        state = dict(self.__dict__)
        state.update(_reader=None, _pos=-1, _current=None, _frame=None)
        return state

    def image(self, i: int) -> np.ndarray:
        """The linear image (H, W, 3) of chosen frame i."""
        target = self.indices[i]
        if self._reader is None or self._pos > target:
            self._reader = iter(read_frames(self.source, response=self.response))
            self._pos, self._current = -1, None
        while self._pos < target:
            try:
                f = next(self._reader)
            except StopIteration:
                raise InputError(f"{self.source}: frame {target} is past the end") from None
            self._pos, self._current, self._frame = f.index, f.image, f
        return self._current

    def load(self, i: int):
        img = self.image(i)
        if img.shape[:2] != self.mask.shape:
            raise InputError(
                f"{self.source}: frame {self.indices[i]} is {img.shape[1]}x{img.shape[0]}, the "
                f"normal map {self.mask.shape[1]}x{self.mask.shape[0]}; they must match"
            )
        frame = Frame(
            img[self.mask],
            self.normals,
            Environment(self.environments[i]),
            views=self.views,
            name=f"frame {self.indices[i]}",
        )
        decoded = self._frame
        if decoded.bits is None:
            return frame

        # code values clipped or near black say nothing of the radiance: left out of the fit
        code = decoded.response.to_code(img[self.mask])[:, None, :]  # (P, 1, 3)
        clipped, black = pixel_validity(code, decoded.bits)
        return frame.subset(~(clipped | black)[:, 0])


def probe_video(
    source: str | Path | Sequence[str | Path],
    normal_map: np.ndarray,
    probe: ProbeSpec,
    *,
    step: int = 1,
    max_frames: int | None = None,
    min_novelty: float = 0.0,
    progress=None,
    response=None,
) -> tuple[VideoFrames, dict]:
    """Frames of a video (or EXR sequence) for a multi-frame fit, with lighting from the ball.

    normal_map (H, W, 3) world normals of the object (length < 0.5 outside); every ``step``-th
    frame is probed; frames are then chosen greedily by the novelty of their lighting (at most
    ``max_frames``, each at least ``min_novelty`` novel). ``progress(done, None)`` per frame
    read. ``response``: linearises 8/16-bit sources (`read_frames`). Returns the lazy source and
    a JSON-able report (frames read, chosen, ball, response).
    """
    nm = np.asarray(normal_map, dtype=float)
    length = np.linalg.norm(np.nan_to_num(nm), axis=2)
    mask = length >= 0.5
    if not mask.any():
        raise InputError("normal map: the mask is empty (no normal has length >= 0.5)")
    normals = nm[mask] / length[mask][:, None]
    sphere = probe.sphere
    indices, envs, sigs = [], [], []
    for n_read, frame in enumerate(read_frames(source, step=step, response=response), start=1):
        if frame.image.shape[:2] != mask.shape:
            raise InputError(
                f"{source}: frame {frame.index} is {frame.image.shape[1]}x{frame.image.shape[0]}"
                f", the normal map {mask.shape[1]}x{mask.shape[0]}; they must match"
            )
        if sphere is None:  # the ball is fixed in view: locate it once
            sphere = find_sphere(
                frame.image,
                camera=probe.camera,
                radius_m=probe.radius_m,
                roi=probe.roi,
                near_px=probe.near_px,
                name="chrome ball",
            )
        pe = probe_to_environment(
            [ProbeView(frame.image, sphere)], probe.env_height, reflectance=probe.reflectance
        )
        indices.append(frame.index)
        envs.append(pe.environment.radiance)
        sigs.append(lighting_signature(pe.environment, height=min(8, probe.env_height)))
        if progress is not None:
            progress(n_read, None)
    if not indices:
        raise InputError(f"{source}: no frames read")
    chosen = select_by_novelty(np.stack(sigs), max_frames=max_frames, min_novelty=min_novelty)
    views = _pixel_views(probe.camera, mask)
    frames = VideoFrames(
        source if isinstance(source, str | Path) else [str(p) for p in source],
        [indices[k] for k in chosen],
        [envs[k] for k in chosen],
        normals,
        mask,
        views,
        response=response,
    )
    report = {
        "frames_read": len(indices),
        "frames_used": len(chosen),
        "step": step,
        "min_novelty": min_novelty,
        "max_frames": max_frames,
        "ball_px": [float(v) for v in sphere.centre_px()] + [sphere.outline_radius_px()],
        "env_height": probe.env_height,
        "perspective": probe.camera is not None,
        "response": None if frame.bits is None else frame.response.name,
    }
    return frames, report


def _rate(fps: float):
    from fractions import Fraction

    return Fraction(fps).limit_denominator(1001)


def sequence_paths(source: str | Path | Sequence[str | Path]) -> list[Path]:
    """The EXR files of a frame sequence: a directory (``*.exr`` in name order), a glob
    pattern, or an explicit list."""
    if isinstance(source, str | Path):
        p = Path(source)
        if p.is_dir():
            paths = sorted(p.glob("*.exr")) or sorted(
                q for q in p.iterdir() if q.suffix.lower() in _CODE_SUFFIXES
            )
        elif any(ch in str(p) for ch in "*?["):
            paths = sorted(Path(p.anchor or ".").glob(str(p.relative_to(p.anchor or "."))))
        else:
            paths = [p]
    else:
        paths = [Path(s) for s in source]
    if not paths:
        raise InputError(f"{source}: no EXR frames found (nor PNG, TIFF or JPEG frames)")
    return paths


def read_sequence(
    source: str | Path | Sequence[str | Path], *, step: int = 1, fps: float = 1.0, response=None
) -> Iterator[VideoFrame]:
    """Frames of an EXR (or 8/16-bit image) sequence (every ``step``-th), times index / fps;
    ``response`` linearises integer images (default sRGB for 8 bits, linear for 16)."""
    if step < 1:
        raise ConfigError(f"frame step {step} must be >= 1")
    for i, p in enumerate(sequence_paths(source)):
        if i % step:
            continue
        if Path(p).suffix.lower() in _CODE_SUFFIXES:
            code = read_image(p)
            resp = response or Response("srgb" if code.bits == 8 else "linear")
            image = resp.to_linear(code.code).astype(np.float32)
            yield VideoFrame(i, i / fps, image, code.bits, resp)
            continue
        img = read_exr(p)
        if img.ndim != 3 or img.shape[2] != 3:
            raise InputError(f"{p}: a video frame must be RGB, got shape {img.shape}")
        yield VideoFrame(i, i / fps, img)


def read_frames(
    source: str | Path | Sequence[str | Path], *, step: int = 1, response=None
) -> Iterator[VideoFrame]:
    """A video file or a frame sequence, as linear frames (every ``step``-th); ``response``
    linearises 8/16-bit code values (see `read_video`, `read_sequence`)."""
    if isinstance(source, str | Path) and Path(source).suffix.lower() in VIDEO_SUFFIXES:
        return read_video(source, step=step, response=response)
    return read_sequence(source, step=step, response=response)


__all__ = [
    "ENCODINGS",
    "ProbeSpec",
    "VideoFrame",
    "VideoFrames",
    "VideoInfo",
    "parse_probe",
    "probe_video",
    "read_frames",
    "read_sequence",
    "read_video",
    "sequence_paths",
    "video_info",
    "write_video",
]

"""Image sets people already have, in and out of rig sessions (`rig session import|export`).

Layouts read (docs/formats.md, "Imported image sets"):

``diligent``  DiLiGenT (Shi et al., CVPR 2016 / TPAMI 2019): ``filenames.txt`` (one image per
              line), ``light_directions.txt`` and ``light_intensities.txt`` (one row per image:
              x y z, and R G B), ``mask.png``, optional ``Normal_gt.mat`` (``Normal_gt``, H x W
              x 3). Directions and normals are in the camera's frame: x right, y up, z toward the
              camera. With rig's default camera (at +Z looking toward -Z, image row 0 up) that is
              rig's world frame itself; with a calibrated camera (``rig-export.json`` written by
              `export_diligent`, which carries camera.json) world = R^T diag(1, -1, -1) d.
``plain``     a folder of images (name order), a lights file (``lights.txt``; one line per image:
              ``[file] x y z [I | R G B]``, ``#`` comments; directions in the DiLiGenT frame, or
              OpenCV's camera frame x right, y down, z away with ``light_frame="opencv"``), a mask
              image (``mask.*``) and optionally ``normals.exr`` (rig world normals) or
              ``Normal_gt.mat``.

`import_image_set` builds a session that `rig reconstruct --session` and `rig report` read
unchanged: every image is a committed frame (``frames/``), its linearised image a processed group
(``processed/<group>.exr``, lights ``led:K``) with a per-frame validity mask of the clipped and
near-black pixels (``processed/<group>-valid.png``), ``calibration/lights.json`` (distant
lights: directions and per-channel intensities), ``calibration/normals.exr`` (the given normals,
or Lambertian photometric stereo of the images when none are given) and the provenance (source
path, layout, response, sha256 of every source file) in session.json ``import``. The session is
built in ``<sessions>/.importing/<pid>/`` and renamed into place only when complete, so a failed import
leaves nothing behind.

`export_diligent` writes the reverse: the single-LED frames of a session's first turntable angle
with its distant-light calibration, as float EXR images (lossless) or 16-bit PNG (quantised to
1/65535 of the brightest frame's peak).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from calibrate import LightCalibration, photometric_stereo
from calibrate.chrome_ortho import directions_from_chrome
from calibrate.io import lights_doc, read_camera, read_lights, write_json
from calibrate.refine import angle_deg, refine_normals
from capture.exr import read_exr, write_exr
from capture.images import IMAGE_SUFFIXES, CodeImage, read_image, read_mask
from capture.response import (
    CONSISTENCY_RATIO,
    Response,
    lambertian_consistency,
    metadata_encoding,
    parse_response,
    pixel_validity,
    recover_response,
)
from capture.session import open_session, session_path, sha256_file
from reconstruct.bases import make_basis
from reconstruct.colourspace import canonical_space
from rig.errors import CalibrationError, ConfigError, InputError

LAYOUTS = ("auto", "diligent", "plain")
LIGHT_FRAMES = ("diligent", "opencv")
IMPORT_BLOCK = "import"
#: a light direction may differ from unit length by this much (text files round to ~6 digits)
UNIT_TOLERANCE = 1e-3
#: DiLiGenT's camera frame (x right, y up, z toward the camera) from OpenCV's (x right, y down,
#: z away); also rig's default camera pose R (world -> OpenCV camera)
FLIP_YZ = np.diag([1.0, -1.0, -1.0])
EXPORT_SIDECAR = "rig-export.json"
UNITS = "relative radiance: the source images linearised by the recorded response"
#: a sample below this fraction of its pixel's third-brightest is in shadow (`shadow_masks`)
SHADOW_FRACTION = 0.05


@dataclass(frozen=True, eq=False)
class ImageSet:
    """A photometric-stereo set as read: image files (N), unit light directions (N, 3) in rig's
    world frame, per-channel intensities (N, 3), the object mask (H, W), world normals (H, W, 3)
    or None, the colour space and camera.json document (or None) it names, and notes."""

    root: Path
    layout: str
    files: tuple[Path, ...]
    directions: np.ndarray
    intensities: np.ndarray
    mask: np.ndarray
    normals: np.ndarray | None
    inputs: tuple[Path, ...]  # every file read (for the provenance hashes)
    space: str | None = None
    camera: dict | None = None
    notes: tuple[str, ...] = ()
    chrome: tuple[Path, ...] = ()  # chrome-ball images, one per light (plain layout)
    chrome_mask: np.ndarray | None = None


# ----------------------------------------------------------------------------------- reading
def _need(path: Path, what: str) -> Path:
    if not path.is_file():
        raise InputError(f"{path}: missing ({what})")
    return path


def _rows(path: Path, what: str) -> list[list[str]]:
    rows = []
    for line in path.read_text("utf-8", errors="replace").splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            rows.append(line.replace(",", " ").split())
    if not rows:
        raise InputError(f"{path}: no {what} in it")
    return rows


def _numbers(path: Path, rows: list[list[str]], widths: tuple[int, ...], what: str) -> np.ndarray:
    out = []
    for k, row in enumerate(rows, 1):
        if len(row) not in widths or len(row) != len(rows[0]):
            raise InputError(
                f"{path}: line {k} has {len(row)} values; expected "
                + " or ".join(str(w) for w in widths)
                + f" ({what}), the same on every line (line 1 has {len(rows[0])})"
            )
        try:
            out.append([float(v) for v in row])
        except ValueError:
            raise InputError(f"{path}: line {k} is not numbers: {' '.join(row)!r}") from None
    return np.asarray(out, float)


def _unit_directions(path: Path, d: np.ndarray) -> np.ndarray:
    if not np.all(np.isfinite(d)):
        raise InputError(f"{path}: light directions hold NaN or infinite values")
    length = np.linalg.norm(d, axis=1)
    bad = np.flatnonzero(np.abs(length - 1.0) > UNIT_TOLERANCE)
    if bad.size:
        k = int(bad[0])
        raise InputError(
            f"{path}: line {k + 1}: light direction {d[k].tolist()} has length {length[k]:.6g}; "
            f"expected a unit vector (within {UNIT_TOLERANCE:g})"
            + (f" ({bad.size} lines like it)" if bad.size > 1 else "")
        )
    return d / length[:, None]


def _intensities(path: Path, values: np.ndarray) -> np.ndarray:
    v = np.asarray(values, float)
    v = np.repeat(v, 3, axis=1) if v.shape[1] == 1 else v
    if not np.all(np.isfinite(v)) or np.any(v <= 0):
        k = int(np.flatnonzero(~np.all(np.isfinite(v) & (v > 0), axis=1))[0])
        raise InputError(
            f"{path}: line {k + 1}: light intensity {v[k].tolist()}; intensities must be finite "
            "and > 0"
        )
    return v


def _camera_to_world(camera: dict | None) -> np.ndarray:
    """The rotation taking DiLiGenT camera-frame vectors to rig's world frame."""
    if camera is None:
        return np.eye(3)
    R = np.asarray(camera["camera"]["R"], float)
    return R.T @ FLIP_YZ


def _read_mat_normals(path: Path, shape: tuple[int, int], to_world: np.ndarray) -> np.ndarray:
    import scipy.io

    try:
        doc = scipy.io.loadmat(str(path))
    except (ValueError, OSError, NotImplementedError) as exc:
        raise InputError(f"{path}: not a readable MATLAB file ({exc})") from exc
    if "Normal_gt" not in doc:
        keys = sorted(k for k in doc if not k.startswith("__"))
        raise InputError(f"{path}: no 'Normal_gt' variable (it holds {keys})")
    n = np.asarray(doc["Normal_gt"], float)
    if n.shape != (*shape, 3):
        raise InputError(
            f"{path}: Normal_gt is {n.shape}; expected {(*shape, 3)} (the images' size x 3)"
        )
    return np.nan_to_num(n) @ to_world.T


def _check_normals(path: Path, n: np.ndarray, mask: np.ndarray) -> np.ndarray:
    length = np.linalg.norm(n, axis=2)
    bad = mask & (np.abs(length - 1.0) > 0.01)
    if bad.any():
        raise InputError(
            f"{path}: {int(bad.sum())} of the {int(mask.sum())} pixels inside the mask have a "
            "normal that is not of unit length (within 0.01)"
        )
    return np.where(mask[..., None], n, 0.0)  # the fit normalises; kept as given


def _sidecar(root: Path) -> dict:
    path = root / EXPORT_SIDECAR
    if not path.is_file():
        return {}
    try:
        doc = json.loads(path.read_text("utf-8"))
    except ValueError as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from exc
    if doc.get("format") != "rig-diligent-export/1":
        raise InputError(f"{path}: format {doc.get('format')!r} is not 'rig-diligent-export/1'")
    return doc


def read_diligent(root: str | Path) -> ImageSet:
    """A DiLiGenT folder (see the module docstring)."""
    root = Path(root)
    names = [r[0] for r in _rows(_need(root / "filenames.txt", "the image list"), "file names")]
    files = [_need(root / n, "listed in filenames.txt") for n in names]
    dpath = _need(root / "light_directions.txt", "one light direction per image")
    ipath = _need(root / "light_intensities.txt", "one R G B intensity per image")
    d = _numbers(dpath, _rows(dpath, "light directions"), (3,), "x y z")
    i = _numbers(ipath, _rows(ipath, "light intensities"), (1, 3), "R G B")
    for p, arr in ((dpath, d), (ipath, i)):
        if len(arr) != len(files):
            raise InputError(
                f"{p}: {len(arr)} lines for the {len(files)} images of filenames.txt; "
                "one line per image is needed"
            )
    side = _sidecar(root)
    to_world = _camera_to_world(side.get("camera"))
    mpath = _need(root / "mask.png", "the object mask")
    mask = read_mask(mpath)
    _same_size(files[0], mask, mpath)
    inputs = [root / "filenames.txt", dpath, ipath, mpath, *files]
    normals = None
    npath = root / "Normal_gt.mat"
    if npath.is_file():
        normals = _check_normals(npath, _read_mat_normals(npath, mask.shape, to_world), mask)
        inputs.append(npath)
    if side:
        inputs.append(root / EXPORT_SIDECAR)
    return ImageSet(
        root, "diligent", tuple(files), _unit_directions(dpath, d) @ to_world.T,
        _intensities(ipath, i), mask, normals, tuple(inputs), side.get("space"),
        side.get("camera"),
    )  # fmt: skip


def _same_size(path: Path, mask: np.ndarray, mask_path: Path) -> None:
    shape = read_image(path).shape
    if shape != mask.shape:
        raise InputError(
            f"{path}: image is {shape[1]}x{shape[0]} px, the mask {mask_path.name} "
            f"{mask.shape[1]}x{mask.shape[0]}; every image must have the mask's size"
        )


def read_plain(
    root: str | Path, *, lights_file: str | Path | None = None, light_frame: str = "diligent"
) -> ImageSet:
    """A plain folder (see the module docstring)."""
    root = Path(root)
    if light_frame not in LIGHT_FRAMES:
        raise ConfigError(
            f"light frame {light_frame!r} is unknown; valid: {', '.join(LIGHT_FRAMES)}"
        )
    masks = _masks(root, "the object")
    images = _images(root, {masks[0].name, "normals.exr"})
    if (root / "chrome").is_dir():  # light directions from the chrome ball
        cmask = _masks(root / "chrome", "the chrome ball")[0]
        chrome = tuple(_images(root / "chrome", {cmask.name}))
        if len(chrome) != len(images):
            raise InputError(
                f"{root / 'chrome'}: {len(chrome)} chrome-ball images for the {len(images)} "
                "images of the object; one per light (name order) is needed"
            )
        lpath = _need(Path(lights_file), "the intensities") if lights_file else root / "lights.txt"
        return _plain_chrome_set(root, images, masks[0], chrome, cmask, read_mask(cmask),
                                 lpath if lpath.is_file() else None)  # fmt: skip
    lpath = _need(Path(lights_file) if lights_file else root / "lights.txt", "the lights file")
    rows = _rows(lpath, "lights")
    named = all(_is_name(r[0]) for r in rows)
    if named:
        files = [_need(root / r[0], f"named in {lpath.name}") for r in rows]
        rows = [r[1:] for r in rows]
    else:
        files = images
        if len(rows) != len(files):
            raise InputError(
                f"{lpath}: {len(rows)} lights for the {len(files)} images in {root} "
                "(one line per image, in name order, or name each image first on its line)"
            )
    if not files:
        raise InputError(f"{root}: no images ({', '.join(IMAGE_SUFFIXES)})")
    v = _numbers(lpath, rows, (3, 4, 6), "x y z, optionally an intensity I or R G B")
    d = v[:, :3] if light_frame == "diligent" else v[:, :3] @ FLIP_YZ
    intensity = v[:, 3:] if v.shape[1] > 3 else np.ones((len(v), 1))
    mask = read_mask(masks[0])
    _same_size(files[0], mask, masks[0])
    inputs = [lpath, masks[0], *files]
    normals = None
    if (root / "normals.exr").is_file():
        n = np.asarray(read_exr(root / "normals.exr"), float)
        if n.shape != (*mask.shape, 3):
            raise InputError(
                f"{root / 'normals.exr'}: {n.shape}; expected {(*mask.shape, 3)} (the mask's size)"
            )
        normals = _check_normals(root / "normals.exr", np.nan_to_num(n), mask)
        inputs.append(root / "normals.exr")
    elif (root / "Normal_gt.mat").is_file():
        npath = root / "Normal_gt.mat"
        normals = _check_normals(npath, _read_mat_normals(npath, mask.shape, np.eye(3)), mask)
        inputs.append(npath)
    return ImageSet(
        root, "plain", tuple(files), _unit_directions(lpath, d), _intensities(lpath, intensity),
        mask, normals, tuple(inputs),
    )  # fmt: skip


def _masks(folder: Path, what: str) -> list[Path]:
    masks = sorted(p for p in folder.glob("mask.*") if p.suffix.lower() in IMAGE_SUFFIXES)
    if not masks:
        raise InputError(f"{folder}: no mask image (mask.png, mask.tif, ...) for {what}")
    return masks


def _images(folder: Path, skip: set[str]) -> list[Path]:
    return sorted(
        p for p in folder.iterdir()
        if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES and p.name not in skip
    )  # fmt: skip


def _plain_chrome_set(root, files, mask_path, chrome, cmask_path, chrome_mask, lpath) -> ImageSet:
    """A plain set whose light directions come from its chrome-ball images (chrome/: one per
    light, and the ball's mask); ``lpath``, if any, holds one intensity (I or R G B) per line."""
    if not files:
        raise InputError(f"{root}: no images ({', '.join(IMAGE_SUFFIXES)})")
    mask = read_mask(mask_path)
    _same_size(files[0], mask, mask_path)
    _same_size(chrome[0], chrome_mask, cmask_path)
    intensity = np.ones((len(files), 1))
    inputs = [mask_path, *files, cmask_path, *chrome]
    if lpath is not None:
        intensity = _numbers(lpath, _rows(lpath, "intensities"), (1, 3), "I or R G B: with "
                             "chrome/, the lights file holds intensities only")  # fmt: skip
        if len(intensity) != len(files):
            raise InputError(f"{lpath}: {len(intensity)} intensities for the {len(files)} images")
        inputs.insert(0, lpath)
    codes = [read_image(p).code for p in chrome]  # directions again from linear images on import
    dirs = directions_from_chrome(codes, chrome_mask)[0]
    return ImageSet(root, "plain", tuple(files), dirs, _intensities(lpath or root, intensity),
                    mask, None, tuple(inputs), chrome=tuple(chrome), chrome_mask=chrome_mask)  # fmt: skip


def _is_name(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return True
    return False


def read_image_set(
    root: str | Path, layout: str = "auto", *, lights_file=None, light_frame="diligent"
) -> ImageSet:
    """Read a set in ``layout`` (``auto``: DiLiGenT when filenames.txt is there, else plain)."""
    root = Path(root)
    if layout not in LAYOUTS:
        raise ConfigError(f"layout {layout!r} is unknown; valid: {', '.join(LAYOUTS)}")
    if not root.is_dir():
        raise InputError(f"{root}: no such folder (the image set to import)")
    if layout == "auto":
        layout = "diligent" if (root / "filenames.txt").is_file() else "plain"
    if layout == "diligent":
        if lights_file is not None or light_frame != "diligent":
            raise ConfigError("--lights / --light-frame: only for the plain layout")
        return read_diligent(root)
    return read_plain(root, lights_file=lights_file, light_frame=light_frame)


# ---------------------------------------------------------------------------------- response
@dataclass
class ResponseChoice:
    """The response used, how it was chosen, the data test and the warnings."""

    response: Response
    how: str
    metadata: str | None = None
    check: dict | None = None
    warnings: list[str] = field(default_factory=list)


def _bracket_response(spec: str) -> Response:
    method, _, folder = spec.partition(":")
    root = Path(folder)
    path = _need(root / "exposures.txt", f"{method}: one 'file seconds' line per bracket image")
    rows = _rows(path, "exposures")
    images, times = [], []
    for k, row in enumerate(rows, 1):
        if len(row) != 2:
            raise InputError(f"{path}: line {k}: expected 'file seconds', got {' '.join(row)!r}")
        img = read_image(_need(root / row[0], f"listed in {path.name}"))
        if img.bits != 8:
            raise InputError(
                f"{img.path}: {img.bits or 'float'}-bit; OpenCV's {method} recovers the response "
                "of 8-bit images only"
            )
        images.append(img.raw)
        try:
            times.append(float(row[1]))
        except ValueError:
            raise InputError(f"{path}: line {k}: {row[1]!r} is not an exposure time in s") from None
    return recover_response(images, times, method)


def response_from_spec(spec: str) -> Response:
    """``linear``, ``srgb``, ``gamma:G``, or ``debevec:DIR`` / ``robertson:DIR`` (recovered from
    the bracket in DIR: 8-bit images and exposures.txt with 'file seconds' lines)."""
    if str(spec).startswith(("debevec:", "robertson:")):
        return _bracket_response(spec)
    return parse_response(spec)


def choose_response(spec: str, sample: CodeImage, codes, lights, valid) -> ResponseChoice:
    """The response of ``spec`` (``auto``, ``linear``, ``srgb``, ``gamma:G``, ``debevec:DIR``,
    ``robertson:DIR``), checked against the file's metadata and the Lambertian data test on
    ``codes`` (N, P, 3) of sampled object pixels lit by ``lights`` (N, 3) where ``valid``."""
    meta = metadata_encoding(sample.path)
    check = None
    if sample.bits is not None and codes.shape[0] >= 5:
        try:
            check = lambertian_consistency(codes, lights, valid)
        except InputError:
            check = None
    if spec.startswith(("debevec:", "robertson:")):
        choice = ResponseChoice(response_from_spec(spec), f"recovered from {spec}", meta)
    elif spec == "auto":
        if sample.bits is None:
            choice = ResponseChoice(Response("linear"), "float EXR images are linear", meta)
        elif meta is not None and not meta.startswith("icc:"):
            choice = ResponseChoice(parse_response(meta), f"the file says {meta}", meta)
        elif sample.bits == 16 and meta is None:
            choice = ResponseChoice(Response("linear"), "16-bit images without an encoding "
                                    "tag are taken as linear (DiLiGenT's convention)", meta)  # fmt: skip
        elif check is not None:
            best, why = check.decisive()
            if best is None:  # a guess would be a silent wrong number: ask
                raise InputError(
                    f"{Path(sample.path).name}: 8-bit images without an encoding tag, and the "
                    f"Lambertian data test is not decisive: {why}. Give the response: "
                    "--response srgb (most 8-bit files: phones, webcams, exports), linear "
                    "(raw-like data) or gamma:G"
                    + (f" (the data test's best here: {check.best})"
                       if check.best not in ("linear", "srgb") else "")
                )  # fmt: skip
            choice = ResponseChoice(parse_response(best), f"the Lambertian data test ({why})",
                                    meta)  # fmt: skip
        else:
            choice = ResponseChoice(Response("srgb"), "8-bit images without an encoding tag "
                                    "are taken as sRGB (too few lights for the data test)", meta)  # fmt: skip
    else:
        choice = ResponseChoice(parse_response(spec), "given", meta)
    name = choice.response.name
    if check is not None:
        choice.check = {"scores": check.scores, "best": check.best, "pixels": check.pixels}
        if name in check.scores and check.worse_than_best(name) > CONSISTENCY_RATIO:
            choice.warnings.append(
                f"response {name}: the images fit a Lambertian model {check.worse_than_best(name):.1f}x "
                f"worse than with {check.best} (median residual {check.scores[name]:.3g} vs "
                f"{check.scores[check.best]:.3g}); the images look {_looks(check.best)}: "
                f"import with --response {check.best}"
            )
    if name == "linear" and meta is not None and sample.bits is not None:
        choice.warnings.append(
            f"response linear: {Path(sample.path).name} says it is encoded ({meta}); "
            f"an encoded image is not linear radiance: import with --response "
            f"{meta if not meta.startswith('icc:') else 'srgb'}"
        )
    return choice


def _looks(best: str) -> str:
    return "linear" if best == "linear" else f"encoded ({best})"


# -------------------------------------------------------------------------------- importing
@dataclass(frozen=True)
class ImportReport:
    """What `import_image_set` wrote."""

    session: Path
    frames: int
    response: str
    response_how: str
    normals: str
    space: str
    clipped_pixels: int
    near_black_pixels: int
    warnings: tuple[str, ...]
    shadowed_pixels: int = 0
    radiometry: dict = field(default_factory=dict)


def _sample_columns(mask: np.ndarray, n: int = 4000, seed: int = 0) -> np.ndarray:
    idx = np.flatnonzero(mask.ravel())
    if idx.size > n:
        idx = np.sort(np.random.default_rng(seed).choice(idx, n, replace=False))
    return idx


def check_response(s: ImageSet, response: str = "auto") -> ResponseChoice:
    """Read every image of the set once (each decodes, has the mask's size and the set's one bit
    depth, else InputError) and choose ``response`` on its sampled object pixels
    (`choose_response`)."""
    if not s.mask.any():
        raise InputError(f"{s.root}: the mask is empty (no object pixel)")
    cols = _sample_columns(s.mask)
    codes = np.empty((len(s.files), cols.size, 3))
    valid = np.empty((len(s.files), cols.size), bool)
    first = None
    for k, path in enumerate(s.files):
        img = read_image(path)
        if img.shape != s.mask.shape:
            raise InputError(
                f"{path}: image is {img.shape[1]}x{img.shape[0]} px, the mask "
                f"{s.mask.shape[1]}x{s.mask.shape[0]}; every image must have the mask's size"
                f" (as {Path(s.files[0]).name} has)"
            )
        first = first or img
        if img.bits != first.bits:
            raise InputError(
                f"{path}: {img.bits or 'float'}-bit, {Path(first.path).name} "
                f"{first.bits or 'float'}-bit; one bit depth per set (one response)"
            )
        clipped, black = pixel_validity(img.code, img.bits)
        codes[k] = img.code.reshape(-1, 3)[cols]
        valid[k] = ~(clipped | black).ravel()[cols]
    lights = s.directions * s.intensities.mean(axis=1, keepdims=True)
    return choose_response(response, first, codes, lights, valid)


def import_image_set(
    image_set: ImageSet,
    sessions_dir: str | Path,
    name: str,
    *,
    response: str = "auto",
    space: str | None = None,
    progress=None,
    reference_albedo: str | None = None,
    shadow_fraction: float = SHADOW_FRACTION,
) -> ImportReport:
    """Build session ``name`` from ``image_set`` (see the module docstring); nothing is left
    behind on error. ``space``: the linear RGB space of the images (default: the set's own, or
    ``linear-sRGB``); ``progress(done, total)`` after each frame; ``shadow_fraction``: a sample
    below this fraction of its pixel's third-brightest is in shadow and not valid in its frame
    (`shadow_masks`; 0: none).

    Radiometry: an imported set's light intensities are relative (one unknown common scale:
    DiLiGenT's and sets with all ones are), recorded as ``intensity_scale: relative`` in
    lights.json and ``radiometry`` in session.json's import block, unless ``reference_albedo``
    (`parse_reference_albedo`: ``A`` or ``A:MASK``) gives the albedo of the object or of a
    diffuse target in view: the intensities are then scaled so that its Lambertian albedo
    (photometric stereo, median) reads A, and they are absolute."""
    space = canonical_space(space or image_set.space or "linear-sRGB")
    if response != "auto" and not response.startswith(("debevec:", "robertson:")):
        parse_response(response)  # a misspelt response fails before any image is read
    final = session_path(sessions_dir, name)
    if final.exists():
        raise InputError(f"session {name}: {final} exists already; import into a new --session")
    s = image_set
    n = len(s.files)
    if not 0 <= shadow_fraction < 1:
        raise ConfigError(f"--shadow-fraction {shadow_fraction!r}: allowed 0 (no shadow mask) "
                          "up to below 1")  # fmt: skip
    reference = parse_reference_albedo(reference_albedo, s.root)
    target = None
    if reference is not None and reference[1] is not None:
        target = read_mask(reference[1])
        if target.shape != s.mask.shape or not (target & s.mask).any():
            raise InputError(f"{reference[1]}: the reference target's mask must have the images' "
                             "size and overlap the object mask")  # fmt: skip
    choice = check_response(s, response)
    staging_root = Path(sessions_dir) / ".importing" / str(os.getpid())  # one per process
    staging = staging_root / name
    if staging.exists():
        shutil.rmtree(staging)
    provenance = {
        "source": str(s.root.resolve()),
        "layout": s.layout,
        "files": {_relative(p, s.root): sha256_file(p) for p in s.inputs},
        "response": choice.response.to_dict(),
        "response_how": choice.how,
        "metadata_encoding": choice.metadata,
        "response_check": choice.check,
        "warnings": choice.warnings + list(s.notes),
        "light_frame_note": "directions converted to rig's world frame (docs/formats.md)",
    }
    info = {"plan_name": "import", "state": "complete", "planned_frames": n, "import": provenance}
    try:
        session = open_session(
            staging_root, name, create=True, info=info, purpose="rig session import"
        )
        with session:
            totals, grey, valid = _write_session(session, s, choice.response, space, progress,
                                                 shadow_fraction)  # fmt: skip
            radiometry = {"scale": "relative",
                          "how": "imported light intensities: relative (one unknown common "
                                 "scale); give --reference-albedo to make them absolute"}  # fmt: skip
            if reference is not None:
                lights = s.directions * s.intensities.mean(axis=1, keepdims=True)
                ps = photometric_stereo(np.stack(grey), lights, s.mask, valid=valid)
                where = s.mask & ps.mask if target is None else target & s.mask & ps.mask
                factor = reference_scale(ps.albedo, where, reference[0])
                radiometry = {"scale": "absolute", "scale_factor": factor,
                              "how": f"--reference-albedo {reference_albedo}: the intensities x "
                                     f"{factor:.6g} make the median Lambertian albedo of "
                                     f"{'the target' if target is not None else 'the object'} "
                                     f"{reference[0]:g}"}  # fmt: skip
            normals_how = _write_calibration(session, s, choice.response, space, grey, valid,
                                             radiometry)  # fmt: skip
            session.update_info(**{"import": {**provenance, "normals": normals_how,
                                              "radiometry": radiometry}})  # fmt: skip
        os.replace(staging, final)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    finally:
        with contextlib.suppress(OSError):
            staging_root.rmdir()
            staging_root.parent.rmdir()
    return ImportReport(final, n, choice.response.name, choice.how, normals_how, space,
                        totals[0], totals[1], tuple(provenance["warnings"]), totals[2],
                        radiometry)  # fmt: skip


def _relative(path: Path, root: Path) -> str:
    try:
        return path.resolve().relative_to(root.resolve()).as_posix()
    except ValueError:
        return str(path.resolve())


def _group(k: int) -> str:
    return f"{IMPORT_BLOCK}-a0-led{k:03d}"


def shadow_masks(grey: np.ndarray, valid: np.ndarray, mask: np.ndarray,
                 fraction: float = SHADOW_FRACTION) -> np.ndarray:  # fmt: skip
    """(N, H, W) bool: the object pixels (``mask``) in shadow in each frame, attached or cast:
    linear grey values (N, H, W) below ``fraction`` of the pixel's third-brightest valid value
    over the frames (the third, so a highlight does not set the level; NOTES.md: 5% of the
    Lambertian maximum removes the shadow bias of photometric stereo). ``valid`` (N, H, W) the
    frames' other validity (not clipped, not near black)."""
    g = np.where(valid, grey, -np.inf)
    k = min(3, g.shape[0])
    ref = np.sort(g, axis=0)[-k]
    ref = np.where(np.isfinite(ref), ref, 0.0)
    return mask[None] & (grey < fraction * ref[None]) & (ref[None] > 0)


def _write_session(session, s: ImageSet, response: Response, space: str, progress,
                   shadow_fraction: float = SHADOW_FRACTION):  # fmt: skip
    import cv2

    index, totals = {}, [0, 0, 0]
    linear, clips, blacks, bits = [], [], [], None
    for k, path in enumerate(s.files):
        step = _group(k)
        img = read_image(path)
        suffix = path.suffix.lower()
        incoming = session.incoming_path(step, ".png" if suffix == ".tga" else suffix)
        if suffix == ".tga":  # kept losslessly in a format the session verifies
            cv2.imwrite(str(incoming), img.raw[..., ::-1])
        else:
            shutil.copyfile(path, incoming)
        rec = {"block": IMPORT_BLOCK, "group": step, "angle_deg": 0.0, "lights": f"led:{k}",
               "source_file": path.name, "source_sha256": sha256_file(path)}  # fmt: skip
        session.commit_frame(step, incoming, rec)
        linear.append(response.to_linear(img.code).astype(np.float32))
        bits = img.bits
        clipped, black = pixel_validity(img.code, img.bits)
        clips.append(clipped)
        blacks.append(black)
        if progress is not None:
            progress(k + 1, len(s.files))
    shadow = shadow_masks(np.stack([im.mean(axis=2) for im in linear]),
                          ~(np.stack(clips) | np.stack(blacks)), s.mask, shadow_fraction)  # fmt: skip
    (session.path / "processed").mkdir(exist_ok=True)
    for k, step in enumerate(_group(k) for k in range(len(s.files))):
        clipped, black = clips[k], blacks[k]
        rel = f"processed/{step}.exr"
        entry = {"file": rel, "block": IMPORT_BLOCK, "angle_deg": 0.0, "lights": f"led:{k}",
                 "board_view": None, "environment": False, "exposures_s": None,
                 "frames": [session.frames[step].file],
                 "sources": [session.frames[step].sha256], "space": space, "method": "import",
                 "response": response.name, "units": UNITS}  # fmt: skip
        entry["saturated_pixels"] = int(clipped.sum())
        # per-frame validity: clipped, near black (integer images) or in shadow: weight 0 there
        ok = ~(clipped | black | shadow[k])
        if bits is not None or not ok[s.mask].all():
            vrel = f"processed/{step}-valid.png"
            if not cv2.imwrite(str(session.path / vrel), ok.astype(np.uint8) * 255):
                raise InputError(f"session {session.name}: cannot write {vrel}")
            session.record_file(vrel, group=step, what="valid-mask")
            entry["valid"] = vrel
        entry["clipped_pixels"] = int((clipped & s.mask).sum())
        entry["near_black_pixels"] = int((black & ~clipped & s.mask).sum())
        entry["shadowed_pixels"] = int((shadow[k] & ~black & ~clipped).sum())
        totals[0] += entry["clipped_pixels"]
        totals[1] += entry["near_black_pixels"]
        totals[2] += entry["shadowed_pixels"]
        meta = {f"rig:{key}": json.dumps(v) for key, v in entry.items() if key != "sources"}
        write_exr(session.path / rel, linear[k], meta)
        session.record_file(rel, group=step, what="hdr")
        index[step] = entry
    doc = json.dumps({"units": UNITS, "groups": index}, indent=1, sort_keys=True).encode()
    session.commit_file("processed/index.json", doc, what="index")
    grey = [np.where(ok, im.mean(axis=2), 0.0).astype(np.float32) for im, ok in
            zip(linear, valid_stack(clips, blacks, shadow), strict=True)]  # fmt: skip
    return totals, grey, valid_stack(clips, blacks, shadow)


def valid_stack(clips, blacks, shadow) -> np.ndarray:
    """(N, H, W) bool: valid in each frame (neither clipped, near black nor shadowed)."""
    return ~(np.stack(clips) | np.stack(blacks) | shadow)


def _write_calibration(session, s: ImageSet, response: Response, space: str, grey, valid,
                       radiometry: dict) -> str:  # fmt: skip
    calib = session.path / "calibration"
    n = len(s.files)
    highlight = np.full((n, 2), np.nan)
    if s.chrome:
        import cv2

        for k, path in enumerate(s.chrome):
            lin = response.to_linear(read_image(path).code).astype(np.float32)
            write_exr(calib / f"chrome-{k:03d}.exr", lin, {"rig:source": json.dumps(path.name)})
            session.record_file(f"calibration/chrome-{k:03d}.exr", what="chrome-ball image")
        cv2.imwrite(str(calib / "chrome-mask.png"), s.chrome_mask.astype(np.uint8) * 255)
        session.record_file("calibration/chrome-mask.png", what="chrome-ball mask")
        dirs, highlight = _chrome_directions(calib)
        s = dataclasses.replace(s, directions=dirs)
    cal = LightCalibration(
        ball_directions=s.directions, positions=None, directions=s.directions,
        irradiance=s.intensities, reference=None, found=np.ones(n, bool),
        highlight_px=highlight, fit_residual=None,
        refined=None,
    )  # fmt: skip
    source = "chrome-ball images (orthographic)" if s.chrome else "import"
    if radiometry.get("scale_factor"):  # --reference-albedo: absolute intensities
        cal = dataclasses.replace(cal, irradiance=s.intensities * radiometry["scale_factor"])
    write_json(calib / "lights.json", lights_doc(cal, angle_deg=0.0, source=source,
               distant=True, space=space, advice=[],
               intensity_scale=radiometry["scale"]))  # fmt: skip
    session.record_file("calibration/lights.json", what="lights")
    if s.camera is not None:
        write_json(calib / "camera.json", s.camera)
        session.record_file("calibration/camera.json", what="camera")
    normals, how = s.normals, "given"
    if normals is None:
        normals = photometric_normals(grey, s.directions, s.intensities, s.mask, valid=valid)
        how = "Lambertian photometric stereo"
    _write_normals(session, normals, how)
    return how


def _write_normals(session, normals: np.ndarray, how: str) -> None:
    meta = {"rig:angle_deg": repr(0.0), "rig:method": json.dumps(how)}
    write_exr(session.path / "calibration" / "normals.exr", normals.astype(np.float32), meta)
    session.record_file("calibration/normals.exr", what="normals")


def photometric_normals(images, directions, intensities, mask, valid=None) -> np.ndarray:
    """World normals (H, W, 3), 0 outside ``mask``, by Lambertian photometric stereo of linear
    images (N of (H, W) or (H, W, 3)) under distant lights (unit directions (N, 3), per-channel
    intensities (N, 3)), each sample used only where ``valid`` (N, H, W) (None: everywhere;
    invalid samples may also be 0, below the shadow threshold)."""
    full = np.stack([np.asarray(im, np.float32) for im in images])
    lights = np.asarray(directions) * np.asarray(intensities).mean(axis=1, keepdims=True)
    ps = photometric_stereo(full, lights, mask, valid=valid)
    return np.where(mask[..., None], np.asarray(ps.normals, float), 0.0)


def parse_reference_albedo(spec: str | None, root: Path | None = None):
    """``--reference-albedo``: None, ``A`` (the object's median diffuse albedo, in (0, 1]) or
    ``A:MASK`` (a known diffuse target: the pixels of image MASK, relative to the set's folder)
    -> None or (A, mask path or None)."""
    if spec is None:
        return None
    value, _, mask = str(spec).partition(":")
    try:
        a = float(value)
    except ValueError:
        a = math.nan
    if not 0 < a <= 1:
        raise ConfigError(f"--reference-albedo {spec!r}: the albedo must be a number in (0, 1], "
                          "optionally followed by :MASK (an image of the diffuse target)")  # fmt: skip
    path = None
    if mask:
        path = Path(mask) if root is None or Path(mask).is_absolute() else Path(root) / mask
        _need(path, "the reference target's mask")
    return a, path


def reference_scale(albedo: np.ndarray, target: np.ndarray, value: float) -> float:
    """The factor taking relative light intensities to absolute ones: Lambertian albedo
    (H, W, C) measured with the relative intensities, its median (channel mean) over
    ``target`` (H, W) should read ``value``; intensities x factor give that."""
    a = np.asarray(albedo, float).mean(axis=2)[np.asarray(target, bool)]
    a = a[np.isfinite(a) & (a > 0)]
    if a.size == 0:
        raise InputError("--reference-albedo: no lit pixel of the reference target")
    return float(np.median(a)) / float(value)


def _chrome_directions(calib: Path):
    import cv2

    images = [read_exr(p) for p in sorted(calib.glob("chrome-[0-9]*.exr"))]
    mask = cv2.imread(str(calib / "chrome-mask.png"), cv2.IMREAD_GRAYSCALE) > 127
    dirs, _, px, _ = directions_from_chrome(images, mask)
    return dirs, px


def calibrate_imported(session, step: str | None = None, *, refine: bool = False,
                       materials: int = 2, basis: str = "halfdiff", progress=None) -> list[str]:  # fmt: skip
    """`rig calibrate [STEP]` on an imported session: ``lights`` again from its chrome-ball
    images (calibration/chrome-*.exr), ``normals`` again by photometric stereo of its frames
    with calibration/lights.json (all steps: only when the import did not get normals); there is
    no board, turntable or environment for ``camera``, ``turntable``, ``probe``."""
    import cv2

    calib = session.path / "calibration"
    info = session.info().get("import", {})
    what = f"session {session.name} is an imported image set ({info.get('layout')} layout)"
    lines = []
    for st in [step] if step else ["lights", "normals"]:
        if st in ("camera", "turntable", "probe"):
            raise CalibrationError(
                f"{st}: {what}: it has no calibration board, turntable or environment frames; "
                "its camera is the default orthographic one (or the exported session's)"
            )
        cal, doc = read_lights(calib / "lights.json")
        if st == "lights":
            if not list(calib.glob("chrome-[0-9]*.exr")):
                if step:
                    raise CalibrationError(
                        f"lights: {what} with its light directions; it has no chrome-ball images "
                        "to calibrate them from (a plain set's chrome/ folder)"
                    )
                lines.append("lights: the imported light directions (no chrome-ball images)")
                continue
            dirs, px = _chrome_directions(calib)
            moved = np.degrees(np.arccos(np.clip(np.sum(dirs * cal.directions, axis=1), -1, 1)))
            new = LightCalibration(dirs, None, dirs, cal.irradiance, None, np.ones(len(dirs), bool),
                                   px, None)  # fmt: skip
            write_json(calib / "lights.json", {**doc, **lights_doc(new)})
            session.record_file("calibration/lights.json", what="lights")
            lines.append(
                f"lights: {len(dirs)} of {len(dirs)} highlights found on the chrome ball "
                f"(orthographic); directions moved by at most {moved.max():.3f} deg"
            )
        elif st == "normals":
            if not step and info.get("normals") == "given":
                lines.append("normals: the imported normal map (given with the set)")
                continue
            index = json.loads((session.path / "processed" / "index.json").read_text("utf-8"))
            mask = np.linalg.norm(read_exr(calib / "normals.exr"), axis=2) >= 0.5
            if refine:
                lines += _refine_imported(session, index, cal, doc, mask, materials, basis,
                                          progress)  # fmt: skip
                continue
            images = []
            for g in sorted(index["groups"].values(), key=lambda g: g["lights"]):
                img = np.asarray(read_exr(session.path / g["file"]), float)
                if g.get("valid"):
                    ok = cv2.imread(str(session.path / g["valid"]), cv2.IMREAD_GRAYSCALE) > 127
                    img = np.where(ok[..., None], img, 0.0)
                images.append(img.mean(axis=2).astype(np.float32))
            order = [int(g["lights"][4:]) for g in sorted(index["groups"].values(),
                                                           key=lambda g: g["lights"])]  # fmt: skip
            normals = photometric_normals(
                images, cal.directions[order], cal.irradiance[order], mask
            )
            _write_normals(session, normals, "Lambertian photometric stereo")
            lines.append(f"normals: normals.exr by photometric stereo of {len(images)} frames")
    return lines


def _refine_imported(session, index, cal, doc, mask, materials, basis_name, progress):
    """``rig calibrate normals --refine`` on an imported set: `calibrate.refine.refine_normals`
    on every object pixel of its frames (each sample where valid), from robust photometric
    stereo; writes normals.exr (refined), normals-lambertian.exr (the start, for the report's
    before / after) and the refined relative intensities into lights.json (the given ones kept
    as ``irradiance_given``)."""
    import cv2

    calib = session.path / "calibration"
    groups = sorted(index["groups"].values(), key=lambda g: int(g["lights"][4:]))
    order = [int(g["lights"][4:]) for g in groups]
    pixels, valid = [], []
    for g in groups:
        img = np.asarray(read_exr(session.path / g["file"]), float)
        ok = np.ones(mask.shape, bool)
        if g.get("valid"):
            ok = cv2.imread(str(session.path / g["valid"]), cv2.IMREAD_GRAYSCALE) > 127
        pixels.append(img[mask])
        valid.append(ok[mask])
    given = np.asarray(cal.irradiance, float)[order]
    r = refine_normals(np.stack(pixels), np.stack(valid), np.asarray(cal.directions)[order],
                       given, make_basis(basis_name), n_materials=materials,
                       progress=progress, refine_directions=True)  # fmt: skip
    start, refined = np.zeros((*mask.shape, 3)), np.zeros((*mask.shape, 3))
    start[mask], refined[mask] = r.start, r.normals
    meta = {"rig:angle_deg": repr(0.0), "rig:method": json.dumps("Lambertian photometric stereo")}
    write_exr(calib / "normals-lambertian.exr", start.astype(np.float32), meta)
    session.record_file("calibration/normals-lambertian.exr", what="normals before refinement")
    how = (f"refined with the material (calibrate.refine: albedo map + {materials} materials, "
           f"{len(r.history)} iterations) from Lambertian photometric stereo")  # fmt: skip
    _write_normals(session, refined, how)
    from calibrate.plots import plot_normals_change  # matplotlib: only when refining

    plot_normals_change(start, refined, calib / "normals-refine.png")
    session.record_file("calibration/normals-refine.png", what="normals before / after refinement")
    irr = np.asarray(cal.irradiance, float).copy()
    irr[order] = r.intensities
    dirs = np.asarray(cal.directions, float).copy()
    dirs[order] = r.directions
    new = dataclasses.replace(cal, irradiance=irr, directions=dirs)
    write_json(calib / "lights.json", {**doc, **lights_doc(new),
               "irradiance_given": np.asarray(cal.irradiance, float).tolist(),
               "directions_given": np.asarray(cal.directions, float).tolist(),
               "directions_source": "refined from the highlights and shading by rig calibrate "
                                    "normals --refine",
               "irradiance_source": "refined from the images by rig calibrate normals --refine "
                                    "(relative: the given mean kept per channel)",
               "refine_history": list(r.history)})  # fmt: skip
    session.record_file("calibration/lights.json", what="lights")
    info = session.info().get("import", {})
    session.update_info(**{"import": {**info, "normals": how}})
    change = angle_deg(r.normals, r.start)
    moved = np.abs(r.intensities / given - 1.0).max()
    turned = angle_deg(r.directions, np.asarray(cal.directions, float)[order])
    return [f"normals: refined at {int(mask.sum())} pixels; they moved from the Lambertian ones by "
            f"{np.median(change):.2f} deg (median), {np.percentile(change, 95):.2f} deg (95th "
            f"percentile); light intensities changed by up to {moved:.1%} (relative), directions "
            f"by up to {turned.max():.2f} deg; residual "
            f"{r.history[-1]['relative_residual']:.2%}; wrote normals.exr and "
            "normals-lambertian.exr (before)"]  # fmt: skip


# -------------------------------------------------------------------------------- exporting
@dataclass(frozen=True)
class ExportReport:
    """What `export_diligent` wrote and what it left out."""

    folder: Path
    images: int
    image_format: str
    dropped: dict[str, int]
    notes: tuple[str, ...]


def export_diligent(session_root: str | Path, out: str | Path, *, image_format: str = "exr"):
    """Write a session's single-LED frames at its first turntable angle as a DiLiGenT folder.

    ``image_format``: ``exr`` (float32, lossless: the processed frames bit for bit) or ``png16``
    (16-bit PNG of value / peak, peak the brightest object pixel (the mask) of all frames, so
    the object spans the codes; brighter pixels elsewhere, e.g. a chrome ball's highlight, clip
    at 65535; light_intensities.txt
    holds irradiance / peak so intensities x image stay in the session's units; quantisation
    half a code, peak / 131070). DiLiGenT holds distant lights only: LED positions (near field),
    environment frames, groups of LEDs and other turntable angles are left out (counted in
    ``dropped``). The folder is written beside ``out`` and renamed into place when complete.
    """
    import scipy.io

    if image_format not in ("exr", "png16"):
        raise ConfigError(f"image format {image_format!r} is unknown; valid: exr, png16")
    root = Path(session_root)
    out = Path(out)
    if out.exists():
        raise InputError(f"{out}: exists already; export into a new folder")
    index_path = _need(root / "processed" / "index.json", "run `rig process` first")
    groups = json.loads(index_path.read_text("utf-8")).get("groups", {})
    lights, _ = read_lights(
        _need(root / "calibration" / "lights.json", "run `rig calibrate lights`")
    )
    normals = np.asarray(read_exr(_need(root / "calibration" / "normals.exr",
                                        "run `rig calibrate normals`")), float)  # fmt: skip
    camera = None
    if (root / "calibration" / "camera.json").is_file():
        _, camera = read_camera(root / "calibration" / "camera.json")
    mask = np.linalg.norm(normals, axis=2) >= 0.5
    chosen, dropped = [], {}
    angles = sorted({float(g.get("angle_deg") or 0.0) for g in groups.values()}, key=abs)
    for name in sorted(groups):
        g = groups[name]
        lights_of = g.get("lights")
        why = None
        if g.get("board_view") is not None:
            why = "calibration board in view"
        elif g.get("environment"):
            why = "environment lighting (DiLiGenT holds distant point lights only)"
        elif not (isinstance(lights_of, str) and lights_of.startswith("led:")):
            why = f"light pattern {lights_of!r} (one light per image only)"
        elif float(g.get("angle_deg") or 0.0) != angles[0]:
            why = "another turntable angle (one view per DiLiGenT set)"
        elif not lights.found[int(lights_of[4:])]:
            why = "LED not calibrated"
        if why:
            dropped[why] = dropped.get(why, 0) + 1
            continue
        chosen.append((name, int(lights_of[4:]), g))
    if not chosen:
        raise InputError(f"{root}: no single-LED frame to export ({dropped})")
    notes = []
    if lights.positions is not None and np.any(np.isfinite(lights.positions)):
        notes.append(
            "the LEDs' calibrated positions (near field) are not exported: DiLiGenT holds "
            "distant lights (directions toward the LEDs from the object centre)"
        )
    to_cam = _camera_to_world(camera).T  # world -> DiLiGenT camera frame
    images = [np.asarray(read_exr(root / g["file"]), np.float32) for _, _, g in chosen]
    irr = np.asarray(lights.irradiance, float)[[k for _, k, _ in chosen]]
    peak = max(float(im[mask].max()) for im in images)  # the object's, not a highlight's
    tmp = out.with_name(f".{out.name}.part")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        names = []
        for j, im in enumerate(images, 1):
            if image_format == "exr":
                from capture.exr import write_exr

                names.append(f"{j:03d}.exr")
                write_exr(tmp / names[-1], im)
            else:
                import cv2

                names.append(f"{j:03d}.png")
                code = np.rint(np.clip(np.asarray(im, float) / peak, 0.0, 1.0) * 65535)
                code = code.astype(np.uint16)
                cv2.imwrite(str(tmp / names[-1]), code[..., ::-1])
        scale = 1.0 if image_format == "exr" else peak
        dirs = np.asarray(lights.directions, float)[[k for _, k, _ in chosen]] @ to_cam.T
        (tmp / "filenames.txt").write_text("".join(f"{n}\n" for n in names))
        _write_rows(tmp / "light_directions.txt", dirs)
        _write_rows(tmp / "light_intensities.txt", irr / scale)
        import cv2

        cv2.imwrite(str(tmp / "mask.png"), mask.astype(np.uint8) * 255)
        scipy.io.savemat(str(tmp / "Normal_gt.mat"), {"Normal_gt": normals @ to_cam.T})
        space = {str(g.get("space", "ACEScg")) for _, _, g in chosen}
        side = {"format": "rig-diligent-export/1", "session": str(root.resolve()),
                "space": sorted(space)[0], "units": groups[chosen[0][0]].get("units"),
                "camera": camera, "image_format": image_format, "peak": peak,
                "groups": [n for n, _, _ in chosen], "dropped": dropped, "notes": notes}  # fmt: skip
        (tmp / EXPORT_SIDECAR).write_text(json.dumps(side, indent=1, sort_keys=True))
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return ExportReport(out, len(chosen), image_format, dropped, tuple(notes))


def _write_rows(path: Path, rows: np.ndarray) -> None:
    path.write_text("".join(" ".join(f"{v:.17g}" for v in r) + "\n" for r in rows))


__all__ = [
    "LAYOUTS",
    "LIGHT_FRAMES",
    "ExportReport",
    "ImageSet",
    "ImportReport",
    "ResponseChoice",
    "calibrate_imported",
    "check_response",
    "choose_response",
    "export_diligent",
    "import_image_set",
    "photometric_normals",
    "read_diligent",
    "read_image_set",
    "read_plain",
    "response_from_spec",
]

"""Multi-frame measurements and their normal equations (DESIGN.md section 3, issue 6).

Every frame of a capture (a light-stage LED, a turntable turn, a video frame under probed
lighting) is a `Frame`: measured pixels (P, C), world normals (P, 3), view directions (P, 3) and
the lighting it was taken under (an `Environment` or calibrated LEDs as `PointLights`). Each
frame contributes P rows of the system A x = b of every colour channel (A from
`reconstruct.system.assemble`).

Two ways to hold the rows, chosen by `choose_mode` from the size of the stacked A:

* ``stacked``: all rows in memory, A (C, N, J) and b (C, N): the folds of lambda's
  cross-validation are cut from the rows and the fit's residual is computed from A itself;
  SpaRSA iterates on A, or on A^T A formed in one product when A is tall (N >= 2 J, each
  iteration then costs J^2 instead of 2 N J, as in `reconstruct.fit`).
* ``streamed``: the normal equations A^T A (C, J, J), A^T b (C, J) and b^T b (C,) summed frame
  by frame (`NormalEquations`), so memory is O(C J^2) however many frames there are; SpaRSA only
  needs products with A^T A (||A dx||^2 = dx^T A^T A dx).

Frames are grouped in batches of ``batch_size`` frames; each batch is summed in frame order and
the batch partials are summed along a fixed binary tree (`tree_sum`). `reconstruct.distributed`
runs the very same batches and tree as Dask tasks, which is why a Dask run equals the
single-process run to rounding (in practice bit for bit).

A frame's rows are weighted by ``sqrt(weight)`` (``weight`` = 1 / noise variance, relative: one
number per frame, or one per pixel (P,) for shot noise, see `shot_noise_weights`), so the
least-squares term is sum_f sum_p weight_fp (A_fp x - b_fp)^2.

Pure numpy: no files, no printing; ``progress`` callbacks report frames done.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from reconstruct.envmap import Environment, PointLights, direction_to_latlong
from rig.errors import ConfigError, InputError

Lighting = Environment | PointLights
Progress = Callable[[int, int], None]
"""progress(frames_done, frames_total)"""

MODES = ("auto", "stacked", "streamed")
DEFAULT_BATCH_FRAMES = 8
DEFAULT_CHUNK_PIXELS: int | None = None
"""None: rows per chunk from `WORK_BUDGET_BYTES` and the lighting's number of directions."""
WORK_BUDGET_BYTES = 32 << 20
BYTES_PER_POINT = 256  # working memory of `system.assemble` per (pixel, direction), measured
MAX_CHUNK_PIXELS = 8192


def auto_chunk_pixels(lighting: Lighting, budget: int = WORK_BUDGET_BYTES) -> int:
    """Rows of A assembled at once so that the assembly's working memory (about
    BYTES_PER_POINT per pixel and lighting direction) stays near ``budget`` bytes."""
    n_dirs = max(1, int(np.count_nonzero(np.any(lighting.weighted != 0, axis=1))))
    return int(np.clip(budget // (BYTES_PER_POINT * n_dirs), 16, MAX_CHUNK_PIXELS))


@dataclass(frozen=True, eq=False)
class Frame:
    """One measurement: P pixels of one image under one lighting.

    pixels (P, C) linear radiance; normals (P, 3) world unit normals; views (P, 3) world unit
    directions toward the camera, or None for the default orthographic camera (0, 0, 1);
    lighting an `Environment` or `PointLights` with C channels; weight > 0 the relative inverse
    noise variance of the frame, a number or one per pixel (P,) (rows are scaled by
    sqrt(weight)).
    """

    pixels: np.ndarray
    normals: np.ndarray
    lighting: Lighting
    views: np.ndarray | None = None
    weight: float | np.ndarray = 1.0
    name: str = ""

    def __post_init__(self):
        who = f"frame {self.name!r}" if self.name else "frame"
        b = np.asarray(self.pixels, dtype=float)
        if b.ndim == 1:
            b = b[:, None]
        n = np.asarray(self.normals, dtype=float)
        if b.ndim != 2 or n.ndim != 2 or n.shape != (b.shape[0], 3):
            raise InputError(
                f"{who}: pixels {np.shape(self.pixels)} and normals {np.shape(self.normals)} "
                "do not match; expected (P, C) and (P, 3)"
            )
        if b.shape[0] == 0:
            raise InputError(f"{who}: has no pixels (empty mask?)")
        if not np.all(np.isfinite(b)):
            raise InputError(f"{who}: pixels contain NaN or infinite values")
        if not np.all(np.isfinite(n)):
            raise InputError(f"{who}: normals contain NaN or infinite values")
        if not isinstance(self.lighting, Environment | PointLights):
            raise InputError(
                f"{who}: lighting is a {type(self.lighting).__name__}; "
                "expected an Environment or PointLights"
            )
        c = self.lighting.weighted.shape[1]
        if b.shape[1] != c:
            raise InputError(
                f"{who}: pixels have {b.shape[1]} channel(s) but the lighting has {c}; "
                "they must match"
            )
        object.__setattr__(self, "pixels", b)
        object.__setattr__(self, "normals", n)
        if self.views is not None:
            v = np.asarray(self.views, dtype=float)
            if v.shape == (3,):
                v = np.broadcast_to(v, n.shape)
            if v.shape != n.shape or not np.all(np.isfinite(v)):
                raise InputError(
                    f"{who}: views {np.shape(self.views)} must be finite, (3,) or (P, 3) "
                    f"with P = {n.shape[0]}"
                )
            object.__setattr__(self, "views", v)
        w = np.asarray(self.weight, dtype=float)
        if w.shape not in ((), (n.shape[0],)) or not np.all(np.isfinite(w)) or np.any(w <= 0):
            raise InputError(
                f"{who}: weight must be a finite number > 0 or {n.shape[0]} of them (one per "
                f"pixel), got shape {w.shape}"
            )
        object.__setattr__(self, "weight", float(w) if w.ndim == 0 else w)

    @property
    def n_pixels(self) -> int:
        return self.pixels.shape[0]

    @property
    def n_channels(self) -> int:
        return self.pixels.shape[1]

    @classmethod
    def from_image(
        cls,
        image: np.ndarray,
        normal_map: np.ndarray,
        lighting: Lighting,
        *,
        views: np.ndarray | None = None,
        mask: np.ndarray | None = None,
        weight: float = 1.0,
        name: str = "",
    ) -> Frame:
        """A frame from an image (H, W, C) and a normal map (H, W, 3) of the same size.

        The object is where the normal has length >= 0.5 (DESIGN.md section 2), further limited
        by ``mask`` (H, W) bool if given. ``views`` is None, (3,) or (H, W, 3).
        """
        img = np.asarray(image, dtype=float)
        nm = np.asarray(normal_map, dtype=float)
        if img.ndim == 2:
            img = img[..., None]
        who = f"frame {name!r}" if name else "frame"
        if img.ndim != 3 or nm.ndim != 3 or nm.shape[2] != 3 or img.shape[:2] != nm.shape[:2]:
            raise InputError(
                f"{who}: image {np.shape(image)} and normal map {np.shape(normal_map)} differ "
                "in size; expected (H, W, C) and (H, W, 3) with the same H, W"
            )
        length = np.linalg.norm(np.nan_to_num(nm), axis=2)
        sel = length >= 0.5
        if mask is not None:
            m = np.asarray(mask, dtype=bool)
            if m.shape != sel.shape:
                raise InputError(f"{who}: mask {m.shape} does not match the image {sel.shape}")
            sel &= m
        v = None
        if views is not None:
            v = np.asarray(views, dtype=float)
            v = v if v.shape == (3,) else v[sel]
        n = nm[sel] / length[sel][:, None]
        return cls(img[sel], n, lighting, views=v, weight=weight, name=name)


def shot_noise_weights(pixels: np.ndarray, floor: float = 0.01) -> np.ndarray:
    """Per-pixel weights (P,) for shot-noise-limited pixels (P, C): variance grows with the
    signal, so weight = 1 / max(mean over channels, floor x the frame's mean), normalised to a
    mean of 1. Keeps a frame's few highlight pixels from outweighing the rest of it."""
    s = np.asarray(pixels, dtype=float).mean(axis=1)
    ref = max(float(s.mean()), np.finfo(float).tiny)
    w = 1.0 / np.maximum(s, floor * ref)
    return w / w.mean()


def turntable_frame(
    pixels: np.ndarray,
    normals_object: np.ndarray,
    environment: Environment,
    angle_deg: float,
    *,
    views: np.ndarray | None = None,
    weight: float = 1.0,
    name: str = "",
) -> Frame:
    """A frame taken with the object turned by ``angle_deg`` on the turntable (about +Y),
    expressed in the object's own frame: normals stay the object's, the fixed world
    environment becomes ``environment.rotated_y(-angle)`` and the views turn by -angle too.

    normals_object (P, 3): the normals of the pixels' surface points at angle 0; views None
    (the default camera, (0, 0, 1) in the world) or (P, 3) world directions.
    """
    a = math.radians(float(angle_deg))
    c, s = math.cos(a), math.sin(a)
    rot = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])  # R_y(a), world <- object
    n = np.asarray(normals_object, dtype=float)
    v_world = np.broadcast_to(
        np.array([0.0, 0.0, 1.0]) if views is None else np.asarray(views, float), n.shape
    )
    v_obj = v_world @ rot  # R^T v
    return Frame(
        pixels,
        n,
        environment.rotated_y(-a),
        views=v_obj,
        weight=weight,
        name=name or f"turntable {angle_deg:g} deg",
    )


@runtime_checkable
class FrameSource(Protocol):
    """A lazy, picklable sequence of frames (a session, a video): ``len(source)`` frames and
    ``source.load(i) -> Frame``. Workers of a Dask cluster call ``load`` themselves, so the
    source must be cheap to pickle (paths and settings, not pixels)."""

    def __len__(self) -> int: ...

    def load(self, index: int) -> Frame: ...


Frames = Sequence[Frame] | FrameSource


def get_frame(frames: Frames, index: int) -> Frame:
    """Frame ``index`` of a list of frames or of a `FrameSource`."""
    if isinstance(frames, FrameSource) and not isinstance(frames, Sequence):
        return frames.load(index)
    return frames[index]


@dataclass(frozen=True, eq=False)
class NormalEquations:
    """Normal equations of the weighted least squares, one system per channel.

    ata (C, J, J) = A^T A, atb (C, J) = A^T b, btb (C,) = b^T b, all float64; n_rows the number
    of rows (pixels) summed, n_frames the number of frames.
    """

    ata: np.ndarray
    atb: np.ndarray
    btb: np.ndarray
    n_rows: int = 0
    n_frames: int = 0

    @classmethod
    def zeros(cls, n_channels: int, n_functions: int) -> NormalEquations:
        return cls(
            np.zeros((n_channels, n_functions, n_functions)),
            np.zeros((n_channels, n_functions)),
            np.zeros(n_channels),
        )

    @classmethod
    def from_rows(cls, A: np.ndarray, b: np.ndarray, *, n_frames: int = 1) -> NormalEquations:
        """From rows A (C, P, J) and b (C, P) (any float dtype; products in float64)."""
        A64 = np.asarray(A, dtype=np.float64)
        b64 = np.asarray(b, dtype=np.float64)
        At = A64.transpose(0, 2, 1)
        return cls(
            np.matmul(At, A64),
            np.matmul(At, b64[..., None])[..., 0],
            np.einsum("cp,cp->c", b64, b64),
            n_rows=A64.shape[1],
            n_frames=n_frames,
        )

    @property
    def n_channels(self) -> int:
        return self.ata.shape[0]

    @property
    def n_functions(self) -> int:
        return self.ata.shape[1]

    @property
    def nbytes(self) -> int:
        return self.ata.nbytes + self.atb.nbytes + self.btb.nbytes

    def __add__(self, other: NormalEquations) -> NormalEquations:
        if not isinstance(other, NormalEquations):
            return NotImplemented
        if other.ata.shape != self.ata.shape:
            raise InputError(
                f"normal equations: cannot add shapes {other.ata.shape} and {self.ata.shape}"
            )
        return NormalEquations(
            self.ata + other.ata,
            self.atb + other.atb,
            self.btb + other.btb,
            self.n_rows + other.n_rows,
            self.n_frames + other.n_frames,
        )

    def residual_sq(self, x: np.ndarray) -> np.ndarray:
        """||A x_c - b_c||^2 per channel for coefficients x (C, J), from the normal equations."""
        x = np.asarray(x, dtype=float)
        quad = np.einsum("cj,cjk,ck->c", x, self.ata, x)
        return np.maximum(quad - 2.0 * np.einsum("cj,cj->c", x, self.atb) + self.btb, 0.0)

    def channel_residual_sq(self, x: np.ndarray, c: int) -> float:
        """||A_c x - b_c||^2 of channel c for coefficients x (J,)."""
        x = np.asarray(x, dtype=float)
        quad = float(x @ self.ata[c] @ x)
        return max(quad - 2.0 * float(x @ self.atb[c]) + float(self.btb[c]), 0.0)

    def relative_residual(self, x: np.ndarray) -> np.ndarray:
        """||A x - b|| / ||b|| per channel."""
        return np.sqrt(self.residual_sq(x) / np.maximum(self.btb, np.finfo(float).tiny))


def assemble_rows(
    basis: Any,
    normals: np.ndarray,
    views: np.ndarray | None,
    lighting: Lighting,
    *,
    dtype: Any = np.float64,
    chunk_pixels: int | None = None,
) -> np.ndarray:
    """System-matrix rows A (C, P, J): `reconstruct.system.assemble` (the fit engineer's fast
    assembly, compiled for ``halfdiff`` and ``halfdiff_td``)."""
    from reconstruct.system import assemble

    return assemble(basis, normals, views, lighting, dtype=dtype, chunk_pixels=chunk_pixels)


def _default_assemble():
    return assemble_rows


def frame_rows(
    frame: Frame,
    basis: Any,
    *,
    dtype: Any = np.float64,
    chunk_pixels: int | None = DEFAULT_CHUNK_PIXELS,
    pixels: slice | np.ndarray | None = None,
    assemble: Callable | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The weighted rows of one frame: A (C, P, J) in ``dtype`` and b (C, P).

    ``pixels`` selects a subset of the frame's pixels (a slice or index array).
    """
    assemble = assemble or _default_assemble()
    sel = slice(None) if pixels is None else pixels
    normals = frame.normals[sel]
    views = None if frame.views is None else frame.views[sel]
    A = assemble(basis, normals, views, frame.lighting, dtype=dtype, chunk_pixels=chunk_pixels)
    b = frame.pixels[sel].T.astype(dtype)
    if isinstance(frame.weight, np.ndarray):
        s = np.sqrt(frame.weight[sel])
        A = A * s[None, :, None].astype(A.dtype)
        b = b * s[None, :].astype(b.dtype)
    elif frame.weight != 1.0:
        s = math.sqrt(frame.weight)
        A = A * np.asarray(s, dtype=A.dtype)
        b = b * np.asarray(s, dtype=b.dtype)
    return A, b


def frame_normal_equations(
    frame: Frame,
    basis: Any,
    *,
    dtype: Any = np.float64,
    chunk_pixels: int | None = DEFAULT_CHUNK_PIXELS,
    rows: np.ndarray | None = None,
    assemble: Callable | None = None,
) -> NormalEquations:
    """A^T A, A^T b, b^T b of one frame (or of its pixels ``rows``, an index array), assembled
    ``chunk_pixels`` rows at a time (None: `auto_chunk_pixels`) so that at most
    (C, chunk_pixels, J) of A exists at once."""
    step = auto_chunk_pixels(frame.lighting) if chunk_pixels is None else max(1, int(chunk_pixels))
    idx = np.arange(frame.n_pixels) if rows is None else np.asarray(rows, dtype=int)
    total = None
    for start in range(0, len(idx), step):
        A, b = frame_rows(
            frame,
            basis,
            dtype=dtype,
            chunk_pixels=step,
            pixels=idx[start : start + step],
            assemble=assemble,
        )
        part = NormalEquations.from_rows(A, b, n_frames=0)
        del A, b
        total = part if total is None else total + part
    if total is None:  # no rows selected
        J = int(basis.n_functions)
        total = NormalEquations.zeros(frame.n_channels, J)
    return NormalEquations(total.ata, total.atb, total.btb, total.n_rows, 1)


@dataclass(frozen=True, eq=False)
class FoldedNormalEquations:
    """Normal equations split into K folds for cross-validating lambda (`fold_of_rows`):
    ``folds[k]`` holds the rows of fold k; `total` is their sum (all rows)."""

    folds: tuple[NormalEquations, ...]
    by: str = "frame"

    def __add__(self, other: FoldedNormalEquations) -> FoldedNormalEquations:
        if not isinstance(other, FoldedNormalEquations):
            return NotImplemented
        if len(other.folds) != len(self.folds):
            raise InputError(
                f"normal equations: cannot add {len(other.folds)} folds to {len(self.folds)}"
            )
        return FoldedNormalEquations(
            tuple(a + b for a, b in zip(self.folds, other.folds, strict=True)), self.by
        )

    @property
    def n_folds(self) -> int:
        return len(self.folds)

    @property
    def total(self) -> NormalEquations:
        return tree_sum(self.folds)

    def without(self, k: int) -> NormalEquations:
        """All rows except fold k (the training set of fold k)."""
        return tree_sum(f for i, f in enumerate(self.folds) if i != k)


def fold_rule(n_frames: int, n_folds: int) -> str:
    """How rows are split into folds: whole frames (``frame``: frame i in fold i mod K, so the
    held-out error is a prediction under lighting the fit did not see) when there are at least
    K frames, else interleaved pixels (``pixel``: pixel p in fold p mod K)."""
    return "frame" if n_frames >= n_folds else "pixel"


def batch_normal_equations(
    frames: Frames,
    indices: Sequence[int],
    basis: Any,
    *,
    dtype: Any = np.float64,
    chunk_pixels: int | None = DEFAULT_CHUNK_PIXELS,
    n_folds: int = 1,
    fold_by: str = "frame",
    assemble: Callable | None = None,
) -> FoldedNormalEquations:
    """The sum, in frame order, of the normal equations of frames ``indices`` (one batch),
    split into ``n_folds`` folds by ``fold_by`` (`fold_rule`)."""
    if n_folds < 1:
        raise ConfigError(f"cross-validation folds {n_folds} must be >= 1")
    total: FoldedNormalEquations | None = None
    kw = {"dtype": dtype, "chunk_pixels": chunk_pixels, "assemble": assemble}
    for i in indices:
        frame = get_frame(frames, i)
        if n_folds == 1:
            parts = (frame_normal_equations(frame, basis, **kw),)
        elif fold_by == "frame":
            ne = frame_normal_equations(frame, basis, **kw)
            zero = NormalEquations.zeros(ne.n_channels, ne.n_functions)
            parts = tuple(ne if k == i % n_folds else zero for k in range(n_folds))
        else:
            p = np.arange(frame.n_pixels)
            parts = tuple(
                frame_normal_equations(frame, basis, rows=p[p % n_folds == k], **kw)
                for k in range(n_folds)
            )
        part = FoldedNormalEquations(parts, fold_by)
        total = part if total is None else total + part
    if total is None:
        raise InputError("normal equations: a batch has no frames")
    return total


def batches(n_frames: int, batch_size: int = DEFAULT_BATCH_FRAMES) -> list[range]:
    """Consecutive batches of frame indices [0, n_frames), each of ``batch_size`` frames."""
    if batch_size < 1:
        raise ConfigError(f"batch size {batch_size} must be >= 1 frame")
    return [range(s, min(s + batch_size, n_frames)) for s in range(0, n_frames, batch_size)]


def tree_split(n: int) -> int:
    """Where the fixed summation tree splits n >= 2 leaves: the largest power of two < n.

    The tree is the one a streaming binary counter builds, so `tree_sum` can run with O(log n)
    partials alive, and Dask builds the same tree from futures."""
    return 1 << ((n - 1).bit_length() - 1)


def tree_sum(parts: Iterable[Any]) -> Any:
    """Sum a stream of partials (anything with ``+``) along the fixed tree of `tree_split`,
    keeping at most log2(n) + 1 partials in memory."""
    stack: list[tuple[int, Any]] = []  # (number of leaves, partial)
    for p in parts:
        size, acc = 1, p
        while stack and stack[-1][0] == size:
            s, left = stack.pop()
            acc = left + acc
            size += s
        stack.append((size, acc))
    if not stack:
        raise InputError("normal equations: nothing to sum (no frames)")
    _, acc = stack.pop()
    while stack:
        _, left = stack.pop()
        acc = left + acc
    return acc


def accumulate_folds(
    frames: Frames,
    basis: Any,
    *,
    n_folds: int = 1,
    dtype: Any = np.float64,
    chunk_pixels: int | None = DEFAULT_CHUNK_PIXELS,
    batch_size: int = DEFAULT_BATCH_FRAMES,
    progress: Progress | None = None,
    assemble: Callable | None = None,
) -> FoldedNormalEquations:
    """Streamed normal equations of all frames in one process, split into folds: per batch (in
    frame order), then along the fixed tree. Memory: O(K C J^2 log(n_batches)) plus one chunk
    of A."""
    n = len(frames)
    if n == 0:
        raise InputError("multi-frame fit: no frames")
    fold_by = fold_rule(n, n_folds)
    done = 0

    def parts():
        nonlocal done
        for idx in batches(n, batch_size):
            part = batch_normal_equations(
                frames,
                idx,
                basis,
                dtype=dtype,
                chunk_pixels=chunk_pixels,
                n_folds=n_folds,
                fold_by=fold_by,
                assemble=assemble,
            )
            done += len(idx)
            if progress is not None:
                progress(done, n)
            yield part

    return tree_sum(parts())


def accumulate(
    frames: Frames,
    basis: Any,
    *,
    dtype: Any = np.float64,
    chunk_pixels: int | None = DEFAULT_CHUNK_PIXELS,
    batch_size: int = DEFAULT_BATCH_FRAMES,
    progress: Progress | None = None,
    assemble: Callable | None = None,
) -> NormalEquations:
    """Streamed normal equations of all frames in one process (`accumulate_folds`, one fold)."""
    return accumulate_folds(
        frames,
        basis,
        dtype=dtype,
        chunk_pixels=chunk_pixels,
        batch_size=batch_size,
        progress=progress,
        assemble=assemble,
    ).folds[0]


def stack_rows(
    frames: Frames,
    basis: Any,
    *,
    dtype: Any = np.float64,
    chunk_pixels: int | None = DEFAULT_CHUNK_PIXELS,
    progress: Progress | None = None,
    assemble: Callable | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """All weighted rows in memory: A (C, N, J) in ``dtype`` and b (C, N), frames in order."""
    n = len(frames)
    if n == 0:
        raise InputError("multi-frame fit: no frames")
    As, bs = [], []
    for i in range(n):
        A, b = frame_rows(
            get_frame(frames, i), basis, dtype=dtype, chunk_pixels=chunk_pixels, assemble=assemble
        )
        As.append(A)
        bs.append(b)
        if progress is not None:
            progress(i + 1, n)
    return np.concatenate(As, axis=1), np.concatenate(bs, axis=1)


def count_rows(frames: Frames) -> int:
    """Rows of the stacked system: exact for in-memory frames; for a `FrameSource`, its
    ``n_rows`` attribute if it has one, else frame 0's pixel count times the number of frames."""
    if isinstance(frames, Sequence) and not isinstance(frames, FrameSource):
        return sum(f.n_pixels for f in frames)
    n_rows = getattr(frames, "n_rows", None)
    if n_rows is not None:
        return int(n_rows)
    return len(frames) * get_frame(frames, 0).n_pixels if len(frames) else 0


def default_memory_limit() -> int:
    """Bytes the stacked A may take: a quarter of physical memory, at most 2 GiB."""
    try:
        phys = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):  # pragma: no cover - non-POSIX
        phys = 8 << 30
    return int(min(phys // 4, 2 << 30))


def stacked_bytes(n_rows: int, n_functions: int, n_channels: int, dtype: Any) -> int:
    """Estimated bytes of the stacked system: A (C, N, J) in dtype plus b (C, N), with the
    solver's working copies (one scaled copy of A)."""
    item = np.dtype(dtype).itemsize
    return int(2 * n_channels * n_rows * n_functions * item + n_channels * n_rows * 8)


@dataclass(frozen=True)
class ModeChoice:
    """Which accumulation mode runs and why (shown in diagnostics and the CLI summary)."""

    mode: str
    reason: str
    stacked_bytes: int
    memory_limit: int
    n_rows: int
    n_frames: int
    extra: dict = field(default_factory=dict)


def _fmt_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024 or unit == "TiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"  # pragma: no cover


def choose_mode(
    n_rows: int,
    n_functions: int,
    n_channels: int,
    *,
    dtype: Any = np.float64,
    mode: str = "auto",
    memory_limit: int | None = None,
    n_frames: int = 0,
) -> ModeChoice:
    """Pick ``stacked`` when the stacked system fits in ``memory_limit`` bytes, else
    ``streamed``; an explicit ``mode`` is honoured (and the reason says so)."""
    if mode not in MODES:
        raise ConfigError(f"multi-frame mode {mode!r} is unknown; valid modes: {', '.join(MODES)}")
    limit = default_memory_limit() if memory_limit is None else int(memory_limit)
    need = stacked_bytes(n_rows, n_functions, n_channels, dtype)
    size = (
        f"stacked A would take {_fmt_bytes(need)} ({n_channels} channels x {n_rows:,} rows x "
        f"{n_functions} functions, {np.dtype(dtype).name})"
    )
    if mode != "auto":
        chosen, reason = mode, f"{mode} requested; {size}"
    elif need <= limit:
        chosen, reason = "stacked", f"{size} <= limit {_fmt_bytes(limit)}"
    else:
        chosen = "streamed"
        reason = (
            f"{size} > limit {_fmt_bytes(limit)}: normal equations of "
            f"{_fmt_bytes(n_channels * (n_functions**2 + n_functions + 1) * 8)} instead"
        )
    return ModeChoice(chosen, reason, need, limit, n_rows, n_frames)


# -- the multi-frame default basis --------------------------------------------------------------

GRAZING_THETA_D_DEG = 60.0
"""Frames "reach grazing theta_d" when some pixel sees light at a difference angle >= this."""
POWER_FRACTION = 0.01
"""Lighting directions carrying less than this fraction of a frame's strongest direction's power
(channel mean of the quadrature weight) do not count as observed."""
WIDE_THETA_D_BASIS = (
    "halfdiff_td",
    {"n_theta_h": 24, "n_theta_d": 8, "n_phi_d": 2, "theta_d": "hat", "cos_floor": 0.02},
)
NARROW_THETA_D_BASIS = ("halfdiff", {"n_theta_h": 24, "n_theta_d": 4, "n_phi_d": 2})


def theta_d_reach(frames: Frames) -> float:
    """The largest difference angle theta_d (degrees) any frame observes: for each frame, half
    the largest angle between a lighting direction that carries >= `POWER_FRACTION` of its
    strongest direction's power and a view direction of the frame (for a pixel whose normal is
    the half vector of the two, theta_d is exactly that half angle). Loads every frame."""
    reach = 0.0
    for i in range(len(frames)):
        f = get_frame(frames, i)
        power = np.abs(f.lighting.weighted).mean(axis=1)
        d = f.lighting.directions[power >= POWER_FRACTION * power.max()]
        v = np.array([[0.0, 0.0, 1.0]]) if f.views is None else np.unique(f.views, axis=0)
        cos = np.clip(d @ v.T, -1.0, 1.0)
        reach = max(reach, 0.5 * math.degrees(math.acos(float(cos.min()))))
    return reach


def frames_basis(frames: Frames) -> Any:
    """The default basis of a multi-frame fit, chosen by how widely the frames observe theta_d.

    * one frame: the single-image default (`reconstruct.bases.DEFAULT_BASIS`, its defaults);
    * frames reaching grazing theta_d (`theta_d_reach` >= `GRAZING_THETA_D_DEG`, e.g. a dome
      with LEDs behind the object): `WIDE_THETA_D_BASIS`, ``halfdiff_td`` with 8 hats in
      theta_d (12.9 deg apart, so a Fresnel rise toward grazing is followed), cos(2 m
      phi_d), m < 2, and the microfacet scale floored at cos 0.02 instead of 0.2 (the rim
      pixels that see grazing theta_d have cos theta_o < 0.2; r = 0.1 plastic under overcast
      3.8% -> 2.9%; on noise-free frames, a low floor amplifies rim noise). Hats rather than the cos(b theta_d) terms: those span a Schlick rise
      exactly but are nearly collinear over [0, 90] deg, and SpaRSA did not reach their least-
      squares fit (6.2% / 7.6% against 1.9% / 4.9% for hats on the r = 0.1 plastic, 96 LEDs);
    * otherwise (e.g. the default bench, LEDs in front only, theta_d <= 45 deg):
      `NARROW_THETA_D_BASIS`, ``halfdiff`` with cos(2 b theta_d), b < 4 and cos(2 m phi_d),
      m < 2, which extrapolates smoothly past the theta_d the frames saw.

    Measured on the simulated bench (bench/bench_multiframe_accuracy.py, docs/benchmarks.md).
    The choice is recorded in the fit's BRDF file like any basis (its name and params).
    """
    from reconstruct.bases import DEFAULT_BASIS, make_basis

    if len(frames) < 2:
        return make_basis(DEFAULT_BASIS)
    name, params = (
        WIDE_THETA_D_BASIS if theta_d_reach(frames) >= GRAZING_THETA_D_DEG else NARROW_THETA_D_BASIS
    )
    return make_basis(name, **params)


# -- the fit ------------------------------------------------------------------------------------

DEFAULT_LAMBDA_GRID = (1e-1, 3e-2, 1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 3e-6, 1e-6)
"""Candidate lambdas for ``lam='auto'``, as fractions of lambda_max (those of
`reconstruct.fit.AUTO_FRACTIONS`, the single-image fit)."""


@dataclass(frozen=True, eq=False)
class MultiFrameFit:
    """Outcome of `fit_frames`.

    coefficients (C, J); results the per-channel `SparsaResult`; lam (C,) the absolute
    lambda used and lambda_fraction the fraction of lambda_max (when chosen that way); choice the
    `ModeChoice` (which mode ran and why); cv_error (C, G) the held-out squared error per
    candidate of ``lambda_grid``, relative to the held-out b^T b and summed over folds (empty
    unless ``lam='auto'``; the fraction with the smallest sum over channels is used for all
    channels); relative_residual (C,)
    ||A x - b|| / ||b|| over all rows; n_frames, n_rows; timings in s (``assemble``, ``solve``).
    """

    basis: Any
    coefficients: np.ndarray
    results: tuple
    lam: np.ndarray
    lambda_fraction: float | None
    choice: ModeChoice
    lambda_grid: tuple
    cv_error: np.ndarray
    relative_residual: np.ndarray
    n_frames: int
    n_rows: int
    n_folds: int
    fold_by: str
    timings: dict
    settings: dict = field(default_factory=dict)

    @property
    def brdf(self):
        """The fit as a `reconstruct.fit.FittedBRDF` (evaluates, renders, saves like a
        single-image fit); its diagnostics carry the multi-frame ones under ``multiframe``."""
        from reconstruct.fit import FittedBRDF

        diag = self.diagnostics()
        channels = []
        for summary, rel in zip(diag["channels"], self.relative_residual, strict=True):
            channels.append({**summary, "residual_rel": float(rel)})
        out = {
            "channels": channels,
            "residual_rel": float(np.sqrt(np.mean(self.relative_residual**2))),
            "multiframe": {k: v for k, v in diag.items() if k != "channels"},
        }
        if self.cv_error.size:
            out["auto"] = {
                "fractions": list(self.lambda_grid),
                "holdout_error": self.cv_error.sum(axis=0).tolist(),
                "chosen_fraction": self.lambda_fraction,
            }
        settings = {
            "basis": getattr(self.basis, "name", type(self.basis).__name__),
            "basis_params": dict(getattr(self.basis, "params", {})),
            **self.settings,
            "lambda_kind": "abs" if self.lambda_fraction is None else "fraction",
            "lambda_value": float(self.lam[0])
            if self.lambda_fraction is None
            else self.lambda_fraction,
            "pixels": self.n_rows,
            "frames": self.n_frames,
            "mode": self.choice.mode,
        }
        return FittedBRDF(self.basis, self.coefficients, settings, out)

    def diagnostics(self) -> dict:
        """JSON-able digest: mode and why, lambda choice, residual, per-channel solver summary."""
        return {
            "mode": self.choice.mode,
            "mode_reason": self.choice.reason,
            "stacked_bytes": self.choice.stacked_bytes,
            "memory_limit": self.choice.memory_limit,
            "n_frames": self.n_frames,
            "n_rows": self.n_rows,
            "lambda": [float(v) for v in self.lam],
            "lambda_fraction": self.lambda_fraction,
            "lambda_grid": list(self.lambda_grid),
            "cv_folds": self.n_folds if self.cv_error.size else 0,
            "cv_by": self.fold_by if self.cv_error.size else None,
            "cv_error": self.cv_error.tolist(),
            "relative_residual": [float(v) for v in self.relative_residual],
            "nnz": [int(np.count_nonzero(x)) for x in self.coefficients],
            "channels": [r.summary() for r in self.results],
            "timings_s": dict(self.timings),
            **self.choice.extra,
        }


def _fold_labels(frames: Frames, n_folds: int, fold_by: str) -> np.ndarray:
    labels = []
    for i in range(len(frames)):
        p = get_frame(frames, i).n_pixels
        labels.append(np.full(p, i % n_folds) if fold_by == "frame" else np.arange(p) % n_folds)
    return np.concatenate(labels)


def _penalty(basis: Any) -> np.ndarray:
    pen = getattr(basis, "penalty", None)
    return np.asarray(pen(), dtype=float) if callable(pen) else np.ones(int(basis.n_functions))


def fit_frames(
    frames: Frames,
    basis: Any,
    *,
    lam: Any = "auto",
    mode: str = "auto",
    memory_limit: int | None = None,
    dtype: Any = np.float64,
    chunk_pixels: int | None = DEFAULT_CHUNK_PIXELS,
    batch_size: int = DEFAULT_BATCH_FRAMES,
    n_folds: int = 4,
    lambda_grid: Sequence[float] = DEFAULT_LAMBDA_GRID,
    tol: float = 1e-6,
    max_iter: int = 5000,
    debias: bool = False,
    client: Any = None,
    progress: Progress | None = None,
    assemble: Callable | None = None,
) -> MultiFrameFit:
    """Fit BRDF coefficients (C, J) to every frame: one weighted lasso per colour channel,
    ``min 1/2 sum_f w_f ||A_f x - b_f||^2 + lam sum_j penalty_j |x_j|``, solved by SpaRSA.

    ``mode``: ``auto`` (stacked when the stacked A fits in ``memory_limit`` bytes, see
    `choose_mode`), ``stacked`` or ``streamed``. ``client``: a `distributed.Client`; the
    normal equations are then accumulated as Dask tasks (streamed mode). ``lam``: a number,
    ``'FRACTIONmax'`` or ``'auto'`` (K-fold cross-validation over ``lambda_grid`` fractions of
    lambda_max, folds of whole frames when there are >= K frames: held-out lighting).
    ``basis``: a basis object, a registered name (its defaults) or ``'auto'``: chosen from the
    frames by `frames_basis` (how widely they observe theta_d).
    """
    from reconstruct.sparsa import Gram, parse_lambda, sparsa

    t0 = time.perf_counter()
    n = len(frames)
    if n == 0:
        raise InputError("multi-frame fit: no frames")
    if isinstance(basis, str):
        from reconstruct.bases import make_basis

        basis = frames_basis(frames) if basis == "auto" else make_basis(basis)
    first = get_frame(frames, 0)
    C, J = first.n_channels, int(basis.n_functions)
    n_rows = count_rows(frames)
    kind, value = parse_lambda(lam)
    auto = kind == "auto"
    if auto and n_folds < 2:
        raise ConfigError(f"lambda 'auto' needs >= 2 cross-validation folds, not {n_folds}")
    grid = tuple(float(g) for g in lambda_grid)
    if auto and (not grid or any(not 0 < g < 1 for g in grid)):
        raise ConfigError(f"lambda grid {grid} must be fractions of lambda_max in (0, 1)")
    K = n_folds if auto else 1
    fold_by = fold_rule(n, K)
    if client is not None:
        if mode == "stacked":
            raise ConfigError(
                "multi-frame mode 'stacked' cannot run on a Dask cluster; use 'streamed' or 'auto'"
            )
        choice = choose_mode(
            n_rows, J, C, dtype=dtype, mode="streamed", memory_limit=memory_limit, n_frames=n
        )
        choice = ModeChoice(
            "streamed",
            "Dask scheduler given: normal equations accumulated as Dask tasks; "
            + choice.reason.removeprefix("streamed requested; "),
            choice.stacked_bytes,
            choice.memory_limit,
            n_rows,
            n,
            {"engine": "dask"},
        )
    else:
        choice = choose_mode(
            n_rows, J, C, dtype=dtype, mode=mode, memory_limit=memory_limit, n_frames=n
        )
        choice = ModeChoice(
            choice.mode,
            choice.reason,
            choice.stacked_bytes,
            choice.memory_limit,
            n_rows,
            n,
            {"engine": "local"},
        )
    kw = {"dtype": dtype, "chunk_pixels": chunk_pixels, "assemble": assemble}
    A = b = None
    if choice.mode == "stacked":
        A, b = stack_rows(frames, basis, progress=progress, **kw)
        if auto:
            lab = _fold_labels(frames, K, fold_by)
            folded = FoldedNormalEquations(
                tuple(NormalEquations.from_rows(A[:, lab == k], b[:, lab == k]) for k in range(K)),
                fold_by,
            )
        else:
            folded = None
    elif client is not None:
        from reconstruct.distributed import accumulate_dask_folds

        folded = accumulate_dask_folds(
            frames, basis, client=client, n_folds=K, batch_size=batch_size, progress=progress, **kw
        )
    else:
        folded = accumulate_folds(
            frames, basis, n_folds=K, batch_size=batch_size, progress=progress, **kw
        )
    total = folded.total if folded is not None else None
    t1 = time.perf_counter()

    weights = _penalty(basis)
    opts = {"weights": weights, "tol": tol, "max_iter": max_iter}

    def gram(ne: NormalEquations, c: int) -> Gram:
        return Gram(ne.ata[c], ne.atb[c], float(ne.btb[c]), ne.n_rows)

    cv = np.zeros((C, len(grid))) if auto else np.zeros((C, 0))
    fraction = value if kind == "fraction" else None
    if auto:
        assert folded is not None
        for c in range(C):
            for k in range(K):
                train, held = folded.without(k), folded.folds[k]
                den = float(held.btb[c]) or 1.0
                x = None
                for g in sorted(grid, reverse=True):  # warm-started from the larger lambda
                    x = sparsa(gram=gram(train, c), lambda_fraction=g, x0=x, **opts).x
                    cv[c, grid.index(g)] += held.channel_residual_sq(x, c) / den
        # one fraction for all channels, as the single-image fit does (errors relative per fold)
        fraction = grid[int(np.argmin(cv.sum(axis=0)))]
    results = []
    lam_c = {"lambda_fraction": fraction} if fraction is not None else {"lam": value}
    for c in range(C):
        if A is not None and A.shape[1] >= 2 * J:
            # tall stacked A: iterate on its normal equations (J^2 per product instead of
            # 2 N J, as `reconstruct.fit` does); the residual below still comes from A
            r = sparsa(gram=Gram.from_matrix(A[c], b[c]), debias=debias, **lam_c, **opts)
        elif A is not None:
            r = sparsa(A[c], b[c], debias=debias, **lam_c, **opts)
        else:
            assert total is not None
            r = sparsa(gram=gram(total, c), debias=debias, **lam_c, **opts)
        results.append(r)
    X = np.stack([r.x for r in results])
    if A is not None:
        res = np.linalg.norm(np.einsum("cpj,cj->cp", A, X) - b, axis=1)
        rel = res / np.maximum(np.linalg.norm(b, axis=1), np.finfo(float).tiny)
        rows_total = A.shape[1]
    else:
        assert total is not None
        rel = total.relative_residual(X)
        rows_total = total.n_rows
    t2 = time.perf_counter()
    return MultiFrameFit(
        basis=basis,
        coefficients=X,
        results=tuple(results),
        lam=np.array([r.lam for r in results]),
        lambda_fraction=fraction,
        choice=choice,
        lambda_grid=grid if auto else (),
        cv_error=cv,
        relative_residual=rel,
        n_frames=n,
        n_rows=int(rows_total),
        n_folds=K,
        fold_by=fold_by,
        timings={"assemble": t1 - t0, "solve": t2 - t1},
        settings={
            "lambda": str(lam),
            "tol": tol,
            "debias": debias,
            "dtype": np.dtype(dtype).name,
            "batch_frames": batch_size,
            "cv_folds": K if auto else 0,
        },
    )


# -- choosing frames by the novelty of their lighting -------------------------------------------


def lighting_signature(lighting: Lighting, height: int = 8) -> np.ndarray:
    """A unit vector (2 height^2,) describing where the light comes from: the lighting's power
    (channel mean of L dw) binned on a coarse (height, 2 height) lat-long grid."""
    w = lighting.weighted.mean(axis=1)
    dirs = lighting.directions
    if isinstance(lighting, Environment) and lighting.height % height == 0:
        grid = lighting.weighted.mean(axis=1).reshape(lighting.height, lighting.width)
        f = lighting.height // height
        sig = grid.reshape(height, f, 2 * height, f).sum(axis=(1, 3)).reshape(-1)
    else:
        r, c = direction_to_latlong(dirs, height, 2 * height)
        ri = np.clip(np.rint(r).astype(int), 0, height - 1)
        ci = np.mod(np.rint(c).astype(int), 2 * height)
        sig = np.zeros(height * 2 * height)
        np.add.at(sig, ri * 2 * height + ci, w)
    norm = np.linalg.norm(sig)
    return sig / norm if norm > 0 else sig


def select_by_novelty(
    signatures: np.ndarray,
    *,
    max_frames: int | None = None,
    min_novelty: float = 0.0,
) -> np.ndarray:
    """Indices of frames chosen greedily by the novelty of their lighting.

    signatures (F, D) unit vectors (`lighting_signature`). Novelty of a frame = 1 - its largest
    cosine similarity with any frame already chosen. Starts from frame 0, then repeatedly takes
    the most novel frame while it is at least ``min_novelty`` novel and fewer than
    ``max_frames`` are chosen. Returned in increasing order.
    """
    s = np.asarray(signatures, dtype=float)
    if s.ndim != 2 or s.shape[0] == 0:
        raise InputError(f"novelty selection: signatures {s.shape} must be (F, D) with F >= 1")
    if not 0.0 <= min_novelty <= 1.0:
        raise ConfigError(f"novelty threshold {min_novelty} must be within [0, 1]")
    limit = s.shape[0] if max_frames is None else int(max_frames)
    if limit < 1:
        raise ConfigError(f"max frames {max_frames} must be >= 1")
    chosen = [0]
    sim = s @ s[0]
    while len(chosen) < limit:
        novelty = 1.0 - sim
        novelty[chosen] = -np.inf
        j = int(np.argmax(novelty))
        if not np.isfinite(novelty[j]) or novelty[j] < min_novelty:
            break
        chosen.append(j)
        sim = np.maximum(sim, s @ s[j])
    return np.array(sorted(chosen), dtype=int)


__all__ = [
    "DEFAULT_BATCH_FRAMES",
    "DEFAULT_CHUNK_PIXELS",
    "DEFAULT_LAMBDA_GRID",
    "GRAZING_THETA_D_DEG",
    "MODES",
    "WORK_BUDGET_BYTES",
    "FoldedNormalEquations",
    "Frame",
    "FrameSource",
    "ModeChoice",
    "MultiFrameFit",
    "NormalEquations",
    "accumulate",
    "accumulate_folds",
    "assemble_rows",
    "auto_chunk_pixels",
    "batch_normal_equations",
    "batches",
    "choose_mode",
    "count_rows",
    "default_memory_limit",
    "fit_frames",
    "fold_rule",
    "frame_normal_equations",
    "frame_rows",
    "frames_basis",
    "get_frame",
    "lighting_signature",
    "select_by_novelty",
    "shot_noise_weights",
    "stack_rows",
    "stacked_bytes",
    "theta_d_reach",
    "tree_split",
    "tree_sum",
    "turntable_frame",
]

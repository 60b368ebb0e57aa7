"""Rows and normal equations of multi-frame fits (DESIGN.md section 3).

A frame's rows are weighted by ``sqrt(weight)`` (``weight`` = 1 / noise variance: one number per
frame or one per pixel), so the least-squares term is sum_f sum_p weight_fp (A_fp x - b_fp)^2.

Two ways to hold the rows (`reconstruct.multiframe.fit.choose_mode` picks by size):

* ``stacked``: all rows in memory, A (C, N, J) and b (C, N) (`stack_rows`);
* ``streamed``: the normal equations A^T A (C, J, J), A^T b (C, J) and b^T b (C,) summed frame
  by frame (`NormalEquations`), so memory is O(C J^2) however many frames there are; SpaRSA only
  needs products with A^T A (||A dx||^2 = dx^T A^T A dx).

Frames are grouped in batches of ``batch_size`` frames; each batch is summed in frame order and
the batch partials are summed along a fixed binary tree (`tree_sum`). `reconstruct.distributed`
runs the very same batches and tree as Dask tasks, which is why a Dask run equals the
single-process run to rounding (in practice bit for bit).

Pure numpy: no files, no printing; ``progress`` callbacks report frames done.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from reconstruct.blas import narrow_product_threads
from reconstruct.multiframe.frames import (
    Frame,
    Frames,
    FrameSource,
    Lighting,
    Progress,
    get_frame,
)
from reconstruct.system import assemble
from rig.errors import ConfigError, InputError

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
        with narrow_product_threads(A64.shape[-1]):  # one BLAS thread for a narrow A
            ata, atb = np.matmul(At, A64), np.matmul(At, b64[..., None])[..., 0]
        return cls(ata, atb, np.einsum("cp,cp->c", b64, b64), n_rows=A64.shape[1],
                   n_frames=n_frames)  # fmt: skip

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
    points: np.ndarray | None = None,
) -> np.ndarray:
    """System-matrix rows A (C, P, J): `reconstruct.system.assemble` (compiled for ``halfdiff``
    and ``halfdiff_td``); ``points`` (P, 3) the surface points for `NearLights`."""
    return assemble(
        basis, normals, views, lighting, dtype=dtype, chunk_pixels=chunk_pixels, points=points
    )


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
    kw = {"dtype": dtype, "chunk_pixels": chunk_pixels}
    if frame.points is not None:
        kw["points"] = frame.points[sel]
    A = assemble(basis, normals, views, frame.lighting, **kw)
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


__all__ = [
    "BYTES_PER_POINT",
    "DEFAULT_BATCH_FRAMES",
    "DEFAULT_CHUNK_PIXELS",
    "MAX_CHUNK_PIXELS",
    "WORK_BUDGET_BYTES",
    "FoldedNormalEquations",
    "NormalEquations",
    "accumulate",
    "accumulate_folds",
    "assemble_rows",
    "auto_chunk_pixels",
    "batch_normal_equations",
    "batches",
    "count_rows",
    "fold_rule",
    "frame_normal_equations",
    "frame_rows",
    "stack_rows",
    "tree_split",
    "tree_sum",
]

"""A session's frames in the report: read through the pipeline (`rig.pipeline.frames`) and shown
measured beside fitted (the session report and its spatial section share them)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np

from rig.pipeline.frames import frames_from_session
from rig.report.html import Figure, figure_png, tonemap

#: environment resolution of the report's re-renders (the fit's default is 64 rows)
REPORT_ENV_HEIGHT = 32


def _session_frames(root: Path, pixels: int | None, env_height: int | None = REPORT_ENV_HEIGHT):
    args = SimpleNamespace(sessions_dir=str(root.parent), session=root.name, pixels=pixels, seed=0,
                           env_height=env_height)  # fmt: skip
    inp = frames_from_session(args)
    return getattr(inp.frames, "source", inp.frames)


def _measured_vs_fitted(source, i, fr, pred, err) -> Figure:
    mask = None
    if hasattr(source, "_normals") and hasattr(source, "entries"):
        mask = source._normals(source.entries[i]["angle"])[0]
    if mask is None or mask.sum() != len(fr.pixels):
        side = int(np.ceil(np.sqrt(len(fr.pixels))))
        mask = np.zeros(side * side, bool)
        mask[: len(fr.pixels)] = True
        mask = mask.reshape(side, side)
    rows, cols = np.nonzero(mask)
    r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1

    def img(values):
        out = np.zeros((*mask.shape, values.shape[1]))
        out[mask] = values
        return out[r0:r1, c0:c1]

    png = _reference_fit_error(img(fr.pixels), img(pred), ("measured", "fitted"))
    return Figure(fr.name or f"frame {i}", png, "", [("relative RMSE", f"{err:.2%}")])


def _reference_fit_error(ref: np.ndarray, fit: np.ndarray, titles: tuple[str, str]) -> bytes:
    """Three panels: the reference and the fit tone-mapped at one exposure (from the
    reference's 99th percentile) and |fit - ref| / the reference's 99th-percentile norm."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lit = ref[ref > 0]
    scale = 0.9 / max(float(np.percentile(lit, 99)), 1e-12) if lit.size else 1.0
    norm = np.linalg.norm(ref, axis=2)
    err = np.linalg.norm(fit - ref, axis=2) / max(float(np.percentile(norm[norm > 0], 99))
                                                  if np.any(norm > 0) else 1.0, 1e-12)  # fmt: skip
    fig, ax = plt.subplots(1, 3, figsize=(9, 3.2))
    ax[0].imshow(tonemap(ref, exposure=scale))
    ax[0].set_title(titles[0])
    ax[1].imshow(tonemap(fit, exposure=scale))
    ax[1].set_title(f"{titles[1]} (same exposure)")
    im = ax[2].imshow(err, cmap="magma", vmin=0, vmax=0.2)
    ax[2].set_title("|error| / p99")
    fig.colorbar(im, ax=ax[2], fraction=0.046)
    for a in ax:
        a.axis("off")
    return figure_png(fig)

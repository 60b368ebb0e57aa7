"""Multi-frame measurements and their fit (DESIGN.md section 3, issue 6).

* `reconstruct.multiframe.frames`: `Frame` (pixels, normals, views, surface points, lighting,
  row weights), lazy frame sources, turntable frames, frame selection by lighting novelty;
* `reconstruct.multiframe.normal_equations`: weighted rows, `NormalEquations` summed frame by
  frame in batches along a fixed tree (what `reconstruct.distributed` runs on Dask);
* `reconstruct.multiframe.fit`: `fit_frames` (stacked or streamed mode, the default basis,
  lambda by held-out frames, SpaRSA per channel).

The public names of all three are re-exported here.

The names below are imported on first use (PEP 562), so that importing one submodule of
``reconstruct.multiframe`` does not import them all."""

from __future__ import annotations

from rig.lazy import lazy_exports

#: public name -> the module that defines it
_EXPORTS = {
    "DEFAULT_LAMBDA_GRID": "reconstruct.multiframe.fit",
    "GRAZING_THETA_D_DEG": "reconstruct.multiframe.fit",
    "MODES": "reconstruct.multiframe.fit",
    "NARROW_THETA_D_BASIS": "reconstruct.multiframe.fit",
    "WIDE_THETA_D_BASIS": "reconstruct.multiframe.fit",
    "ModeChoice": "reconstruct.multiframe.fit",
    "MultiFrameFit": "reconstruct.multiframe.fit",
    "choose_mode": "reconstruct.multiframe.fit",
    "default_memory_limit": "reconstruct.multiframe.fit",
    "fit_frames": "reconstruct.multiframe.fit",
    "frames_basis": "reconstruct.multiframe.fit",
    "stacked_bytes": "reconstruct.multiframe.fit",
    "theta_d_reach": "reconstruct.multiframe.fit",
    "Frame": "reconstruct.multiframe.frames",
    "Frames": "reconstruct.multiframe.frames",
    "FrameSource": "reconstruct.multiframe.frames",
    "Lighting": "reconstruct.multiframe.frames",
    "Progress": "reconstruct.multiframe.frames",
    "get_frame": "reconstruct.multiframe.frames",
    "lighting_signature": "reconstruct.multiframe.frames",
    "select_by_novelty": "reconstruct.multiframe.frames",
    "shot_noise_weights": "reconstruct.multiframe.frames",
    "turntable_frame": "reconstruct.multiframe.frames",
    "BYTES_PER_POINT": "reconstruct.multiframe.normal_equations",
    "DEFAULT_BATCH_FRAMES": "reconstruct.multiframe.normal_equations",
    "DEFAULT_CHUNK_PIXELS": "reconstruct.multiframe.normal_equations",
    "MAX_CHUNK_PIXELS": "reconstruct.multiframe.normal_equations",
    "WORK_BUDGET_BYTES": "reconstruct.multiframe.normal_equations",
    "FoldedNormalEquations": "reconstruct.multiframe.normal_equations",
    "NormalEquations": "reconstruct.multiframe.normal_equations",
    "accumulate": "reconstruct.multiframe.normal_equations",
    "accumulate_folds": "reconstruct.multiframe.normal_equations",
    "assemble_rows": "reconstruct.multiframe.normal_equations",
    "auto_chunk_pixels": "reconstruct.multiframe.normal_equations",
    "batch_normal_equations": "reconstruct.multiframe.normal_equations",
    "batches": "reconstruct.multiframe.normal_equations",
    "count_rows": "reconstruct.multiframe.normal_equations",
    "fold_rule": "reconstruct.multiframe.normal_equations",
    "frame_normal_equations": "reconstruct.multiframe.normal_equations",
    "frame_rows": "reconstruct.multiframe.normal_equations",
    "stack_rows": "reconstruct.multiframe.normal_equations",
    "tree_split": "reconstruct.multiframe.normal_equations",
    "tree_sum": "reconstruct.multiframe.normal_equations",
}


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())


__all__ = [
    "BYTES_PER_POINT",
    "DEFAULT_BATCH_FRAMES",
    "DEFAULT_CHUNK_PIXELS",
    "DEFAULT_LAMBDA_GRID",
    "GRAZING_THETA_D_DEG",
    "MAX_CHUNK_PIXELS",
    "MODES",
    "NARROW_THETA_D_BASIS",
    "WIDE_THETA_D_BASIS",
    "WORK_BUDGET_BYTES",
    "FoldedNormalEquations",
    "Frame",
    "FrameSource",
    "Frames",
    "Lighting",
    "ModeChoice",
    "MultiFrameFit",
    "NormalEquations",
    "Progress",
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

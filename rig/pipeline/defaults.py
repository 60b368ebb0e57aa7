"""The pipeline's defaults: what the commands show in ``--help`` and the pipeline uses when an
option is not given. Plain values, so that a parser is built without importing the pipeline."""

from __future__ import annotations

#: environment resolution (rows) of a single-image fit and of ``rig render``
DEFAULT_ENV_HEIGHT = 64
#: --pixels of a single image: every object pixel when that costs little (`reconstruct.pixelbudget`)
DEFAULT_PIXELS = None
#: where ``rig reconstruct --session S`` writes the BRDF when no --out is given (in the session)
SESSION_BRDF = "reconstruct/brdf.npz"
DEFAULT_MIN_NOVELTY = 0.0
#: --pixels of a multi-frame input: random object pixels per frame (50 frames of the default
#: plan -> 100,000 rows for the 49 functions of the default basis)
DEFAULT_FRAME_PIXELS = 2000
DEFAULT_VIDEO_ENV_HEIGHT = 16
#: --spatial unless given: off (measured: docs/benchmarks.md, issue 12; rig.pipeline.spatial)
DEFAULT_SPATIAL = "off"
#: ``rig validate`` runs at most this many folds (each holds out --holdout lights)
DEFAULT_MAX_FOLDS = 8
#: ``rig validate``'s record, in the session
VALIDATE_FILE = "reconstruct/validate.json"
#: the plan check: the environment of a plan's ``environment`` groups (the simulated scene's,
#: sim/defaults/scene.toml) and the sampled object pixels per frame
PLAN_ENVIRONMENT = "sunny"
PLAN_PIXELS = 800
#: ``rig reconstruct --mode`` and ``--batch-frames``: `reconstruct.multiframe`'s MODES and
#: DEFAULT_BATCH_FRAMES, named here so that ``--help`` needs no numba (tests/test_architecture.py
#: checks they agree)
FIT_MODES = ("auto", "stacked", "streamed")
DEFAULT_BATCH_FRAMES = 8
#: ``rig sim video --encoding``: `sim.video.ENCODINGS`, named here so that ``--help`` renders
#: nothing (tests/test_architecture.py checks they agree)
VIDEO_ENCODINGS = ("linear16", "srgb8")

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
#: ``rig validate --calibration-block``: side (px) of the checkerboard blocks of calibration and
#: scoring pixels (`rig.pipeline.validate`, issue 24)
DEFAULT_CALIBRATION_BLOCK_PX = 8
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
#: ``rig sim imageset``: `sim.imageset`'s SHAPES, ENCODINGS and INTENSITY_FILES
IMAGESET_SHAPES = ("sphere", "crater")
IMAGESET_ENCODINGS = ("linear16", "linear8", "srgb8", "srgb16")
IMAGESET_INTENSITY_FILES = ("ones", "nominal")
#: choices and defaults of the numeric modules, named here so that a parser imports no numpy
#: (tests/test_architecture.py checks each against its source, named beside it)
#: `reconstruct.bases`: basis_names(), DEFAULT_BASIS
BASIS_NAMES = ("halfdiff", "halfdiff_td", "paper", "principled_residual")
DEFAULT_BASIS = "halfdiff"
#: `reconstruct.colourspace`: SPACES and the names of ALIASES
RGB_SPACES = ("ACEScg", "linear-sRGB")
RGB_SPACE_ALIASES = ("sRGB", "linear-srgb", "Rec.709")
#: `capture.colour.SPACES`, `capture.hdr.WEIGHTINGS`, `capture.raw.DEMOSAIC` (``rig process``)
PROCESS_SPACES = ("ACEScg", "sRGB", "camera")
HDR_WEIGHTINGS = ("noise-optimal", "exposure", "hat", "uniform")
DEMOSAIC_METHODS = ("bilinear", "ea", "half", "rawpy")
#: `capture.image_sets.LAYOUTS`, `LIGHT_FRAMES` (``rig session import``)
IMAGE_SET_LAYOUTS = ("auto", "diligent", "plain")
LIGHT_FRAMES = ("diligent", "opencv")
#: `rig.pipeline.calibration.STEPS` (``rig calibrate STEP``), `rig.pipeline.run.STEP_NAMES`
CALIBRATION_STEPS = ("camera", "turntable", "lights", "probe", "normals")
RUN_STEPS = ("capture", "process", "calibrate", "reconstruct", "report")

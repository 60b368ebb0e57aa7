"""The pipeline as a library: what the commands run, the report shows and the benches measure.

One module per thing the pipeline owns (each says what in its docstring):

- `sessions`: where sessions live; `defaults`: the values ``--help`` shows (plain constants)
- `inputs`: image, normal map, environment, camera and BRDF files -> `Measurements`
- `frames`: a session or a video -> the frames of a multi-frame fit (`FrameInput`)
- `fit`: fit and save (one image or many frames), the summary, the plausibility exit code
- `spatial`: the spatial material store (maps beside the BRDF file) and the spatial fit
- `validate`: validation folds (held-out lights) beside Lambertian photometric stereo
- `novel`: the session's novel-lighting set; `plots`: figures of BRDFs; `render`: ``rig render``
- `calibration`, `plancheck`, `capture`, `run`: the steps of ``rig calibrate``, ``rig plan
  check``, ``rig capture`` and ``rig run``

Import the module you need (``from rig.pipeline.fit import fit_and_save``); this package face
imports nothing, so that a command's parser is built without the pipeline.
"""

"""The maps and the sphere size of every render in the report (first screen, the material under
other lighting, the BRDF section, the principled fit): one set, everywhere."""

from __future__ import annotations

from rig.pipeline.verdict import VERDICT_ENVIRONMENTS

#: the maps the report renders the material under (those a fit is judged under)
REPORT_ENVIRONMENTS = VERDICT_ENVIRONMENTS
#: sphere renders (pixels): shown at this size, one image pixel per screen pixel
SPHERE_SIZE = 160
#: environment height (texels) of the report's renders (the fit's default is 64 rows)
REPORT_ENV_HEIGHT = 32

__all__ = ["REPORT_ENVIRONMENTS", "REPORT_ENV_HEIGHT", "SPHERE_SIZE"]

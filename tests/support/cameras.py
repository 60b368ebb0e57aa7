"""A camera for session tests: flat raw frames whose level follows the exposure (DNG, 32x48)."""

import numpy as np

from rig.devices.roles import Exposure
from sim.dng import write_dng


class FlatCamera:
    def expose(self, exposure_s, dest):
        write_dng(
            dest,
            np.full((32, 48), 512 + int(1e6 * exposure_s), np.uint16),
            black_level=512,
            white_level=16383,
            color_matrix=np.eye(3),
            as_shot_neutral=np.ones(3),
            exposure_s=exposure_s,
        )
        return Exposure(dest, exposure_s)

    def close(self):
        pass

"""A multi-frame fit's coverage record (issue 22): the union over its frames of where their
rows observe (theta_h, theta_d), read back by `rig brdf export` as the observed theta_d."""

from __future__ import annotations

import math

import numpy as np
import pytest

from reconstruct.coverage import coverage_mask, frames_coverage, observed_coverage
from reconstruct.envmap import PointLights
from reconstruct.multiframe import Frame
from rig.exporters.export import recorded_theta_d_max


def _frame(light_deg: float, weight=1.0) -> Frame:
    """One pixel seen from +z, lit by one light ``light_deg`` from the view in the x-z plane,
    its normal the half vector: theta_h = 0, theta_d = light_deg / 2."""
    t = math.radians(light_deg)
    light = np.array([[math.sin(t), 0.0, math.cos(t)]])
    n = np.array([[math.sin(t / 2), 0.0, math.cos(t / 2)]])
    return Frame(np.zeros((1, 3)), n, PointLights(light, np.ones((1, 3))), weight=weight)


def test_frames_coverage_is_the_union_of_the_frames():
    frames = [_frame(20.0), _frame(160.0)]
    rec = frames_coverage(frames)
    assert rec["frames"] == 2
    assert rec["theta_d_observed_deg"] == pytest.approx([10.0, 80.0])
    assert rec["theta_h_observed_deg"] == pytest.approx([0.0, 0.0], abs=1e-6)
    union = coverage_mask(observed_coverage(frames[0].normals, None, frames[0].lighting))
    union |= coverage_mask(observed_coverage(frames[1].normals, None, frames[1].lighting))
    assert (coverage_mask(rec) == union).all() and coverage_mask(rec).sum() == 2
    # rig brdf export reads the observed theta_d from it (no --observed-theta-d needed)
    assert recorded_theta_d_max({"coverage": rec}) == pytest.approx(80.0)
    # a pixel of weight 0 (clipped, shadowed) observes nothing
    rec = frames_coverage([_frame(20.0), _frame(160.0, weight=np.zeros(1))])
    assert rec["theta_d_observed_deg"] == pytest.approx([10.0, 10.0])

"""Issue 26: the GRBL fault soak, small, in CI: lost replies (whole reply lines at random), late
replies, power loss, unplugging, holds, resets and alarms from outside, stops. Every success is
checked against the simulated table (bench/soak_devices.py `soak_grbl`)."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

import soak_devices


@pytest.mark.parametrize(("seed", "retries"), [(7, 3), (8, 0)])
def test_grbl_soak_with_lost_and_late_replies_has_no_violation(seed, retries):
    plan = dataclasses.replace(soak_devices.GRBL_PLAN, seed=seed, late=0.03)
    c = soak_devices.soak_grbl(150, seed, retries, plan, reply_loss=0.03)
    assert int(c["replies lost (firmware)"]) > 20 and int(c["late replies injected"]) > 10
    assert int(c["homing cycles run"]) > 5
    for key in soak_devices.GRBL_SAFETY:
        assert c[key] == 0, (key, c)

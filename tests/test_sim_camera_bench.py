"""The simulated bench: the camera renders what the simulated devices and the operator do."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import tifffile

from rig.devices.roles import Camera, Lights, Operator, Rotator
from rig.errors import ConfigError
from sim.bench import make_sim_bench
from sim.scene import load_scene


@pytest.fixture
def bench():
    sc = load_scene()
    k = np.array(sc.K) * 0.25
    k[2, 2] = 1.0
    small = dataclasses.replace(
        sc, width=200, height=150, K=tuple(map(tuple, k)), supersample_chrome=2
    )
    sb = make_sim_bench(scene=small, seed=3)
    yield sb
    sb.close()


def _description(path) -> dict:
    with tifffile.TiffFile(path) as tf:
        return json.loads(tf.pages[0].tags["ImageDescription"].value)


def test_roles_are_satisfied(bench):
    assert isinstance(bench.turntable, Rotator)
    assert isinstance(bench.lights, Lights)
    assert isinstance(bench.camera, Camera)
    assert isinstance(bench.operator, Operator)


def test_camera_sees_the_live_turntable_lights_and_operator(bench, tmp_path):
    bench.turntable.move_to(30.0)
    bench.lights.set_levels({4: 1.0})
    bench.operator.request("show-board", view=12)
    exp = bench.camera.expose(0.01, tmp_path / "a.dng")
    meta = _description(exp.path)
    assert meta["angle_deg"] == pytest.approx(30.0, abs=0.01)
    assert meta["levels"][4] == pytest.approx(1.0) and sum(meta["levels"]) == pytest.approx(1.0)
    assert meta["board_view"] == 12 and meta["environment_on"] is False
    assert exp.metadata == meta
    lit = bench.camera.radiance()
    bench.lights.all_off()
    bench.operator.request("hide-board")
    assert bench.state.board_view is None
    dark = bench.camera.radiance()
    assert lit.max() > 0 and dark.max() == 0.0  # background 0, nothing lit


def test_operator_refuses_unknown_actions_and_views(bench):
    with pytest.raises(ConfigError, match="valid: show-board, hide-board"):
        bench.operator.request("dance")
    with pytest.raises(ConfigError, match=r"valid views are 0\.\.12"):
        bench.operator.request("show-board", view=13)
    with pytest.raises(ConfigError, match="view=<int>"):
        bench.operator.request("show-board")
    bench.operator.request("environment-on")
    assert bench.state.environment_on
    assert [a for a, _ in bench.operator.history] == ["environment-on"]


def test_scene_with_other_leds_than_the_bench_is_refused():
    sc = load_scene(led_positions=np.array([[0.0, 1.0, 0.0]]))
    with pytest.raises(ConfigError, match="LEDs"):
        make_sim_bench(scene=sc)

"""Capture plans: TOML validation, the exact step sequence, dry runs and limit checks."""

import pytest

from capture import (
    Expose,
    Move,
    Request,
    SetLights,
    check_plan,
    dry_run,
    load_plan,
    plan_from_toml,
)
from rig.errors import ConfigError, LimitError

SMALL = """
name = "small"
settle_s = 0.01
[[block]]
name = "cal"
board_views = [2]
angles_deg = [0, 45]
lights = ["led:1"]
exposures_s = [0.01, 0.04]
[[block]]
name = "env"
lights = ["environment"]
exposures_s = [0.001]
"""


def test_small_plan_expands_to_the_exact_step_sequence():
    plan = plan_from_toml(SMALL)
    on = (0.0, 1.0, 0.0)
    off = (0.0, 0.0, 0.0)
    common = dict(block="cal", lights="led:1", board_view=2, environment=False)
    assert list(plan.steps(3)) == [
        Request("show-board", 2),
        Move(0.0),
        SetLights("led:1", on),
        Expose("cal-v02-a0-led01-e0", "cal-v02-a0-led01", exposure_s=0.01, angle_deg=0.0, **common),
        Expose("cal-v02-a0-led01-e1", "cal-v02-a0-led01", exposure_s=0.04, angle_deg=0.0, **common),
        Move(45.0),
        SetLights("led:1", on),
        Expose(
            "cal-v02-a45-led01-e0", "cal-v02-a45-led01", exposure_s=0.01, angle_deg=45.0, **common
        ),
        Expose(
            "cal-v02-a45-led01-e1", "cal-v02-a45-led01", exposure_s=0.04, angle_deg=45.0, **common
        ),
        Request("hide-board"),
        Move(0.0),
        SetLights("environment", off),
        Request("environment-on"),
        Expose("env-a0-env-e0", "env-a0-env", "env", 0.001, 0.0, "environment", None, True),
        Request("environment-off"),
    ]
    assert plan.settle_s == 0.01


def test_step_ids_are_stable_and_unique():
    plan = load_plan(None)
    ids = [s.step_id for s in plan.exposures(29)]
    assert ids == [s.step_id for s in load_plan(None).exposures(29)]
    assert len(set(ids)) == len(ids)


def test_default_plan_covers_what_the_pipeline_needs():
    exposes = load_plan(None).exposures(29)  # the default bench's channels
    camera_views = {e.board_view for e in exposes if e.block == "camera"}
    assert len(camera_views) >= 10
    axis_angles = {e.angle_deg for e in exposes if e.block == "axis"}
    assert len(axis_angles) >= 3 and all(
        e.board_view is not None for e in exposes if e.block == "axis"
    )
    single = {e.lights for e in exposes if e.lights.startswith("led:")}
    assert single == {f"led:{k}" for k in range(29)}  # the rings and the five behind (issue 22)
    led_angles = {e.angle_deg for e in exposes if e.lights == "led:5"}
    assert len(led_angles) >= 2
    env = [e for e in exposes if e.environment]
    assert env and all(e.lights == "environment" for e in env)
    brackets = {}
    for e in env:
        brackets.setdefault(e.group, []).append(e.exposure_s)
    # a bracket spanning at least 2 stops where HDR matters
    assert all(max(b) / min(b) >= 4 for b in brackets.values())
    assert len(exposes) < 200  # keeps the default capture short on the simulated bench


def test_each_expands_to_the_stage_channel_count():
    plan = plan_from_toml('[[block]]\nname = "l"\nlights = ["each"]\nexposures_s = [0.01]\n')
    assert [e.lights for e in plan.exposures(4)] == ["led:0", "led:1", "led:2", "led:3"]
    assert [e.step_id for e in plan.exposures(4)][:2] == ["l-a0-led00-e0", "l-a0-led01-e0"]


def test_video_block_sweeps_and_cycles():
    plan = plan_from_toml(
        """
[[block]]
name = "spin"
kind = "video"
rate_hz = 4.0
frames = 5
exposure_s = 0.1
turntable_deg = [0, 40]
lights = ["led:0", "all"]
"""
    )
    steps = list(plan.steps(2))
    exposes = [s for s in steps if isinstance(s, Expose)]
    assert [e.angle_deg for e in exposes] == [0.0, 10.0, 20.0, 30.0, 40.0]
    assert [e.time_s for e in exposes] == [0.0, 0.25, 0.5, 0.75, 1.0]
    assert [e.lights for e in exposes] == ["led:0", "led:0", "led:0", "all", "all"]
    assert [s.pattern for s in steps if isinstance(s, SetLights)] == ["led:0", "all"]
    assert exposes[3].step_id == "spin-f00003" and exposes[3].group == "spin-f00003"


@pytest.mark.parametrize(
    "toml, words",
    [
        ('[[block]]\nname = "a"\nlights = ["led3"]\n', ["'led3'", "allowed", "led:K"]),
        ('[[block]]\nname = "a"\nexposures_s = [-1]\n', ["exposures_s", "> 0"]),
        ('[[block]]\nname = "a"\nexposures_s = []\n', ["exposures_s", "non-empty"]),
        ('[[block]]\nname = "a"\nangle = 3\n', ["unknown key", "angle", "angles_deg"]),
        ('[[block]]\nname = "A b"\n', ["name", "lower-case"]),
        ('[[block]]\nname = "a"\n[[block]]\nname = "a"\n', ["unique", "'a'"]),
        ('[[block]]\nname = "a"\nkind = "movie"\n', ["'movie'", "stills, video"]),
        ('[[block]]\nname = "a"\nboard_views = [-1]\n', ["board_views", ">= 0"]),
        ('[[block]]\nname = "a"\nlights = ["leds:1,1"]\n', ["repeats"]),
        (
            '[[block]]\nname = "v"\nkind = "video"\nrate_hz = 30\nframes = 3\nexposure_s = 0.1\n',
            ["longer than a frame", "30"],
        ),
        ('[[block]]\nname = "v"\nkind = "video"\nrate_hz = 30\n', ["needs frames"]),
        ('name = "x"\n', ["no [[block]]"]),
        ('speed = 3\n[[block]]\nname = "a"\n', ["unknown top-level", "speed"]),
        ("[[block]\n", ["not valid TOML"]),
    ],
)
def test_invalid_plans_get_one_clear_error(toml, words):
    with pytest.raises(ConfigError) as err:
        plan_from_toml(toml)
    for w in words:
        assert w in str(err.value)


def test_missing_plan_file(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_plan(tmp_path / "nope.toml")


def test_dry_run_counts_and_disk():
    report = dry_run(plan_from_toml(SMALL), channels=3, frame_bytes=1000, bytes_free=10**7)
    assert report.ok
    assert (report.frames, report.groups, report.moves) == (5, 3, 3)
    # the whole session: 5 raw frames, 3 processed EXRs at 6 bytes per raw byte, the results
    assert report.operator_requests == 4 and report.bytes_needed == 5000 + 18000 + 5_000_000
    assert dict(report.blocks) == {"cal": 4, "env": 1}
    assert "5 frames" in report.summary() and "ok" in report.summary()


def test_dry_run_finds_every_limit_before_anything_moves():
    plan = plan_from_toml(
        '[[block]]\nname = "a"\nangles_deg = [0, 200, -190]\nlights = ["led:1"]\n'
        "exposures_s = [0.01, 60]\n"
    )
    report = dry_run(
        plan,
        channels=4,
        angle_limits_deg=(-180, 180),
        exposure_limits_s=(1e-4, 30),
        frame_bytes=10**6,
        bytes_free=10**6,
    )
    assert not report.ok
    text = " | ".join(report.problems)
    assert "turntable: 200 deg is outside the limits [-180, 180] deg" in text
    assert "-190 deg" in text
    assert "camera: exposure 60 s is outside the limits [0.0001, 30] s" in text
    # 6 raw frames of 1 MB, 6 MB for each of the 3 processed brackets, 5 MB of results
    assert report.groups == 3
    assert "disk: the session needs 29.0 MB but only 1.0 MB are free" in text
    with pytest.raises(LimitError, match="cannot run"):
        check_plan(plan, channels=4, angle_limits_deg=(-180, 180))


def test_led_outside_the_stage_is_a_limit_error():
    plan = plan_from_toml('[[block]]\nname = "a"\nlights = ["leds:1,30"]\n')
    report = dry_run(plan, channels=24)
    assert report.problems == (
        "light stage: pattern 'leds:1,30' uses LED 30, but the stage has 24 LEDs (indices 0..23)",
    )

"""rig.toml: the default bench, validation errors that name the key, and USB port lookup."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from rig.config import load_config, parse_config, resolve_port
from rig.errors import ConfigError


def test_default_bench():
    cfg = load_config(None)
    t, ls = cfg.turntable, cfg.lightstage
    assert (t.dialect, t.min_deg, t.max_deg) == ("rig", -180.0, 180.0)
    assert 0 < t.speed_deg_s < np.inf and 0 < t.accel_deg_s2 < np.inf
    p = ls.led_positions
    assert p.shape == (29, 3) and ls.channels == 29
    np.testing.assert_allclose(np.linalg.norm(p, axis=1), 1.0, atol=1e-12)
    elevations = np.degrees(np.arcsin(p[:, 1]))
    np.testing.assert_allclose(elevations, np.repeat([15.0, 40.0, 65.0, 20.0], [8, 8, 8, 5]),
                               atol=1e-9)  # fmt: skip
    assert [len(r) for r in ls.rings] == [8, 8, 8, 3, 2]
    # the three rings: the camera's side and the sides only (z >= 0)
    front = p[:24]
    assert front[:, 2].min() > -1e-12
    azimuth = np.degrees(np.arctan2(front[:, 0], front[:, 2]))
    assert np.all(np.abs(azimuth) <= 90.0 + 1e-9)
    assert len(np.unique(azimuth.round(6))) > 8  # the middle ring is staggered
    # five behind the object (issue 22): 110-165 deg from the camera's side, theta_d to ~80 deg
    behind = np.degrees(np.arctan2(p[24:, 0], p[24:, 2]))
    np.testing.assert_allclose(behind, [110.0, 130.0, 150.0, -165.0, -160.0], atol=1e-9)
    np.testing.assert_allclose(ls.led_directions, p, atol=1e-12)
    with pytest.raises(ValueError, match="read-only"):
        p[0, 0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.turntable.max_deg = 1.0  # type: ignore[misc]


def test_file_with_explicit_positions(tmp_path):
    f = tmp_path / "rig.toml"
    f.write_text(
        '[turntable]\ndialect = "grbl"\nport = "/dev/ttyUSB0"\nmin_deg = -90\nmax_deg = 90\n'
        '[lightstage]\nport = "usb:2341:0043"\npositions_m = [[0, 1, 0], [0.5, 0.5, 0.5]]\n'
        '[lightstage.patterns]\ntop = [0]\n[camera]\ndriver = "gphoto2"\n'
    )
    cfg = load_config(f)
    assert cfg.turntable.dialect == "grbl" and cfg.turntable.min_deg == -90.0
    assert cfg.lightstage.channels == 2 and dict(cfg.lightstage.patterns) == {"top": (0,)}
    assert cfg.camera["driver"] == "gphoto2" and cfg.source == str(f)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (
            {"turntable": {"dialect": "marlin"}},
            "turntable.dialect = 'marlin' is unknown; valid: rig, grbl",
        ),
        ({"turntable": {"speed": 3}}, r"\[turntable\] has unknown key\(s\) speed; allowed:"),
        (
            {"turntable": {"min_deg": 10, "max_deg": 0}},
            "min_deg = 10.0 must be below max_deg = 0.0",
        ),
        ({"turntable": {"speed_deg_s": 0}}, "turntable.speed_deg_s must be > 0, found 0.0"),
        ({"turntable": {"retries": True}}, "turntable.retries must be an integer, found True"),
        ({"turntable": {"port": "usb:xyz:1"}}, "VID and PID must be hexadecimal"),
        (
            {"turntable": {"home_deg": 200}},
            r"home_deg = 200.0 is outside the limits \[-180.0, 180.0\]",
        ),
        (
            {"lightstage": {"channels": 3, "positions_m": [[0, 0, 1]]}},
            "channels = 3 but the LED positions describe 1",
        ),
        ({"lightstage": {"positions_m": [[0, 0]]}}, r"positions_m must be K x 3 finite numbers"),
        ({"lightstage": {"positions_m": [[0, 0, 0]]}}, "LED at the origin"),
        ({"lightstage": {}}, r"\[lightstage\] needs positions_m or \[\[lightstage.ring\]\]"),
        (
            {"lightstage": {"positions_m": [[0, 0, 1]], "patterns": {"p": [1]}}},
            r"patterns.p must be a list of channel indices 0..0",
        ),
        (
            {"lightstage": {"positions_m": [[0, 0, 1]], "patterns": {"all": [0]}}},
            "clashes with a built-in",
        ),
        ({"lights": {}}, "unknown section"),
        (
            {"lightstage": {"positions_m": [[0, 0, 1]], "watchdog_s": 1.0, "timeout_s": 0.5}},
            r"watchdog_s = 1 must be at least 4 x timeout_s = 2 s",
        ),
    ],
)
def test_bad_values_name_the_key(data, message):
    with pytest.raises(ConfigError, match=message):
        parse_config(data, "rig.toml")


def test_chrome_reflectance():
    assert load_config(None).probes.chrome_reflectance == (1.0, 1.0, 1.0)  # a perfect mirror
    assert parse_config({}).probes.chrome_reflectance == (1.0, 1.0, 1.0)
    grey = parse_config({"probes": {"chrome_reflectance": 0.75}})
    assert grey.probes.chrome_reflectance == (0.75, 0.75, 0.75)
    rgb = parse_config({"probes": {"chrome_reflectance": [0.7, 0.8, 1]}})
    assert rgb.probes.chrome_reflectance == (0.7, 0.8, 1.0)


@pytest.mark.parametrize(
    "value", [0, 1.2, -0.5, float("nan"), [0.7, 0.8], [0.7, 0.8, 0.9, 1.0], [0.7, "x", 0.9],
              [0.7, True, 0.9], [0.7, 0.8, 0.0]],
)  # fmt: skip
def test_bad_chrome_reflectance_is_refused(value):
    expected = (
        r"rig.toml: probes.chrome_reflectance = .* is not allowed; expected one number or "
        r"\[R, G, B\], each in \(0, 1\]"
    )
    with pytest.raises(ConfigError, match=expected):
        parse_config({"probes": {"chrome_reflectance": value}}, "rig.toml")


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"probes": {"chrome_reflectance": "0.8"}}, "probes.chrome_reflectance must be a number "
         "or an array, found '0.8'"),
        ({"probes": {"reflectance": 0.8}}, r"\[probes\] has unknown key\(s\) reflectance"),
    ],
)  # fmt: skip
def test_bad_probe_table(data, message):
    with pytest.raises(ConfigError, match=message):
        parse_config(data, "rig.toml")


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match="no such configuration file"):
        load_config(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[turntable\n")
    with pytest.raises(ConfigError, match=r"bad\.toml: not valid TOML"):
        load_config(bad)


def _ports():
    return [
        SimpleNamespace(device="/dev/ttyACM0", vid=0x2341, pid=0x0043, serial_number="A1"),
        SimpleNamespace(device="/dev/ttyACM1", vid=0x2341, pid=0x0043, serial_number="B2"),
        SimpleNamespace(device="/dev/ttyUSB0", vid=0x1A86, pid=0x7523, serial_number=None),
        SimpleNamespace(device="/dev/ttyS0", vid=None, pid=None, serial_number=None),
    ]


def test_usb_port_lookup(monkeypatch):
    from serial.tools import list_ports

    monkeypatch.setattr(list_ports, "comports", _ports)
    assert resolve_port("usb:1a86:7523") == "/dev/ttyUSB0"
    assert resolve_port("usb:2341:0043:B2") == "/dev/ttyACM1"
    assert resolve_port("/dev/ttyS0") == "/dev/ttyS0"
    assert resolve_port("socket://localhost:7000") == "socket://localhost:7000"
    with pytest.raises(ConfigError, match="turntable: 2 ports match usb:2341:0043"):
        resolve_port("usb:2341:0043", "turntable")
    with pytest.raises(ConfigError, match=r"no connected port matches usb:0403:6001 \(connected: "):
        resolve_port("usb:0403:6001")

"""The textured simulated object (sim.scene.SurfaceTexture): shading against its closed form."""

from __future__ import annotations

import copy
import tomllib
from importlib import resources

import numpy as np
import pytest

from rig.config import load_config
from rig.errors import ConfigError
from sim.camera import SceneState, SimCamera
from sim.scene import parse_scene

LEDS = load_config(None).lightstage.led_positions


def _data(**material) -> dict:
    """The textured scene at 64 x 48 px, no lens blur, one sample per pixel."""
    text = resources.files("sim").joinpath("defaults/textured.toml").read_text("utf-8")
    d = tomllib.loads(text)
    d["camera"].update(width=64, height=48, fx=88.0, fy=88.0, cx=32.2, cy=23.7)
    d["render"].update(psf_sigma_px=0.0, supersample_edge=1)
    if material:
        d["object"]["material"] = material
        d["object"].pop("texture")
        d["object"].pop("inlay")
    return d


def _image(data: dict, led: int) -> np.ndarray:
    scene = parse_scene(data, LEDS)
    levels = np.zeros(len(scene.leds))
    levels[led] = 1.0
    return SimCamera(scene, SceneState()).radiance(SceneState(levels=tuple(levels)))


@pytest.mark.parametrize("led", [3, 17])
def test_textured_object_is_albedo_times_lambert_plus_specular(led):
    data = _data()
    base = dict(data["object"]["material"])
    inlay = {
        k: v for k, v in data["object"]["inlay"].items() if k not in ("axis", "half_angle_deg")
    }
    scene = parse_scene(data, LEDS)
    cam = SimCamera(scene, SceneState())
    gt = cam.ground_truth(SceneState(levels=(0.0,) * len(scene.leds)))
    textured = _image(data, led)
    white = _image(_data(model="lambert", albedo=[1.0, 1.0, 1.0]), led)
    specular = _image(_data(**{**base, "diffuse": [0.0, 0.0, 0.0]}), led)
    inlay_img = _image(_data(**inlay), led)
    obj = gt["masks"]["object"] & (gt["coverage"]["object"] == 1.0)
    on_base, on_inlay = obj & (gt["region"] == 0), obj & (gt["region"] == 1)
    assert on_base.sum() > 100 and on_inlay.sum() > 20
    expect = gt["albedo"] * white + specular
    np.testing.assert_allclose(textured[on_base], expect[on_base], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(textured[on_inlay], inlay_img[on_inlay], rtol=1e-9, atol=1e-12)
    # the truth map is the texture's closed form at the pixel centres
    tex = scene.texture
    assert tex.pattern == "patches"
    factor = gt["albedo"][on_base] / np.asarray(base["diffuse"])
    assert np.allclose(factor, factor[:, :1]) and 1 - tex.amplitude <= factor.min()
    assert factor.max() <= 1 + tex.amplitude and factor.std() > 0.05


def test_default_scene_stays_homogeneous():
    text = resources.files("sim").joinpath("defaults/scene.toml").read_text("utf-8")
    scene = parse_scene(tomllib.loads(text), LEDS)
    assert not scene.texture.textured


def test_bad_texture_is_refused_with_the_allowed_values():
    d = _data()
    bad = copy.deepcopy(d)
    bad["object"]["texture"]["pattern"] = "tartan"
    with pytest.raises(ConfigError, match=r"tartan.*none, stripes, patches"):
        parse_scene(bad, LEDS)
    bad = copy.deepcopy(d)
    bad["object"]["texture"]["amplitude"] = 1.5
    with pytest.raises(ConfigError, match=r"amplitude=1.5 .*\[0, 1\)"):
        parse_scene(bad, LEDS)

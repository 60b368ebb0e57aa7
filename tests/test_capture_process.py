"""`process_session`: HDR EXRs of every exposure group, checked against the simulated sensor."""

import json

import numpy as np
import pytest

from capture import Bench, open_capture_session, plan_from_toml, read_exr, run_plan
from capture.process import UNITS, process_session
from rig.devices.roles import Exposure
from rig.errors import ConfigError
from sim.dng import write_dng
from sim.sensor import SensorModel

SENSOR = SensorModel()
H, W = 32, 48
PLAN = """
name = "p"
[[block]]
name = "b"
lights = ["off"]
exposures_s = [0.0005, 0.002, 0.008]
[[block]]
name = "one"
lights = ["off"]
exposures_s = [0.002]
"""


def _tiles():
    # linear sRGB over ~3.5 decades, one value per 2x2 CFA tile; the brightest clip at 8 ms
    tiles = np.geomspace(1e-3, 3.0, (H // 2) * (W // 2)).reshape(H // 2, W // 2)
    return tiles[..., None] * np.array([1.0, 0.8, 0.6])


def _radiance():
    return np.repeat(np.repeat(_tiles(), 2, 0), 2, 1)


class SensorCamera:
    def __init__(self):
        self.rng = np.random.default_rng(0)

    def expose(self, exposure_s, dest):
        raw = SENSOR.expose_to_raw(_radiance(), exposure_s, self.rng)
        write_dng(
            dest,
            raw,
            black_level=SENSOR.black_level,
            white_level=SENSOR.white_level,
            color_matrix=np.asarray(SENSOR.color_matrix),
            as_shot_neutral=SENSOR.as_shot_neutral,
            exposure_s=exposure_s,
        )
        return Exposure(dest, exposure_s)

    def close(self):
        pass


@pytest.fixture
def session(tmp_path):
    plan = plan_from_toml(PLAN)
    s = open_capture_session(tmp_path, "s", plan, channels=0)
    s.update_info(
        sensor={"gain_dn_per_e": SENSOR.gain, "read_noise_dn": SENSOR.gain * SENSOR.read_noise_e}
    )
    run_plan(plan, s, Bench(camera=SensorCamera()), progress=False)
    yield s
    s.close()


def _camera_truth():
    """Camera-RGB truth per tile (white levels / s) and which frames of the bracket clip."""
    scale = SENSOR.gain * SENSOR.electrons_per_unit / (SENSOR.white_level - SENSOR.black_level)
    cam = _tiles() @ SENSOR.camera_from_srgb.T
    times = np.array([0.0005, 0.002, 0.008])
    electrons = SENSOR.electrons_per_unit * cam[None] * times[:, None, None, None]
    clipped = SENSOR.black_level + SENSOR.gain * electrons >= SENSOR.white_level
    return cam * scale, electrons, clipped


def test_process_writes_an_hdr_image_per_group_as_accurate_as_the_noise_allows(session):
    # half-size demosaic: every output pixel is one CFA tile, so the truth is exact per pixel
    report = process_session(session, space="camera", demosaic="half", progress=False)
    assert set(report.written) == {"b-a0-off", "one-a0-off"} and report.method == "noise-optimal"
    assert report.notes == ()
    img, meta = read_exr(session.path / "processed" / "b-a0-off.exr", with_metadata=True)
    assert json.loads(meta["rig:exposures_s"]) == [0.0005, 0.002, 0.008]
    assert json.loads(meta["rig:space"]) == "camera"
    truth, electrons, clipped = _camera_truth()
    assert clipped[2].any() and not clipped[0].any()  # the bracket matters
    # shot-noise limit of the merge: 1 / sqrt(electrons collected in the unclipped frames);
    # green averages two sites; only pixels far above the read noise (>= 2000 e-) are compared
    collected = np.where(clipped, 0.0, electrons).sum(axis=0) * np.array([1.0, 2.0, 1.0])
    sel = collected >= 2000
    z = (img / truth - 1)[sel] * np.sqrt(collected[sel])
    # |z| of a unit normal has median 0.674: the merge is as good as the photons allow
    assert 0.55 < np.median(np.abs(z)) < 0.8
    assert abs(np.mean(z)) < 4 / np.sqrt(sel.sum())  # and unbiased
    assert json.loads(meta["rig:saturated_pixels"]) == 0
    index = json.loads((session.path / "processed" / "index.json").read_text())
    entry = index["groups"]["b-a0-off"]
    assert entry["frames"] == [f"frames/b-a0-off-e{k}.dng" for k in range(3)]
    assert entry["units"] == UNITS and entry["lights"] == "off"
    assert session.verify().ok  # the EXRs and the index are committed


def test_srgb_output_is_the_scene_radiance(session):
    process_session(session, space="sRGB", demosaic="half", progress=False)
    img = read_exr(session.path / "processed" / "b-a0-off.exr")
    scale = SENSOR.gain * SENSOR.electrons_per_unit / (SENSOR.white_level - SENSOR.black_level)
    bright = _tiles()[..., 1] > 0.1
    rel = np.abs(img / (_tiles() * scale) - 1)[bright]
    assert np.median(rel) < 0.02


def test_hdr_beats_any_single_frame(session):
    process_session(session, space="camera", demosaic="half", progress=False)
    merged = read_exr(session.path / "processed" / "b-a0-off.exr")
    single = read_exr(session.path / "processed" / "one-a0-off.exr")
    truth = _camera_truth()[0]
    err_merged = np.median(np.abs(merged / truth - 1))
    err_single = np.median(np.abs(single / truth - 1))
    assert err_merged < 0.6 * err_single


def test_rerun_skips_unchanged_groups_and_force_redoes_them(session):
    process_session(session, progress=False)
    again = process_session(session, progress=False)
    assert again.written == () and set(again.skipped) == {"b-a0-off", "one-a0-off"}
    forced = process_session(session, progress=False, force=True)
    assert set(forced.written) == {"b-a0-off", "one-a0-off"}
    assert session.verify().ok
    lines = (session.path / "manifest-sha256.txt").read_text().splitlines()
    assert len(lines) == len({line.split("  ")[1] for line in lines})  # one line per file


def test_without_a_noise_model_it_says_so(session):
    session.update_info(sensor=None)
    report = process_session(session, progress=False)
    assert report.method == "exposure" and "noise-optimal" in report.notes[0]


def test_parallel_workers_write_the_same_files_in_the_same_order(session):
    def outputs():
        return {p.name: p.read_bytes() for p in sorted((session.path / "processed").glob("*.exr"))}

    one = process_session(session, progress=False, force=True, workers=1)
    files_one = outputs()
    two = process_session(session, progress=False, force=True, workers=2)
    files_two = outputs()
    assert one.written == two.written == ("b-a0-off", "one-a0-off")  # plan order either way
    assert files_one == files_two and len(files_one) == 2  # byte for byte
    assert session.verify().ok
    with pytest.raises(ConfigError, match=r"workers=0 is not allowed; expected an integer >= 1"):
        process_session(session, progress=False, force=True, workers=0)

"""HDR merging: exact on noise-free data, unbiased and noise-optimal on the simulated sensor."""

import numpy as np
import pytest

from capture import WEIGHTINGS, NoiseModel, merge_exposures, mosaic_to_linear
from rig.errors import ConfigError, InputError
from sim.sensor import SensorModel

SENSOR = SensorModel()
SCALE = SENSOR.white_level - SENSOR.black_level
NOISE = NoiseModel(SENSOR.gain, SENSOR.gain * SENSOR.read_noise_e, SCALE)
TIMES = (0.0005, 0.002, 0.008)


@pytest.mark.parametrize("method", ["noise-optimal", "exposure", "hat", "uniform"])
def test_noise_free_brackets_merge_exactly(method):
    rate = np.geomspace(0.01, 1500.0, 240).reshape(8, 10, 3)  # white levels per second
    x = np.stack([np.minimum(rate * t, 1.0) for t in TIMES])
    sat = x >= 1.0
    out = merge_exposures(x, TIMES, sat, method=method, noise=NOISE)
    assert out.valid.all()  # the shortest exposure clips only above 2000 / s
    np.testing.assert_allclose(out.radiance, rate, rtol=1e-5)


def test_saturated_in_every_frame_is_invalid_with_a_lower_bound():
    x = np.ones((2, 1, 2, 1))
    x[:, 0, 1, 0] = [0.1, 0.4]
    sat = x >= 1.0
    out = merge_exposures(x, (0.1, 0.4), sat, method="exposure")
    assert out.valid.tolist() == [[False, True]]
    assert out.radiance[0, 0, 0] == pytest.approx(10.0)  # 1 / shortest exposure
    assert out.radiance[0, 1, 0] == pytest.approx(1.0)


def _simulated_bracket(seed, n_pix=(64, 64)):
    rng = np.random.default_rng(seed)
    h, w = n_pix
    # grey radiance over ~4 decades, constant over each 2x2 CFA tile
    tiles = np.geomspace(2e-4, 2.0, h * w // 4).reshape(h // 2, w // 2)
    level = np.repeat(np.repeat(tiles, 2, 0), 2, 1)[..., None] * np.ones(3)
    ch = SENSOR.cfa_channels(h, w)
    frames, sats = [], []
    for t in TIMES:
        raw = SENSOR.expose_to_raw(level, t, rng)
        x, s = mosaic_to_linear(raw, ch, SENSOR.black_level, SENSOR.white_level, method="half")
        frames.append(x)
        sats.append(s)
    # the truth: noise-free signal in white levels per second of each tile's R, G, B sites
    cam = tiles[..., None] * (SENSOR.camera_from_srgb @ np.ones(3))
    truth = cam * SENSOR.gain * SENSOR.electrons_per_unit / SCALE
    return np.stack(frames), np.stack(sats), truth


def test_noise_optimal_is_unbiased_and_beats_the_other_weightings():
    x, sat, truth = _simulated_bracket(0)
    errs = {}
    for method in WEIGHTINGS:
        out = merge_exposures(x, TIMES, sat, method=method, noise=NOISE)
        errs[method] = np.median(np.abs(out.radiance / truth - 1))
        if method == "noise-optimal":
            assert out.valid.all()
            # unbiased: in every decade of radiance the mean error is within 4 standard errors
            # (predicted from the weights, 1 / variance) of zero
            decade = np.floor(np.log10(truth))
            for d in np.unique(decade):
                sel = decade == d
                err = (out.radiance[sel] - truth[sel]).mean()
                stderr = np.sqrt((1 / out.weight[sel]).mean() / sel.sum())
                assert abs(err) < 4 * stderr, (d, err, stderr)
    assert errs["noise-optimal"] < min(errs[m] for m in ("exposure", "hat", "uniform"))


def test_weight_sum_is_the_inverse_variance_of_the_estimate():
    # 400 noise realisations of a uniform patch that is well exposed in two of three frames
    level = 0.5 / (SENSOR.gain * SENSOR.electrons_per_unit * TIMES[2]) * SCALE * 0.5
    rad = np.full((20, 20, 3), level)
    ch = SENSOR.cfa_channels(20, 20)
    rng = np.random.default_rng(1)
    estimates, weights = [], []
    for _ in range(400):
        x, s = zip(
            *(
                mosaic_to_linear(SENSOR.expose_to_raw(rad, t, rng), ch, 512, 16383, method="half")
                for t in TIMES
            ),
            strict=True,
        )
        out = merge_exposures(np.stack(x), TIMES, np.stack(s), noise=NOISE)
        estimates.append(out.radiance[..., 1])
        weights.append(out.weight[..., 1])
    # "half" averages two green sites: the estimate's variance is half a site's
    var = np.var(np.stack(estimates), axis=0).mean()
    predicted = (1 / np.stack(weights)).mean() / 2
    assert var == pytest.approx(predicted, rel=0.1)


def test_errors():
    x = np.zeros((2, 4, 4, 3))
    with pytest.raises(ConfigError, match="unknown; valid: noise-optimal, exposure, hat, uniform"):
        merge_exposures(x, (1, 2), method="debevec")
    with pytest.raises(ConfigError, match="needs the sensor's noise model"):
        merge_exposures(x, (1, 2))
    with pytest.raises(InputError, match="3 exposure times for 2 frames"):
        merge_exposures(x, (1, 2, 3), method="exposure")
    with pytest.raises(InputError, match="one positive time"):
        merge_exposures(x, (1, 0), method="exposure")

"""The rig_merl Mitsuba plugin renders the same material as `rig render` (issue 7 item 5)."""

import numpy as np
import pytest

from reconstruct.brdf import CookTorrance
from reconstruct.merl import bin_indices, tabulate_merl, write_merl
from reconstruct.render import render
from sim.environments import make_environment


@pytest.fixture(scope="module")
def mi():
    import rig.mitsuba_plugin
    from sim.mitsuba import _mi

    m = _mi()
    rig.mitsuba_plugin.register()
    return m


@pytest.fixture(scope="module")
def glossy_binary(tmp_path_factory):
    table = tabulate_merl(CookTorrance(diffuse=0.1, specular=0.6, roughness=0.3, fresnel="none"))
    path = tmp_path_factory.mktemp("merl") / "ct.binary"
    write_merl(path, table)
    return path, table


def test_lookup_index_matches_reference_binning():
    from reconstruct.frames import half_diff, normalize
    from rig.mitsuba_plugin import merl_lookup_index

    rng = np.random.default_rng(3)
    wi = normalize(
        rng.normal(size=(300, 3)) * [1, 1, 0] + [0, 0, 1] * rng.uniform(0.05, 1, (300, 1))
    )
    wo = normalize(
        rng.normal(size=(300, 3)) * [1, 1, 0] + [0, 0, 1] * rng.uniform(0.05, 1, (300, 1))
    )
    ih, idd, ip = bin_indices(*half_diff(wi, wo))
    expected = ip + 180 * (idd + 90 * ih)
    got = [merl_lookup_index(tuple(a), tuple(b)) for a, b in zip(wi, wo, strict=True)]
    np.testing.assert_array_equal(got, expected)


def test_plugin_eval_equals_table(mi, glossy_binary):
    path, table = glossy_binary
    from sim.mitsuba import mitsuba_eval

    rng = np.random.default_rng(4)
    wi = rng.normal(size=(50, 3)) * [1, 1, 0] + [0, 0, 1.2]
    wo = rng.normal(size=(50, 3)) * [1, 1, 0] + [0, 0, 1.2]
    wi /= np.linalg.norm(wi, axis=1, keepdims=True)
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    got = mitsuba_eval({"type": "rig_merl", "filename": str(path)}, wi, wo)
    np.testing.assert_allclose(got, table.eval(wi, wo), rtol=1e-5, atol=1e-7)  # Mitsuba is float32


def test_sphere_in_mitsuba_matches_rig_render_within_monte_carlo_noise(mi, glossy_binary):
    """Same noise criterion as tests/test_mitsuba_reference.py: with two seeds, the mean's noise
    variance is E[(m0 - m1)^2] / 4; the mean square difference to ours stays within 1.5x of it
    and the bias within 4 standard errors. A smooth map at 64 x 128 keeps the known systematic
    difference (Mitsuba interpolates texels bilinearly) below that."""
    from sim.mitsuba import render_sphere_mitsuba

    path, table = glossy_binary
    env = make_environment("overcast", height=64, seed=0)
    bsdf = {"type": "rig_merl", "filename": str(path)}
    size = 20
    m0, normals = render_sphere_mitsuba(bsdf, env, size=size, spp=128, seed=3)
    m1, _ = render_sphere_mitsuba(bsdf, env, size=size, spp=128, seed=4)
    ours = render(table, normals, env)
    c = -1 + (np.arange(size) + 0.5) * 2 / size
    x, y = np.meshgrid(c, -c)
    interior = np.hypot(x, y) < 1 - 2.0 / size  # silhouette pixels are partly covered in Mitsuba
    mean = 0.5 * (m0 + m1)[interior]
    ref = ours[interior]
    noise_var = np.mean((m0 - m1)[interior] ** 2, axis=0) / 4
    assert np.all(np.mean((mean - ref) ** 2, axis=0) <= 1.5 * noise_var)
    se = np.sqrt(noise_var / interior.sum())
    assert np.all(np.abs(np.mean(mean - ref, axis=0)) <= 4 * se)
    assert np.all(np.sqrt(noise_var) < 0.1 * ref.mean(axis=0))  # not vacuous


def test_plugin_trilinear_corners_are_the_readers():
    from reconstruct.frames import half_diff, normalize
    from reconstruct.merl import trilinear_corners
    from rig.mitsuba_plugin import merl_trilinear_corners

    rng = np.random.default_rng(5)
    wi = normalize(rng.normal(size=(300, 3)) * [1, 1, 0] + [0, 0, 1] * rng.uniform(0, 1, (300, 1)))
    wo = normalize(rng.normal(size=(300, 3)) * [1, 1, 0] + [0, 0, 1] * rng.uniform(0, 1, (300, 1)))
    idx, wts = trilinear_corners(*half_diff(wi, wo))
    for k, (a, b) in enumerate(zip(wi, wo, strict=True)):
        got = merl_trilinear_corners(tuple(a), tuple(b))
        assert [i for i, _ in got] == idx[k].tolist()
        np.testing.assert_allclose([w for _, w in got], wts[k], atol=1e-9)

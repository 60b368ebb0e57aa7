"""RGL .bsdf export (issue 27): the container read by Mitsuba's own reader, the measured BSDF
loaded and rendered by Mitsuba 3 against `rig render` of the same BRDF, in scalar_rgb
(llvm_ad_rgb aborts in this machine's LLVM backend). Small tables (32 x 32 vertices, 12 incident elevations) keep it cheap."""

import numpy as np
import pytest

from reconstruct.merl import tabulate_merl
from reconstruct.principled import Principled
from reconstruct.render import render
from rig.errors import ConfigError
from rig.exporters.rgl import ggx_ndf, ggx_sigma, rgl_tables, tensor_bytes, write_rgl
from sim.environments import make_environment

PLASTIC = Principled(base_color=(0.5, 0.25, 0.1), specular_roughness=0.45, specular_ior=1.5)
SMALL = {"resolution": 32, "n_theta_i": 12}
#: the issue's bound on Mitsuba's render of the .bsdf against `rig render` (relative RMSE of the
#: interior pixels, Monte Carlo noise of the two-seed mean subtracted in quadrature)
RENDER_RTOL = 0.02


@pytest.fixture(scope="module")
def plastic_bsdf(tmp_path_factory):
    path = tmp_path_factory.mktemp("rgl") / "plastic.bsdf"
    return write_rgl(path, rgl_tables(PLASTIC, 0.45**2, **SMALL)), PLASTIC


@pytest.fixture(scope="module")
def merl_bsdf(tmp_path_factory):
    # a MERL-format material: the table (trilinear reader) is the BRDF exported and rendered
    table = tabulate_merl(
        Principled(base_color=(0.9, 0.6, 0.3), base_metalness=1.0, specular_roughness=0.5)
    )
    path = tmp_path_factory.mktemp("rgl") / "merl.bsdf"
    return write_rgl(path, rgl_tables(table, 0.25, **SMALL)), table


def test_container_reads_back_with_mitsubas_reader(plastic_bsdf, tmp_path):
    from sim.mitsuba import _mi

    mi = _mi()
    path, _ = plastic_bsdf
    fields = mi.tensor_io.read(str(path))
    tables = rgl_tables(PLASTIC, 0.45**2, **SMALL)
    assert set(fields) == set(tables.fields)
    for k, v in tables.fields.items():
        assert fields[k].dtype == v.dtype and np.array_equal(fields[k], v), k
    assert fields["rgb"].shape == (2, 12, 3, 32, 32) and fields["jacobian"].tolist() == [1]
    # tables hold the closed forms: D, sigma of GGX and sigma = integral of D max(0, wi.m)
    u = np.linspace(0, 1, 32)
    np.testing.assert_allclose(fields["ndf"][0], ggx_ndf(0.2025, np.cos(u**2 * np.pi / 2)), 1e-6)
    th = np.radians(60.0)
    wi = np.array([np.sin(th), 0, np.cos(th)])
    rng = np.random.default_rng(0)
    m = rng.normal(size=(400_000, 3))
    m[:, 2] = np.abs(m[:, 2])
    m /= np.linalg.norm(m, axis=1, keepdims=True)  # uniform on the hemisphere, pdf 1/(2 pi)
    mc = np.mean(ggx_ndf(0.2025, m[:, 2]) * np.maximum(m @ wi, 0)) * 2 * np.pi
    assert ggx_sigma(0.2025, np.cos(th)) == pytest.approx(mc, rel=0.02)
    with pytest.raises(ConfigError, match=r"suffix '\.xml'; format rgl writes \.bsdf"):
        write_rgl(tmp_path / "m.xml", tables)
    assert tensor_bytes({"a": np.zeros(3, np.float32)})[:12] == b"tensor_file\0"


_PROBE = """
import mitsuba as mi
mi.set_variant("{variant}")
s = mi.load_dict({{"type": "scene", "integrator": {{"type": "path"}},
    "emitter": {{"type": "constant"}}, "sphere": {{"type": "sphere"}},
    "sensor": {{"type": "perspective", "film": {{"type": "hdrfilm", "width": 4, "height": 4}}}}}})
mi.render(s)
"""


def _mitsuba_vs_rig(path, brdf, variant, spp=256, size=16):
    from sim.mitsuba import render_sphere_mitsuba

    env = make_environment("overcast", height=32, seed=0)
    bsdf = {"type": "measured", "filename": str(path)}
    m0, normals = render_sphere_mitsuba(bsdf, env, size=size, spp=spp, seed=0, variant=variant)
    m1, _ = render_sphere_mitsuba(bsdf, env, size=size, spp=spp, seed=1, variant=variant)
    ours = render(brdf, normals, env)
    c = -1 + (np.arange(size) + 0.5) * 2 / size
    x, y = np.meshgrid(c, -c)
    inside = np.hypot(x, y) < 1 - 2.0 / size
    ref = np.linalg.norm(ours[inside])
    err = np.linalg.norm(0.5 * (m0 + m1)[inside] - ours[inside]) / ref
    noise = 0.5 * np.linalg.norm((m0 - m1)[inside]) / ref  # the two-seed mean's noise
    return err, noise


@pytest.mark.parametrize("which", ["plastic_bsdf", "merl_bsdf"])
def test_mitsuba_renders_the_bsdf_like_rig_render(request, which):
    # scalar_rgb only: llvm_ad_rgb aborts in this machine's LLVM (docs/benchmarks.md, issue 27)
    variant = "scalar_rgb"
    path, brdf = request.getfixturevalue(which)
    try:
        err, noise = _mitsuba_vs_rig(path, brdf, variant)
    finally:
        from sim.mitsuba import _mi

        _mi()  # back to scalar_rgb for the other tests
    assert noise < 0.05  # not vacuous
    assert np.sqrt(max(err**2 - noise**2, 0.0)) < RENDER_RTOL, (err, noise)

"""The principled material and the projection of BRDFs onto it (reconstruct.principled)."""

import numpy as np
import pytest

from reconstruct.bases import make_basis
from reconstruct.brdf import CookTorrance, Lambert
from reconstruct.colourspace import convert_rgb
from reconstruct.fit import FittedBRDF
from reconstruct.principled import (
    Principled,
    environment_errors,
    hemisphere_error,
    hemisphere_samples,
    project_principled,
)
from rig.errors import ConfigError
from sim.environments import make_environment

# the acceptance figures for materials inside the principled family
ROUGHNESS_RTOL = 0.02
COLOUR_RTOL = 0.01
RENDER_RTOL = 0.01


def _dirs(n, seed):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    v[:, 2] = np.abs(v[:, 2]) + 0.05
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_conductor_is_ggx_with_schlick_f0_equal_to_base_colour():
    # alpha = roughness^2: CookTorrance takes alpha itself (Mitsuba's convention)
    p = Principled(base_color=(0.9, 0.6, 0.3), base_metalness=1.0, specular_roughness=0.5)
    ct = CookTorrance(0.0, (0.9, 0.6, 0.3), 0.25, "schlick")
    wi, wo = _dirs(500, 1), _dirs(500, 2)
    np.testing.assert_allclose(p.eval(wi, wo), ct.eval(wi, wo), rtol=1e-12)


def test_dielectric_closed_form_at_normal_incidence_and_coat():
    # wi = wo = n: h = n, m5 = 0, F_d = f0 = 0.04 at ior 1.5; GGX lobe D(1) / 4 = 1/(4 pi a^2)
    n = np.array([[0.0, 0.0, 1.0]])
    r, base = 0.5, np.array([0.5, 0.2, 0.1])
    lobe = 1.0 / (4 * np.pi * r**4)
    p = Principled(base_color=tuple(base), specular_roughness=r, specular_ior=1.5)
    np.testing.assert_allclose(p.eval(n, n)[0], (1 - 0.04) * base / np.pi + 0.04 * lobe)
    c = Principled(
        base_color=tuple(base), specular_roughness=r, coat_weight=0.5, coat_roughness=0.2
    )
    fc = 0.5 * 0.04  # coat weight x Schlick of n.v = 1
    coat = 1.0 / (4 * np.pi * 0.2**4)
    np.testing.assert_allclose(c.eval(n, n)[0], (1 - fc) * p.eval(n, n)[0] + fc * coat)


def test_hemisphere_quadrature_integrates_a_lambertian():
    # integral over wo and wi of (1/pi) cos(theta_i) = 2 pi; midpoint nodes, horizon pairs dropped
    s = hemisphere_samples()
    assert abs(np.sum(s.weights * s.wi[:, 2] / np.pi) / (2 * np.pi) - 1) < 0.01
    assert np.all(s.wi[:, 2] > 0) and np.all(s.wo[:, 2] > 0)


def test_bad_parameters_are_clear_errors():
    with pytest.raises(
        ConfigError, match=r"base_metalness=2 is not allowed; expected a number in \[0, 1\]"
    ):
        Principled(base_metalness=2)
    with pytest.raises(ConfigError, match=r"specular_ior=0.5 is not allowed; expected >= 1"):
        Principled(specular_ior=0.5)
    with pytest.raises(ConfigError, match=r"base_color=1.5 is not allowed"):
        Principled(base_color=1.5)


FAMILIES = {
    "lambertian": Lambert((0.6, 0.5, 0.4)),
    "ggx conductor": CookTorrance(0.0, (0.95, 0.7, 0.4), 0.3**2, "schlick"),
    "ggx plastic": Principled(base_color=(0.5, 0.2, 0.1), specular_roughness=0.4, specular_ior=1.5),
}
EXPECTED = {
    "lambertian": {"base_color": (0.6, 0.5, 0.4), "base_metalness": 0.0},
    "ggx conductor": {
        "base_color": (0.95, 0.7, 0.4),
        "base_metalness": 1.0,
        "specular_roughness": 0.3,
    },
    "ggx plastic": {
        "base_color": (0.5, 0.2, 0.1),
        "base_metalness": 0.0,
        "specular_weight": 1.0,
        "specular_roughness": 0.4,
        "specular_ior": 1.5,
        "coat_weight": 0.0,
    },
}


@pytest.fixture(scope="module")
def fits():
    return {k: project_principled(m) for k, m in FAMILIES.items()}


@pytest.mark.parametrize("family", list(FAMILIES))
def test_projection_recovers_the_parameters_of_each_family(fits, family):
    fit = fits[family]
    mat = fit.material
    assert fit.hemisphere_rel_rmse < 1e-4
    for key, want in EXPECTED[family].items():
        got = getattr(mat, key)
        if key == "base_color":
            np.testing.assert_allclose(got, want, rtol=COLOUR_RTOL)
        elif key == "specular_roughness":
            assert abs(got / want - 1) <= ROUGHNESS_RTOL, (key, got, want)
        else:
            assert abs(got - want) <= 0.01 * max(1.0, want), (key, got, want)
    if family == "lambertian":  # no specular lobe left
        assert mat.base_metalness * mat.specular_weight < 1e-3 and mat.specular_weight < 1e-3


@pytest.mark.parametrize("family", list(FAMILIES))
def test_projection_renders_like_the_source(fits, family):
    envs = {k: make_environment(k, height=16, seed=0) for k in ("sunny", "sunset")}
    errors = environment_errors(FAMILIES[family], fits[family].material, envs, size=24)
    assert set(errors) == {"sunny", "sunset"}
    assert max(errors.values()) < RENDER_RTOL, errors


def test_a_lossy_projection_reports_its_error():
    # Ward's lobe is not GGX: the error is what is lost, the same as hemisphere_error says
    from reconstruct.brdf import Ward

    src = Ward(diffuse=(0.3, 0.3, 0.3), specular=(0.2, 0.2, 0.2), alpha=0.3)
    fit = project_principled(src, starts=((0.0, 0.3, 0.0),))
    assert 1e-3 < fit.hemisphere_rel_rmse < 0.5
    assert fit.hemisphere_rel_rmse == pytest.approx(hemisphere_error(fit.material, src), rel=1e-6)


def test_fitted_brdf_in_acescg_is_projected_in_linear_srgb():
    # a FittedBRDF holding only the Lambertian function in ACEScg: the principled base colour is
    # the same albedo converted exactly to linear sRGB (no per-channel fitting against it)
    basis = make_basis("halfdiff", n_theta_h=4)
    albedo_aces = np.array([0.5, 0.35, 0.2])
    coef = np.zeros((3, basis.n_functions))
    coef[:, 0] = albedo_aces
    fitted = FittedBRDF(basis, coef, colour_space="ACEScg")
    fit = project_principled(fitted, starts=((0.0, 0.3, 0.0),))
    want = convert_rgb(albedo_aces, "ACEScg", "linear-sRGB")
    assert np.max(np.abs(want - albedo_aces)) > 0.02  # the conversion matters here
    np.testing.assert_allclose(fit.material.base_color, want, rtol=COLOUR_RTOL / 10)
    assert fit.colour_space == "linear-sRGB"


def test_projection_refuses_unusable_sources():
    from rig.errors import InputError

    with pytest.raises(InputError, match="the BRDF is zero over the hemisphere"):
        project_principled(Lambert(0.0))
    with pytest.raises(InputError, match=r"a BRDF in 'ACEScg' without in_space\(\) cannot be"):
        project_principled(Lambert(0.5), colour_space="ACEScg")


def test_merl_table_projects_onto_its_source():
    # a tabulated conductor (nearest-bin lookups, no data below the horizon's bin centres): the
    # projection recovers the roughness and fits the table at least as well as the material
    # the table was made from does
    from reconstruct.merl import tabulate_merl

    source = Principled(base_color=(0.95, 0.7, 0.4), base_metalness=1.0, specular_roughness=0.4)
    table = tabulate_merl(source)
    fit = project_principled(table)
    assert abs(fit.material.specular_roughness / 0.4 - 1) <= ROUGHNESS_RTOL
    assert fit.hemisphere_rel_rmse <= hemisphere_error(source, table)


# --- canonical parameters (issue 27) ---------------------------------------------------------
#: the issue's bounds for rig's own principled materials tabulated as MERL and projected
MERL_PROJECTION_RMSE = 0.03
MERL_PARAM_RTOL = 0.05
QUICK = {"samples": hemisphere_samples(16, 10, 8), "starts": ((0.0, 0.3, 0.0), (1.0, 0.3, 0.0))}


@pytest.mark.parametrize(
    "truth",
    [
        Principled(base_color=(0.5, 0.25, 0.1), specular_roughness=0.45, specular_ior=1.5),
        Principled(
            base_color=(0.2, 0.4, 0.6), specular_roughness=0.6, coat_weight=0.6, coat_roughness=0.3
        ),
    ],
    ids=["plastic", "coated"],
)
def test_merl_table_of_a_principled_material_projects_to_its_parameters(truth):
    from reconstruct.merl import tabulate_merl

    fit = project_principled(tabulate_merl(truth), **QUICK)
    mat = fit.material
    assert fit.hemisphere_rel_rmse <= MERL_PROJECTION_RMSE
    np.testing.assert_allclose(mat.base_color, truth.base_color, rtol=MERL_PARAM_RTOL)
    assert mat.base_metalness < 0.01
    assert abs(mat.specular_roughness / truth.specular_roughness - 1) <= MERL_PARAM_RTOL
    # IOR 1.5 and weight 1 held (exactly), the coat only where there is one
    assert mat.specular_ior == 1.5 and mat.specular_weight == 1.0
    assert fit.held["specular_ior"] == 1.5 and fit.held["specular_weight"] == 1.0
    if truth.coat_weight == 0:
        assert mat.coat_weight == 0.0 and fit.held["coat_weight"] == 0.0
    else:
        assert "coat_weight" not in fit.held
        assert abs(mat.coat_weight / truth.coat_weight - 1) <= MERL_PARAM_RTOL
        assert abs(mat.coat_roughness / truth.coat_roughness - 1) <= MERL_PARAM_RTOL
    assert "held at canonical values: specular_weight 1, specular_ior 1.5" in fit.summary()


def test_projection_fits_only_the_observed_theta_d_when_asked():
    # a plastic measured up to theta_d 40 deg; beyond it the source is made 5x darker (an
    # extrapolation gone wrong): fitted below 40 deg, the projection recovers the plastic
    # exactly; over the whole hemisphere it does not
    truth = Principled(base_color=(0.5, 0.25, 0.1), specular_roughness=0.45, specular_ior=1.5)

    class Extrapolated:
        def eval(self, wi, wo):
            td = 0.5 * np.degrees(np.arccos(np.clip(np.sum(wi * wo, axis=-1), -1, 1)))
            return truth.eval(wi, wo) * np.where(td < 45.0, 1.0, 0.2)[..., None]

    src = Extrapolated()
    observed = project_principled(src, theta_d_max_deg=40.0, **QUICK)
    assert observed.hemisphere_rel_rmse < 1e-4
    np.testing.assert_allclose(observed.material.base_color, truth.base_color, rtol=1e-3)
    assert abs(observed.material.specular_roughness / 0.45 - 1) < 1e-3
    assert "theta_d < 40 deg (observed)" in observed.summary()
    everywhere = project_principled(src, **QUICK)
    assert everywhere.hemisphere_rel_rmse > 0.05
    from rig.errors import InputError

    with pytest.raises(InputError, match=r"theta_d_max_deg=95 is not allowed; expected degrees"):
        project_principled(src, theta_d_max_deg=95)

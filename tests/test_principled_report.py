"""The report's principled-fit section (rig.report.principled_section)."""

import numpy as np

from reconstruct.bases import make_basis
from reconstruct.fit import FittedBRDF
from rig.report.principled_section import principled_section
from sim.environments import make_environment


def test_section_shows_parameters_errors_and_side_by_side_renders():
    basis = make_basis("halfdiff", n_theta_h=4)
    coef = np.zeros((3, basis.n_functions))
    coef[:, 0] = (0.6, 0.5, 0.4)  # a Lambertian in linear sRGB: the projection is exact
    envs = {k: make_environment(k, height=8, seed=0) for k in ("sunny", "sunset")}
    numbers: dict = {}
    sec = principled_section(FittedBRDF(basis, coef), numbers, envs, size=64)
    table = dict(sec.table)
    # labelled in words, the colour with its space, rounded to what a parameter means
    assert table["base colour, R / G / B (linear-sRGB)"] == "0.600 / 0.500 / 0.400"
    assert table["metalness (0 dielectric, 1 metal)"] == "0.000"
    assert not [k for k in table if "_" in k]
    assert [f.title for f in sec.figures] == ["under 'sunny'", "under 'sunset'", "slices"]
    assert all(f.png.startswith(b"\x89PNG") for f in sec.figures)
    assert set(numbers) == {
        "principled.hemisphere_rel_rmse",
        "principled.sunny.rel_rmse",
        "principled.sunset.rel_rmse",
    }
    assert max(numbers.values()) < 1e-4 and sec.status == "ok"


def test_section_without_a_fit_says_why():
    from reconstruct.brdf import Lambert

    sec = principled_section(Lambert(0.0), {}, {})
    assert sec.status == "missing"
    assert (
        "no principled fit: principled projection: the BRDF is zero over the hemisphere" in sec.text
    )


def test_section_projects_the_region_the_file_records_as_observed():
    """The report projected over the whole hemisphere while `rig brdf export` fitted the observed
    theta_d: a source right below theta_d 45 deg and 5x dark beyond (an extrapolation gone
    wrong) must land on the true plastic when its file says theta_d was observed to 40 deg."""
    from reconstruct.principled import Principled

    truth = Principled(base_color=(0.5, 0.25, 0.1), specular_roughness=0.45, specular_ior=1.5)

    class Extrapolated:
        colour_space = "linear-sRGB"

        def __init__(self, settings):
            self.settings = settings

        def eval(self, wi, wo):
            td = 0.5 * np.degrees(np.arccos(np.clip(np.sum(wi * wo, axis=-1), -1, 1)))
            return truth.eval(wi, wo) * np.where(td < 45.0, 1.0, 0.2)[..., None]

    observed, everywhere = {}, {}
    sec = principled_section(
        Extrapolated({"observed": {"theta_d_max_deg": 40.0}}), observed, {}, size=16
    )
    principled_section(Extrapolated({}), everywhere, {}, size=16)
    assert observed["principled.hemisphere_rel_rmse"] < 1e-3
    assert everywhere["principled.hemisphere_rel_rmse"] > 0.05
    label = "relative RMSE of ρ cos θ over the observed θd < 40°, principled vs measured"
    assert dict(sec.table)[label] == f"{observed['principled.hemisphere_rel_rmse']:.1%}"
    assert dict(sec.table)["specular roughness"] == "0.450"

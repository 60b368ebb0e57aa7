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

"""BRDF file round trip, format errors, MERL export, plausibility report."""

from dataclasses import replace

import numpy as np
import pytest

from reconstruct import make_brdf
from reconstruct.bases import make_basis
from reconstruct.brdffile import export_merl, load_brdf, save_brdf
from reconstruct.colourspace import convert_rgb
from reconstruct.fit import FittedBRDF
from reconstruct.frames import half_diff_to_io
from reconstruct.merl import SCALES, bin_centres, read_merl
from reconstruct.plausibility import plausibility
from rig.errors import ConfigError, FormatError, InputError


def fitted(name="halfdiff", **params):
    basis = make_basis(name, **params)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(3, basis.n_functions)) * (rng.random((3, basis.n_functions)) < 0.3)
    return FittedBRDF(basis, x, {"lambda": "auto", "pixels": 10}, {"residual_rel": 0.01})


@pytest.mark.parametrize(("name", "params"), [("halfdiff", {"n_theta_h": 9}),
                                              ("paper", {"n_bands": 3, "n_cosines": 2})])  # fmt: skip
def test_round_trip_is_exact(tmp_path, name, params):
    f = fitted(name, **params)
    path = save_brdf(tmp_path / "m.npz", f)
    g = load_brdf(path)
    assert g.basis == f.basis
    np.testing.assert_array_equal(g.coefficients, f.coefficients)
    assert g.settings == f.settings and g.diagnostics == f.diagnostics
    assert g.colour_space == f.colour_space == "linear-sRGB"
    assert not list(tmp_path.glob("*.part"))
    with np.load(path, allow_pickle=False) as z:  # readable without pickle
        assert str(z["format"]) == "rig-brdf" and int(z["version"]) == 2
        assert str(z["colour_space"]) == "linear-sRGB" and str(z["units"]) == "1/sr"


def test_colour_space_round_trip_and_exact_conversion(tmp_path):
    f = replace(fitted(), colour_space="ACEScg")
    g = load_brdf(save_brdf(tmp_path / "m.npz", f))
    assert g.colour_space == "ACEScg"
    # rho is linear in the coefficients: converting them converts rho at every direction
    wi, wo = half_diff_to_io(np.array([0.2, 0.7]), np.array([0.4, 1.1]), np.array([0.3, 2.0]))
    srgb = g.in_space("sRGB")
    assert srgb.colour_space == "linear-sRGB"
    expected = convert_rgb(g.eval(wi, wo), "ACEScg", "linear-sRGB")
    np.testing.assert_allclose(srgb.eval(wi, wo), expected, rtol=1e-12, atol=1e-15)
    # the ACEScg white (1, 1, 1) is the sRGB white: Bradford adaptation keeps neutrals neutral
    # (to 2e-4: colour-science states the ACES white point's chromaticity to 4 decimals)
    np.testing.assert_allclose(convert_rgb(np.ones(3), "ACEScg", "sRGB"), np.ones(3), atol=2e-4)
    with pytest.raises(ConfigError, match=r"'XYZ' is not a known linear RGB space"):
        replace(f, colour_space="XYZ")


def test_version_1_files_are_refused_with_a_refit_hint(tmp_path):
    path = save_brdf(tmp_path / "m.npz", fitted())
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files if k not in ("colour_space", "units")}
    np.savez(tmp_path / "v1.npz", **{**arrays, "version": np.array(1)})
    with pytest.raises(FormatError, match="version 1 does not record its colour space; refit"):
        load_brdf(tmp_path / "v1.npz")


def test_wrong_version_and_missing_key(tmp_path):
    path = save_brdf(tmp_path / "m.npz", fitted())
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    np.savez(tmp_path / "v3.npz", **{**arrays, "version": np.array(3)})
    with pytest.raises(FormatError, match="version 3 is not supported"):
        load_brdf(tmp_path / "v3.npz")
    del arrays["coefficients"]
    np.savez(tmp_path / "missing.npz", **arrays)
    with pytest.raises(FormatError, match=r"missing key.*coefficients"):
        load_brdf(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(FormatError, match=r"junk.npz: not a rig BRDF file \(an .npz archive"):
        load_brdf(tmp_path / "junk.npz")
    with pytest.raises(InputError, match="no such BRDF file"):
        load_brdf(tmp_path / "absent.npz")


def test_merl_export_holds_the_brdf_at_bin_centres(tmp_path):
    basis = make_basis("halfdiff", n_theta_h=6, n_theta_d=2)
    x = np.abs(np.random.default_rng(2).normal(size=(3, basis.n_functions)))
    f = FittedBRDF(basis, x)
    export_merl(f, tmp_path / "m.binary")
    merl = read_merl(tmp_path / "m.binary")
    th, td, pd = (a.reshape(-1) for a in bin_centres())
    pick = np.random.default_rng(3).choice(th.size, 5000, replace=False)
    wi, wo = half_diff_to_io(th[pick], td[pick], pd[pick])
    ok = (wi[:, 2] > 0) & (wo[:, 2] > 0)
    assert ok.sum() > 1000
    table = merl.table.reshape(3, -1)[:, pick].T * SCALES  # what the file holds, in 1/sr
    np.testing.assert_allclose(table[ok], f.eval(wi[ok], wo[ok]), rtol=1e-12)
    assert np.all(table[~ok] < 0)  # no data below the horizon


def test_plausibility_of_known_models():
    lam = plausibility(make_brdf("lambert", albedo=(0.2, 0.5, 0.8)))
    np.testing.assert_allclose(lam.albedo, np.tile([0.2, 0.5, 0.8], (7, 1)), rtol=1e-9)
    assert lam.negative_fraction == 0 and lam.reciprocity_error < 1e-12 and lam.energy_conserving
    paper = FittedBRDF(make_basis("paper", n_bands=3, n_cosines=3),
                       np.tile(np.linspace(-1, 1, 18), (3, 1)))  # fmt: skip
    rep = plausibility(paper)
    assert rep.negative_fraction > 0 and rep.reciprocity_error > 1e-3
    hd = plausibility(fitted(n_theta_h=5))
    assert hd.reciprocity_error < 1e-9
    assert set(rep.summary()) >= {"negative_fraction", "reciprocity_error", "albedo"}


def test_plausibility_verdict_fails_on_each_violation_alone():
    """Each check can fail on its own, and the verdict names which (must-be-False cases)."""
    basis = make_basis("halfdiff", n_theta_h=5, n_theta_d=1, n_phi_d=1)
    ok = plausibility(FittedBRDF(basis, np.tile([0.5] + [0.0] * (basis.n_functions - 1), (3, 1))))
    assert ok.plausible and ok.problems() == ""
    # a Lambertian term of albedo 1.5: gains energy, nothing else wrong
    hot = plausibility(make_brdf("lambert", albedo=(1.5, 0.5, 0.5)))
    assert not hot.plausible and hot.problems().startswith("directional albedo up to 1.500")
    # a negative Lambertian term in one channel: a third of the values below zero
    coef = np.zeros((3, basis.n_functions))
    coef[:, 0] = [0.5, 0.5, -0.1]
    neg = plausibility(FittedBRDF(basis, coef))
    assert not neg.plausible and neg.problems() == "33.3% of its values are negative (allowed 0.5%)"
    # the paper basis with these coefficients is not reciprocal (and negative)
    paper = FittedBRDF(make_basis("paper", n_bands=3, n_cosines=3),
                       np.tile(np.linspace(-1, 1, 18), (3, 1)))  # fmt: skip
    assert "reciprocity error" in plausibility(paper).problems()

"""Physical plausibility of a BRDF: negativity, reciprocity, energy (white furnace). Pure numpy.

`plausibility(brdf)` samples rho on a fixed grid of (wi, wo) pairs over the upper hemisphere and
returns a frozen `PlausibilityReport`:

* ``negative_fraction``: fraction of sampled values (all channels) below zero;
* ``reciprocity_error``: max |rho(wi, wo) - rho(wo, wi)| / max |rho| over the samples;
* ``albedo`` (n_incidence, C): directional albedo a(theta_i) = integral rho cos(theta_o) dwo at
  the incidence angles ``incidence_deg`` (energy conservation asks a <= 1 everywhere).

The verdict `PlausibilityReport.plausible` asks for all three: at most `NEGATIVE_LIMIT` of the
values below zero (a sparse fit in a basis of signed functions is not constrained to rho >= 0;
a fraction above this means the data did not determine the lobe, or the input was not radiance),
reciprocity to `RECIPROCITY_LIMIT` and energy conservation; `problems` says which failed. A
BRDF fitted under relative light intensities (``relative``: an imported image set) is known up
to one common scale only: its shape is checked (negativity, reciprocity) and the energy check
becomes a warning (`warnings`), since any albedo is one scale away from <= 1.

A fitted BRDF also carries its fit residual (``diagnostics["residual_rel"]``, relative RMS):
above `RESIDUAL_LIMIT` the model cannot explain the data (wrong normals, lighting or response,
an outlier region), and such a fit is not called plausible whatever its values look like.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reconstruct.frames import from_spherical

NEGATIVE_LIMIT = 0.005
RECIPROCITY_LIMIT = 1e-3
ENERGY_LIMIT = 1.0 + 1e-3
#: a fit leaving more than this relative RMS residual does not explain its data
RESIDUAL_LIMIT = 0.20


@dataclass(frozen=True, eq=False)
class PlausibilityReport:
    """See the module docstring. ``max_albedo`` is the largest albedo over angles and channels."""

    negative_fraction: float
    reciprocity_error: float
    incidence_deg: np.ndarray
    albedo: np.ndarray
    residual_rel: float | None = None  # the fit's relative RMS residual, when a fit made it
    relative: bool = False

    @property
    def max_albedo(self) -> float:
        return float(np.max(self.albedo))

    @property
    def energy_conserving(self) -> bool:
        return self.max_albedo <= ENERGY_LIMIT

    @property
    def plausible(self) -> bool:
        """No more than `NEGATIVE_LIMIT` negative, reciprocal and energy conserving."""
        return not self.problems()

    def problems(self) -> str:
        """What makes the BRDF implausible ('' when nothing does), one clause per failed check."""
        out = []
        if not self.negative_fraction <= NEGATIVE_LIMIT:
            out.append(
                f"{self.negative_fraction:.1%} of its values are negative (allowed "
                f"{NEGATIVE_LIMIT:.1%})"
            )
        if not self.reciprocity_error <= RECIPROCITY_LIMIT:
            out.append(f"reciprocity error {self.reciprocity_error:.2g} > {RECIPROCITY_LIMIT:g}")
        if not self.energy_conserving and not self.relative:
            out.append(f"directional albedo up to {self.max_albedo:.3f} > 1 (gains energy)")
        out += self._residual_problem()
        return "; ".join(out)

    def _residual_problem(self) -> list[str]:
        r = self.residual_rel
        if r is None or r <= RESIDUAL_LIMIT:
            return []
        return [
            f"fit residual {r:.0%} > {RESIDUAL_LIMIT:.0%}: the model cannot explain the data "
            "(check the normals, the lighting, the response and the mask)"
        ]

    def warnings(self) -> str:
        """What cannot be checked ('' when nothing): the energy of a relative-scale BRDF."""
        if self.relative:
            return (f"relative scale: the light intensities are relative, so the BRDF is known up "
                    f"to one common factor; its directional albedo reads up to "
                    f"{self.max_albedo:.3f} in these units and energy conservation is not "
                    "checked (give the set a --reference-albedo to make it absolute)")  # fmt: skip
        return ""

    def summary(self) -> dict:
        return {
            "negative_fraction": self.negative_fraction,
            "reciprocity_error": self.reciprocity_error,
            "incidence_deg": self.incidence_deg.tolist(),
            "albedo": self.albedo.tolist(),
            "max_albedo": self.max_albedo,
            "residual_rel": self.residual_rel,
            "plausible": self.plausible,
            "problems": self.problems(),
            "scale": "relative" if self.relative else "absolute",
            "warnings": self.warnings(),
        }


def hemisphere_quadrature(n_theta: int, n_phi: int) -> tuple[np.ndarray, np.ndarray]:
    """Directions (n_theta n_phi, 3) and weights cos(theta) dw: Gauss-Legendre in cos(theta) on
    [0, 1] times the midpoint rule in phi; the weights sum to pi."""
    x, w = np.polynomial.legendre.leggauss(n_theta)
    mu, wmu = 0.5 * (x + 1.0), 0.5 * w
    phi = 2.0 * np.pi * (np.arange(n_phi) + 0.5) / n_phi
    d = from_spherical(np.arccos(mu)[:, None], phi[None, :]).reshape(-1, 3)
    weights = (wmu * mu)[:, None] * np.full(n_phi, 2.0 * np.pi / n_phi)[None, :]
    return d, weights.reshape(-1)


def plausibility(
    brdf,
    *,
    incidence_deg=(0, 15, 30, 45, 60, 75, 85),
    n_theta: int = 48,
    n_phi: int = 96,
    relative: bool = False,
) -> PlausibilityReport:
    """Plausibility report of any BRDF with ``eval(wi, wo) -> (..., C)`` (and of its fit's
    residual, when it carries ``diagnostics["residual_rel"]``; ``relative``: its scale is
    relative, module doc)."""
    inc = np.asarray(incidence_deg, dtype=float)
    wo_q, wts = hemisphere_quadrature(n_theta, n_phi)
    albedo = []
    values = []
    for t in np.radians(inc):
        wi = np.broadcast_to(from_spherical(t, 0.0), wo_q.shape)
        rho = np.asarray(brdf.eval(wi, wo_q))
        albedo.append(wts @ rho)
        values.append(rho)
    vals = np.concatenate(values)
    # reciprocity on pseudo-random pairs away from the horizon (fixed seed: reproducible)
    gen = np.random.default_rng(12345)
    a = from_spherical(np.arccos(gen.uniform(0.05, 1, 4096)), gen.uniform(-np.pi, np.pi, 4096))
    b = from_spherical(np.arccos(gen.uniform(0.05, 1, 4096)), gen.uniform(-np.pi, np.pi, 4096))
    fwd, bwd = np.asarray(brdf.eval(a, b)), np.asarray(brdf.eval(b, a))
    scale = max(float(np.max(np.abs(fwd))), float(np.max(np.abs(vals))), 1e-300)
    return PlausibilityReport(
        negative_fraction=float(np.mean(vals < 0)),
        reciprocity_error=float(np.max(np.abs(fwd - bwd)) / scale),
        incidence_deg=inc,
        albedo=np.asarray(albedo),
        residual_rel=_fit_residual(brdf),
        relative=relative,
    )


def _fit_residual(brdf) -> float | None:
    r = (getattr(brdf, "diagnostics", None) or {}).get("residual_rel")
    return None if r is None else float(r)


__all__ = [
    "ENERGY_LIMIT",
    "NEGATIVE_LIMIT",
    "RECIPROCITY_LIMIT",
    "RESIDUAL_LIMIT",
    "PlausibilityReport",
    "hemisphere_quadrature",
    "plausibility",
]

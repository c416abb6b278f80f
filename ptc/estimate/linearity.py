"""The response curve of a series, and photon-transfer points taken back to a linear response.

A sensor whose output compresses near saturation (mean μ = f(s), s the linear signal) compresses its
temporal variance by f'(s)² but its mean only by f(s)/s: the slope of variance against mean drops, and a
photon-transfer fit over 0–70 % of saturation gives the gain too high (on a simulated EMVA set with
K = 0.100 DN/e- and a small cubic compression: 10.19 ± 0.04 e-/DN, 5 σ off, flagged ``model_misfit``).

A series knows each level's illumination x (photons per pixel from an EMVA descriptor, else the exposure
time under steady light), so the response can be measured: the mean signal of the levels below
saturation is fitted, weighted by the temporal noise of the means (errors scaled by √(χ²/dof) when the
points scatter beyond it), with

    μ(x) = δ + r·x·(1 + c₂·(x/x_top) + c₃·(x/x_top)²),    f(s) = δ + s·(1 + c₂·s/s_top + c₃·(s/s_top)²), s = r·x,

so the small-signal response is linear (f'(0) = 1: electrons per DN are those at low signal, the gain's
usual meaning); the offset δ (a dark mismatch, stray light, an offset in the photon counts) shifts the mean
but not the variance, and without it would pass for curvature. When (c₂, c₃) differ from zero by more than ``significance_sigma`` (χ² of the pair with
their covariance), every level is taken back to the linear response before the fit: signal s = f⁻¹(μ) (:func:`linear_signal`),
variance var/f'(s)² (:func:`ptc.characterize.series.linearized_levels`). The gain's standard error then also carries the response coefficients' uncertainty
(numerical Jacobian of the whole fit). Otherwise nothing changes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ptc.estimate.fit import misfit_scale, weighted_design_fit


@dataclass(frozen=True)
class ResponseParameters:
    """Thresholds of the response-curve correction, recorded in the result.

    significance_sigma : the curvature (c₂, c₃) is corrected when its χ² (2 dof) exceeds the χ² of this
        many σ of a normal variable (e.g. 5: p ≈ 6·10⁻⁷).
    top_fraction : levels up to this fraction of the saturation signal enter the response fit.
    enabled : False: never correct (the response is still measured and recorded).
    """

    significance_sigma: float = 5.0
    top_fraction: float = 0.95
    enabled: bool = True


@dataclass(frozen=True)
class Response:
    """A fitted response μ(x) = δ + r·x·(1 + c₂·u + c₃·u²), u = x/x_top; ``cov`` of (r, c₂, c₃)."""

    r: float
    c2: float
    c3: float
    x_top: float
    offset_dn: float
    cov: np.ndarray
    chi2: float
    dof: int
    significance_z: float
    applied: bool

    def slope(self, s: np.ndarray) -> np.ndarray:
        """f'(s) of the response, s the linear signal (DN)."""
        u = s / (self.r * self.x_top)
        return 1.0 + 2.0 * self.c2 * u + 3.0 * self.c3 * u * u

    def to_dict(self) -> dict:
        return {"model": "mean = offset + r·x·(1 + c2·x/x_top + c3·(x/x_top)²)", "r_dn_per_unit": self.r,
                "c2": self.c2, "c3": self.c3, "x_top": self.x_top, "offset_dn": self.offset_dn, "covariance": np.asarray(self.cov).tolist(), "chi2": self.chi2,
                "dof": self.dof, "curvature_z": self.significance_z, "applied": self.applied}


def fit_response(x: np.ndarray, mean_dn: np.ndarray, mean_var_dn2: np.ndarray, misfit_sigma: float,
                 params: ResponseParameters) -> Response | None:
    """The response over the given levels (illumination x > 0, mean signal above dark, its variance);
    None with fewer than 6 levels (two curvature terms and an offset need some freedom to be tested)."""
    if x.size < 6 or np.any(x <= 0):
        return None
    x_top = float(x.max())
    u = x / x_top
    design = np.column_stack([x, x * u, x * u * u, np.ones_like(x)])
    theta, cov, chi2 = weighted_design_fit(design, mean_dn, mean_var_dn2)
    dof = x.size - 4
    cov = cov[:3, :3] * misfit_scale(chi2, dof, misfit_sigma)
    r, b2, b3, offset = (float(t) for t in theta)
    jac = np.array([[1.0, 0.0, 0.0], [-b2 / r ** 2, 1.0 / r, 0.0], [-b3 / r ** 2, 0.0, 1.0 / r]])
    cov = jac @ cov @ jac.T  # of (r, c2 = b2/r, c3 = b3/r)
    c = np.array([b2 / r, b3 / r])
    chi2_curvature = float(c @ np.linalg.solve(cov[1:, 1:], c))
    z = normal_z_of_chi2(chi2_curvature, 2)
    return Response(r, float(c[0]), float(c[1]), x_top, offset, cov, float(chi2), dof, z,
                    bool(params.enabled and z > params.significance_sigma))


def normal_z_of_chi2(chi2: float, dof: int) -> float:
    """The one-sided normal z with the same upper-tail probability as ``chi2`` with ``dof`` degrees of freedom."""
    from scipy import special  # scipy.stats (the same chdtrc behind chi2.sf) takes ~0.8 s to import

    p = float(special.chdtrc(dof, chi2))
    return float(-special.ndtri(p)) if p > 0 else math.inf


def linear_signal(response: Response, mean_dn: float) -> float:
    """The linear signal s with s·(1 + c₂·u + c₃·u²) = ``mean_dn`` (DN), by Newton's method from s = mean.

    The offset δ is left in the signal: whether it is light (with shot noise) or a dark mismatch (without)
    the series cannot tell, and at the low signals where it matters the curvature is negligible."""
    s = mean_dn
    s_top = response.r * response.x_top
    for _ in range(50):
        u = s / s_top
        f = s * (1.0 + response.c2 * u + response.c3 * u * u) - mean_dn
        step = f / float(response.slope(np.array(s)))
        s -= step
        if abs(step) < 1e-9 * max(abs(s), 1.0):
            break
    return float(s)

"""The affine fit and its derived figures, on constructed photon-transfer points."""

import math

import numpy as np
import pytest

from ptc.core.results import AffineFit
from ptc.estimate.bins import ChannelPoints
from ptc.estimate.fit import (
    FitError,
    FitParameters,
    combine_fits,
    derived_estimates,
    fit_points,
    point_variance,
    propagate,
    unclipped_bins,
)


def _points(a=0.5, b=4.0, n_bins=40, clip_high=15000.0, clip_low=-512.0, n_pixels=2000, n_frames=16,
            noise_seed=None, top=None):
    top = clip_high if top is None else top
    edges = (np.linspace(0, math.sqrt(top), n_bins + 1)) ** 2
    x = 0.5 * (edges[:-1] + edges[1:])
    n = np.full(n_bins, n_pixels)
    y = a * x + b
    if noise_seed is not None:
        rng = np.random.default_rng(noise_seed)
        y = y + rng.standard_normal(n_bins) * np.sqrt(point_variance(x, n, n_frames, a, b))
    return ChannelPoints("R", x, y, n, np.zeros(n_bins, int), edges[:-1], edges[1:], clip_low, clip_high,
                         -clip_low, 16383.0, n_frames, int(n.sum()))


def test_exact_line_is_recovered_exactly():
    fit, used, _ = fit_points(_points(), FitParameters())
    assert fit.a == pytest.approx(0.5, rel=1e-10)
    assert fit.b == pytest.approx(4.0, rel=1e-8)
    assert fit.chi2 == pytest.approx(0.0, abs=1e-12)
    assert used.sum() < len(used)  # the top bins touch the clip level and are dropped


def test_clip_guard_drops_bins_near_both_clip_points():
    p = _points(clip_low=0.0)
    used = unclipped_bins(p, 0.5, 4.0, 4.0)
    sigma_low = np.sqrt(0.5 * p.bin_low_dn + 4.0)
    sigma_high = np.sqrt(0.5 * p.bin_high_dn + 4.0)
    expected = (p.bin_low_dn - 4 * sigma_low > 0.0) & (p.bin_high_dn + 4 * sigma_high < p.clip_high_dn)
    np.testing.assert_array_equal(used, expected)
    assert not used[0] and not used[-1] and used[len(used) // 2]


def test_clipped_bins_do_not_bias_the_fit():
    """Variance collapses near white (clipping): the guard keeps the estimate on the line."""
    p = _points()
    collapsed = p.bin_high_dn > p.clip_high_dn - 400
    p.variance_dn2 = np.where(collapsed, 0.3 * p.variance_dn2, p.variance_dn2)
    fit, _, _ = fit_points(p, FitParameters())
    assert fit.a == pytest.approx(0.5, rel=1e-9)


def test_negative_intercept_is_clamped_and_flagged():
    p = _points(b=-3.0, clip_low=-1e6)
    fit, _, _ = fit_points(p, FitParameters())
    assert fit.b == 0.0 and "read_noise_clamped_at_zero" in fit.flags


def test_too_few_points_is_a_clear_error():
    p = _points(n_bins=3, top=200.0, clip_high=200.0, clip_low=0.0)
    with pytest.raises(FitError, match="too little signal range"):
        fit_points(p, FitParameters())


def test_misfit_inflates_errors_and_flags():
    p = _points(noise_seed=1)
    honest, _, _ = fit_points(p, FitParameters())
    p.variance_dn2 = p.variance_dn2 * (1 + 0.02 * np.sin(np.arange(len(p.signal_dn))))
    bent, _, _ = fit_points(p, FitParameters())
    assert "model_misfit" in bent.flags and "model_misfit" not in honest.flags
    assert bent.cov[0][0] > 3 * honest.cov[0][0]


def test_fit_scatter_matches_reported_error_over_seeds():
    params = FitParameters()
    fits = [fit_points(_points(noise_seed=s), params)[0] for s in range(300)]
    a = np.array([f.a for f in fits])
    se = np.sqrt(np.mean([f.cov[0][0] for f in fits]))
    assert abs(a.mean() - 0.5) < 4 * se / math.sqrt(len(a))
    assert 0.8 < a.std(ddof=1) / se < 1.2


def test_propagate_matches_analytic_delta_method():
    theta = np.array([0.5, 4.0])
    cov = np.array([[1e-6, 2e-6], [2e-6, 1e-3]])
    value, err = propagate(lambda a, b: math.sqrt(b) / a, theta, cov)
    grad = np.array([-math.sqrt(4.0) / 0.25, 0.5 / (math.sqrt(4.0) * 0.5)])
    assert value == pytest.approx(4.0)
    assert err == pytest.approx(math.sqrt(grad @ cov @ grad), rel=1e-6)


def test_combine_fits_is_inverse_covariance_mean_and_flags_disagreement():
    f1 = AffineFit(0.50, 4.0, [[1e-6, 0], [0, 1e-2]], 0, 10, (0, 1))
    f2 = AffineFit(0.52, 4.0, [[1e-6, 0], [0, 1e-2]], 0, 10, (0, 1))
    theta, cov, flags = combine_fits([f1, f2], 3.0)
    assert theta[0] == pytest.approx(0.51)
    assert "channels_disagree" in flags
    theta, cov, flags = combine_fits([f1, f1], 3.0)
    assert flags == [] and cov[0][0] == pytest.approx(0.5e-6)


def test_derived_figures_follow_their_definitions():
    theta = np.array([0.25, 2.0 ** 2 + 1 / 12])  # K = 4 e-/DN, read noise 2 DN + quantization
    e = derived_estimates(theta, np.diag([1e-8, 1e-4]), clip_signal_dn=15000.0, white_signal_dn=15000.0,
                          params=FitParameters())
    assert e["gain_e_per_dn"].value == pytest.approx(4.0)
    assert e["read_noise_dn"].value == pytest.approx(2.0)
    assert e["read_noise_e"].value == pytest.approx(8.0)
    assert e["full_well_e"].value == pytest.approx(60000.0)
    floor = math.sqrt(theta[1]) * 4.0
    assert e["dynamic_range_stops"].value == pytest.approx(math.log2(60000.0 / floor))
    assert e["dynamic_range_db"].value == pytest.approx(20 * math.log10(60000.0 / floor))
    s = 0.18 * 60000.0
    assert e["snr_18pct_db"].value == pytest.approx(20 * math.log10(s / math.sqrt(s + floor ** 2)))
    assert e["full_well_e"].flags == ["from_white_level"]
    assert all(est.stderr > 0 for est in e.values())


def test_quantization_limited_read_noise_is_flagged():
    e = derived_estimates(np.array([0.25, 0.1]), np.diag([1e-8, 1e-4]), 200.0, 255.0, FitParameters())
    assert "quantization_limited" in e["read_noise_dn"].flags
    assert e["full_well_e"].flags == ["from_highest_signal"]

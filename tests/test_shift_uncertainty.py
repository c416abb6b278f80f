"""Shifts that know their own uncertainty (issue 12): standard errors that cover the error made, smooth
scenes measured by the gradient method, no second read when every whole-period shift is zero, and
sparse star fields recognised as moved (aligned right, or refused naming the motion)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from ptc.align import shift as al
from ptc.characterize.burst import characterize_frames
from ptc.core.errors import PtcError
from ptc.simulate import load_profile
from ptc.simulate.motion import handheld_burst

PARAMS = al.AlignParameters()


class CountingBurst(Sequence):
    """A burst that counts how many frames were asked for (each ``burst[i]`` is one frame read)."""

    def __init__(self, burst):
        self.burst, self.reads = burst, 0

    def __len__(self) -> int:
        return len(self.burst)

    def __getitem__(self, index):
        frame = self.burst[index]   # IndexError past the end (how iteration stops): not a read
        self.reads += 1
        return frame


def _frames(profile, n, seed, scene, max_shift=0.0, track_px=None, object_fraction=0.0):
    burst, truth = handheld_burst(load_profile(profile), n_frames=n, seed=seed, max_shift=max_shift,
                                  object_fraction=object_fraction, scene=scene, track_px=track_px)
    return burst, truth


@pytest.mark.parametrize("profile, scene, seed, object_fraction", [
    ("fullframe-base", "chart", 1, 0.05),      # edges and a moving object: the correlation estimate
    ("fullframe-base", "smooth", 5, 0.0),      # no edges: the gradient estimate
    ("phone-base", "smooth", 6, 0.0),
])
def test_shift_standard_errors_cover_the_error_made(profile, scene, seed, object_fraction):
    burst, truth = _frames(profile, 8, seed, scene, max_shift=6.0, object_fraction=object_fraction)
    shifts = al.estimate_shifts([burst[i] for i in range(8)], PARAMS)
    true = truth.motion.shifts_px - truth.motion.shifts_px[0]
    z = []
    for s, (dy, dx) in zip(shifts[1:], true[1:]):
        assert 0 < s.dy_stderr < 0.5 and 0 < s.dx_stderr < 0.5
        z += [(s.dy - dy) / s.dy_stderr, (s.dx - dx) / s.dx_stderr]
    z = np.array(z)
    print(f"{scene}: |z| max {np.abs(z).max():.2f}, rms {np.sqrt(np.mean(z ** 2)):.2f}, methods "
          f"{sorted({s.method for s in shifts[1:]})}")
    assert np.abs(z).max() < 4.0
    assert np.sqrt(np.mean(z ** 2)) < 1.5
    if scene == "smooth":
        assert {s.method for s in shifts[1:] if max(abs(s.dy), abs(s.dx)) > 2} == {"gradient"}


@pytest.mark.parametrize("track_px", [(0.0, 0.0), (0.8, -0.6)])
def test_no_second_read_when_every_whole_period_shift_is_zero(track_px):
    """A smooth-scene tripod burst (and one that crept by less than a CFA period) is read once."""
    burst, _ = _frames("fullframe-base", 8, 2, "smooth", track_px=track_px)
    counting = CountingBurst(burst)
    result = characterize_frames(counting)
    assert counting.reads == len(burst)
    alignment = result.inputs["alignment"]
    assert alignment["second_read"] is False
    assert all(f["whole_period_shift_px"] == [0, 0] for f in alignment["frames"])
    for frame in alignment["frames"][1:]:
        assert frame["dy_stderr_px"] > 0 and frame["dx_stderr_px"] > 0 and frame["method"] in ("correlation", "gradient")
    if track_px == (0.0, 0.0):
        assert alignment["static"] and not any(f["significant"] for f in alignment["frames"])
        assert "not significant" in {s["stage"]: s["reason"] for s in result.stages["skipped"]}["align"]
    else:
        # it moved (significantly, sub-period): masks on the first pass's statistics, no second read
        assert not alignment["static"] and alignment["frames"][-1]["significant"]
        assert "every whole-period shift is zero" in {s["stage"]: s["reason"] for s in result.stages["skipped"]}[
            "second_read"]


def test_smooth_handheld_burst_gives_the_gain():
    burst, truth = _frames("phone-base", 16, 7, "smooth", max_shift=6.0)
    result = characterize_frames([burst[i] for i in range(16)])
    gain, k = result.summary["gain_e_per_dn"], truth.sensor.gain_e_per_dn
    print(f"gain {gain.value:.4f} ± {gain.stderr:.4f} (truth {k}), {gain.value / k - 1:+.2%}")
    alignment = result.inputs["alignment"]
    assert not alignment["static"] and alignment["second_read"]
    assert abs(gain.value / k - 1) < 0.015
    assert abs(gain.value - k) < 4 * gain.stderr


def test_drifting_star_field_is_aligned_right_or_refused_naming_the_motion():
    burst, truth = _frames("phone-base", 12, 8, "stars", track_px=(3.0, 4.0))
    try:
        result = characterize_frames([burst[i] for i in range(12)])
    except PtcError as err:
        assert "moved by up to" in str(err) and "px" in str(err)
        return
    assert not result.inputs["alignment"]["static"]
    gain = result.summary["gain_e_per_dn"]
    assert abs(gain.value / truth.sensor.gain_e_per_dn - 1) < 0.03


@pytest.mark.slow
@pytest.mark.parametrize("profile, scene, seed, max_shift, object_fraction", [
    ("fullframe-base", "smooth", 7, 6.0, 0.0),   # misaligned by a little everywhere, PRNU seen through the shifts
    ("fullframe-base", "chart", 3, 8.0, 0.05),   # sharp edges and a moving object
])
def test_under_model_misfit_the_error_covers_the_error_made_or_the_figure_is_withheld(
        profile, scene, seed, max_shift, object_fraction):
    burst, truth = _frames(profile, 16, seed, scene, max_shift=max_shift, object_fraction=object_fraction)
    result = characterize_frames([burst[i] for i in range(16)])
    misfit = False
    for key, true in (("gain_e_per_dn", truth.sensor.gain_e_per_dn),):   # the figure the range spread bounds
        estimate = result.summary[key]
        if "model_misfit" not in estimate.flags:
            continue
        misfit = True
        if "withheld_model_misfit" in estimate.flags:
            assert not np.isfinite(estimate.value) and key in result.inputs["misfit"]["withheld"]
        else:
            print(f"{key}: {estimate.value:.4f} ± {estimate.stderr:.4f}, truth {true}")
            assert abs(estimate.value - true) <= 3 * estimate.stderr
            assert "misfit_range_spread" in estimate.flags
    assert misfit and np.isfinite(result.summary["gain_e_per_dn"].value)   # the gain is bounded, not withheld

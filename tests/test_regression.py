"""Regression guard: `ptc fit` on the committed simulated bursts still gives the committed baselines.

Two sensors with different CFA patterns and bit depths: ``demo`` (full frame, RGGB, 14-bit) and
``phone-high-iso`` (GBRG, 10-bit). A figure that moves beyond 4 combined standard errors fails, and so
does a figure the baseline has that the result lost (``ptc.fit/1`` keys are never dropped). After an
intended change, regenerate with ``ptc fit fixtures/<name>/*.dng -o fixtures/baselines/<name>.json --force``.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from ptc.characterize.burst import characterize_files, characterize_frames
from ptc.cli.compare import text_report
from ptc.ingest import Frame, read_frame
from ptc.qa.compare import compare

FIXTURES = Path(__file__).resolve().parent.parent / "fixtures"
SENSORS = ("demo", "phone-high-iso")


def _burst(name: str) -> list[str]:
    return [str(p) for p in sorted((FIXTURES / name).glob("*.dng"))]


def _baseline(name: str) -> dict:
    return json.loads((FIXTURES / "baselines" / f"{name}.json").read_text())


def _gain_scaled(frame: Frame, factor: float) -> Frame:
    """The frame as a sensor with ``factor`` times the DN per electron (gain K divided by ``factor``)."""
    rows, cols = frame.info.period
    black = np.tile(frame.info.black_map(), (frame.info.height // rows, frame.info.width // cols))
    pixels = np.rint(black + (frame.pixels - black) * factor).astype(frame.pixels.dtype)
    return Frame(info=frame.info, pixels=pixels)


@pytest.fixture(scope="module", params=SENSORS)
def fitted(request):
    return request.param, characterize_files(_burst(request.param)).to_dict()


def test_fit_matches_the_baseline(fitted):
    name, result = fitted
    report = compare(_baseline(name), result)
    assert report.passed, text_report(report)
    assert not report.only_in_baseline, f"figures dropped from ptc.fit/1: {report.only_in_baseline}"


def test_the_guard_catches_a_sensor_with_two_percent_less_gain():
    frames = [_gain_scaled(read_frame(p), 1.02) for p in _burst("demo")]
    report = compare(_baseline("demo"), characterize_frames(frames).to_dict(), keys=["gain_e_per_dn"])
    assert not report.passed
    summary = next(c for c in report.comparisons if c.channel is None)
    assert summary.status == "moved" and summary.difference / summary.old.value == pytest.approx(-0.02 / 1.02,
                                                                                                 abs=0.004)


#: Result figure → the key of the same figure in the simulator's truth.json. The simulator's full well is
#: the pixel's; the figure a photon-transfer fit can see is where the ADC clips (saturation capacity).
TRUTH_KEYS = {"gain_e_per_dn": "gain_e_per_dn", "read_noise_e": "read_noise_e", "read_noise_dn": "read_noise_dn",
              "noise_floor_e": "noise_floor_e", "full_well_e": "saturation_capacity_e",
              "dynamic_range_stops": "dynamic_range_stops"}


def test_fit_recovers_the_simulators_truth(fitted):
    """Independent of any regenerated baseline: each figure within 4 of its own standard errors of the
    truth the simulator wrote beside the frames."""
    name, result = fitted
    truth = json.loads((FIXTURES / name / "truth.json").read_text())
    for key, truth_key in TRUTH_KEYS.items():
        figure = result["summary"][key]
        z = (figure["value"] - truth[truth_key]) / figure["stderr"]
        assert abs(z) <= 4.0, f"{name} {key}: {figure['value']:.6g} ± {figure['stderr']:.2g}, truth {truth[truth_key]:.6g}"

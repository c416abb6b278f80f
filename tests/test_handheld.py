"""ptc fit on handheld bursts: measured shifts, whole-period alignment, masks, and the same answer as a tripod."""

import math

import pytest

from ptc.characterize.burst import Parameters, characterize_frames
from ptc.simulate import load_profile
from ptc.simulate.motion import handheld_burst

N_FRAMES = 16


def _burst(max_shift, object_fraction, seed=3):
    burst, truth = handheld_burst(load_profile("fullframe-base"), n_frames=N_FRAMES, seed=seed,
                                  max_shift=max_shift, object_fraction=object_fraction)
    return [burst[i] for i in range(N_FRAMES)], truth


@pytest.fixture(scope="module")
def handheld():
    frames, truth = _burst(8.0, 0.05)
    return frames, truth, characterize_frames(frames)


@pytest.fixture(scope="module")
def tripod():
    frames, truth = _burst(0.0, 0.0)
    return characterize_frames(frames)


def _agree(a, b, sigma=4.0):
    return abs(a.value - b.value) < sigma * math.hypot(a.stderr, b.stderr)


def test_handheld_agrees_with_tripod_and_truth(handheld, tripod):
    _, truth, result = handheld
    for key in ("gain_e_per_dn", "read_noise_e"):
        assert _agree(result.summary[key], tripod.summary[key]), key
    gain = result.summary["gain_e_per_dn"]
    assert abs(gain.value - truth.sensor.gain_e_per_dn) < 4 * gain.stderr


def test_naive_unaligned_estimate_is_biased(handheld):
    frames, truth, _ = handheld
    naive = characterize_frames(frames, Parameters(align_mode="off")).summary["gain_e_per_dn"]
    # unaligned, the model cannot fit: the gain is withheld (issue 12), or, were it given, far off
    if "withheld_model_misfit" in naive.flags:
        assert "model_misfit" in naive.flags and math.isnan(naive.value)
    else:
        assert abs(naive.value - truth.sensor.gain_e_per_dn) > 10 * naive.stderr


def test_shifts_and_masks_are_recorded(handheld):
    _, truth, result = handheld
    alignment = result.inputs["alignment"]
    assert not alignment["static"] and len(alignment["frames"]) == N_FRAMES
    true = truth.motion.shifts_px - truth.motion.shifts_px[0]
    for frame, (dy, dx) in zip(alignment["frames"], true):
        assert abs(frame["dy_px"] - dy) < 0.25 and abs(frame["dx_px"] - dx) < 0.25
        assert all(v % 2 == 0 for v in frame["whole_period_shift_px"])
    removed = alignment["pixels_removed"]
    assert removed["motion"] > 0.05 * result.inputs["width"] * result.inputs["height"] * 0.5
    assert {"align", "misalignment_mask", "motion_mask"} <= set(result.stages["ran"])
    assert alignment["fixed_pattern"]["prnu_percent_indicative"] is not None


def test_tripod_burst_skips_alignment_and_keeps_every_pixel(tripod):
    assert tripod.inputs["alignment"]["static"]
    skipped = {s["stage"]: s["reason"] for s in tripod.stages["skipped"]}
    assert "static burst" in skipped["align"]
    assert tripod.inputs["width"] == load_profile("fullframe-base").width


def test_the_second_aligned_pass_has_its_own_labelled_progress(handheld):
    """The frames bar used to stall at the end of a handheld burst while pass 2 re-read every frame
    (issue 13): the re-read is announced with its label and frame count, and its frames are counted."""
    import io

    from tqdm import tqdm

    from ptc.characterize.burst import characterize_source
    from ptc.cli.fit import next_pass

    frames, _, _ = handheld
    first, passes = [], []

    def on_reread(label, n_frames):
        passes.append([label, n_frames, 0])

        def seen(frame):
            passes[-1][2] += 1
        return seen

    characterize_source(lambda: frames, Parameters(), on_frame=first.append, on_reread=on_reread)
    assert len(first) == N_FRAMES
    assert passes == [["aligning (pass 2)", N_FRAMES, N_FRAMES]]  # every frame used, each counted once
    with tqdm(total=N_FRAMES, desc="reading", file=io.StringIO()) as bar:  # the fit command's bar, drawn
        bar.update(N_FRAMES)
        count = next_pass(bar, "aligning (pass 2)", N_FRAMES)
        assert (bar.n, bar.total) == (0, N_FRAMES) and bar.desc.startswith("aligning (pass 2)")
        for frame in frames:
            count(frame)
        assert bar.n == N_FRAMES

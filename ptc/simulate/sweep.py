"""A camera across its ISOs: analog gain that follows the ISO, a conversion-gain switch, digital ISOs.

The read chain of one analog ISO has two noise sources (docs/sweep.md):

* pre-gain noise σ_pre (e-, the pixel and column amplifier; lower in the high-conversion-gain mode),
* post-gain noise σ_post (DN, the ADC and what follows the programmable gain),

so the read noise in DN is σ_DN² = (σ_pre / K)² + σ_post² with K (e-/DN) = K_base · ISO_base / ISO.
The simulator draws them as one Gaussian of σ_e = √(σ_pre² + (K·σ_post)²) electrons before the ADC,
which has the same distribution. An ISO above the highest analog one is *digital*: the frame of the
highest analog ISO multiplied by m = ISO / ISO_analog_max above black (rounded, clipped), so only
about one code in m is used and the input-referred noise stops falling.

Each ISO is one burst (:func:`simulate_iso`); :func:`sweep_truth` is what a sweep analysis should find.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from ptc.core.frame import Frame
from ptc.simulate import profiles as pr
from ptc.simulate.capture import (
    Burst,
    Truth,
    burst_truth,
    dark_electrons,
    illumination_factors,
    sensor_pattern,
)
from ptc.simulate.scene import RAMP_PEAK_LEVEL


@dataclass(frozen=True)
class AnalogSegment:
    """One conversion-gain mode: from which ISO on it is used, its noise and its well.

    from_iso : lowest ISO read in this mode.  pre_gain_noise_e : σ_pre, e- rms.
    post_gain_noise_dn : σ_post, DN rms (of the ADC).  full_well_e : the pixel's capacity in this mode, e-.
    """

    from_iso: float
    pre_gain_noise_e: float
    post_gain_noise_dn: float
    full_well_e: float


@dataclass(frozen=True)
class SweepCamera:
    """A simulated camera swept over ``isos``.

    sensor : the profile at ``base_iso`` (size, levels, dark current, fixed pattern, camera name);
        its gain, read noise, full well and ISO are replaced per ISO.
    base_gain_e_per_dn : K at ``base_iso``; K·ISO is constant over the analog ISOs.
    segments : the conversion-gain modes, by increasing ``from_iso`` (the first from ``base_iso``).
    analog_max_iso : the highest analog ISO; above it the gain is digital.
    """

    sensor: pr.Profile
    isos: tuple[float, ...]
    base_iso: float
    base_gain_e_per_dn: float
    segments: tuple[AnalogSegment, ...]
    analog_max_iso: float

    def analog_iso(self, iso: float) -> float:
        """The ISO the analog chain runs at for ``iso`` (capped at the highest analog ISO)."""
        return min(iso, self.analog_max_iso)

    def digital_multiplier(self, iso: float) -> float:
        """The digital gain applied to the analog output at ``iso`` (1 for analog ISOs)."""
        return iso / self.analog_iso(iso)

    def segment(self, iso: float) -> AnalogSegment:
        """The conversion-gain mode the analog chain is in at ``iso``."""
        analog = self.analog_iso(iso)
        return [s for s in self.segments if s.from_iso <= analog][-1]

    def analog_gain_e_per_dn(self, iso: float) -> float:
        """K of the analog chain at ``iso``, e-/DN."""
        return self.base_gain_e_per_dn * self.base_iso / self.analog_iso(iso)

    def profile(self, iso: float) -> pr.Profile:
        """The sensor as the analog chain reads it at ``iso`` (before any digital gain)."""
        seg, gain = self.segment(iso), self.analog_gain_e_per_dn(iso)
        read_noise_e = math.hypot(seg.pre_gain_noise_e, gain * seg.post_gain_noise_dn)
        return replace(self.sensor, name=f"{self.sensor.name}-iso{round(iso)}", gain_e_per_dn=gain,
                       read_noise_e=read_noise_e, full_well_e=seg.full_well_e, iso=float(iso))


#: The shipped sweep camera: 14 bits, K = 6 e-/DN at ISO 100 (unity gain at ISO 600), low conversion
#: gain up to ISO 640, high from ISO 800, analog up to ISO 6400, digital ×2 and ×4 at 12800 and 25600.
SWEEP_ISOS = (100.0, 200.0, 400.0, 640.0, 800.0, 1600.0, 3200.0, 6400.0, 12800.0, 25600.0)


def default_camera(width: int = 640, height: int = 480, isos: Sequence[float] = SWEEP_ISOS,
                   sensor: pr.Profile | None = None) -> SweepCamera:
    """The shipped sweep camera (see :data:`SWEEP_ISOS`) at a frame size of choice, built on ``sensor``
    (default: the ``fullframe-base`` profile; its levels, dark current and fixed pattern are kept)."""
    base = sensor if sensor is not None else pr.load_profile("fullframe-base")
    sensor = replace(base, name="sweep", width=width, height=height, camera_model="SimSweep14",
                     description="ptc sweep camera: ISO-dependent analog gain, a conversion-gain switch at "
                                 "ISO 800, digital ISOs above 6400")
    segments = (AnalogSegment(100.0, 3.0, 2.0, 92000.0), AnalogSegment(800.0, 1.2, 1.8, 30000.0))
    return SweepCamera(sensor, tuple(float(i) for i in isos), 100.0, 6.0, segments, 6400.0)


class DigitalBurst(Sequence):
    """A burst of the analog chain with a digital gain ``multiplier`` applied above black."""

    def __init__(self, analog: Burst, multiplier: float):
        self.analog, self.multiplier = analog, multiplier

    def __len__(self) -> int:
        return len(self.analog)

    def __getitem__(self, index: int) -> Frame:
        frame = self.analog[index]
        profile = self.analog.profile
        rows, cols = profile.period
        black = np.tile(pr.black_map_dn(profile), (profile.height // rows, profile.width // cols))
        scaled = np.floor(black + self.multiplier * (frame.pixels - black) + 0.5)
        pixels = np.clip(scaled, 0, profile.white_level_dn).astype(np.uint16)
        return Frame(info=frame.info, pixels=pixels)


@dataclass(frozen=True)
class IsoTruth:
    """What one ISO of the sweep was made with.

    gain_e_per_dn : K of the file's DN (analog K / digital multiplier).
    read_noise_e : input-referred read noise √(σ_pre² + (K_analog·σ_post)²), e- (quantization excluded).
    read_noise_dn : read noise in the file's DN (read_noise_e / gain_e_per_dn).
    pre_gain_noise_e, post_gain_noise_dn : the analog chain's two noise sources (σ_post in analog DN).
    digital_multiplier : 1 for analog ISOs.  analog_iso : the ISO the analog chain ran at.
    segment : index of the conversion-gain mode.  analog : the truth of the analog burst (before the
        digital gain; for an analog ISO the burst itself).
    """

    iso: float
    gain_e_per_dn: float
    read_noise_e: float
    read_noise_dn: float
    pre_gain_noise_e: float
    post_gain_noise_dn: float
    digital_multiplier: float
    analog_iso: float
    segment: int
    analog: Truth

    def to_dict(self) -> dict:
        """JSON-ready data."""
        return asdict(self)


#: Fraction of the columns (on the left) that get no light: they pin the read noise at every ISO.
DARK_FRACTION = 0.25


def sweep_scene(shape: tuple[int, int], capacity_e: float, level: float = RAMP_PEAK_LEVEL,
                dark_fraction: float = DARK_FRACTION) -> np.ndarray:
    """A test chart for a sweep, in e-: the left ``dark_fraction`` of the columns unlit (a black patch),
    then the ramp of :func:`ptc.simulate.scene.ramp` (evenly spaced in √signal) up to ``level`` · capacity."""
    width = shape[1]
    position = (np.arange(width, dtype=np.float64) + 0.5) / width
    lit = np.clip((position - dark_fraction) / (1.0 - dark_fraction), 0.0, None)
    return np.broadcast_to(level * capacity_e * lit ** 2, shape)


def simulate_iso(camera: SweepCamera, iso: float, n_frames: int = 8, seed: int = 0
                 ) -> tuple[Sequence[Frame], IsoTruth]:
    """One ISO's burst of :func:`sweep_scene` (lazily generated, as :func:`ptc.simulate.simulate_burst`)
    and its truth.

    The exposure is set for the ISO: at a digital ISO the light is 1/m of what the analog chain clips
    at, so the file's range is filled as at the analog ISOs. Each ISO draws its frames (and its fixed
    pattern) from ``seed`` offset by 1000 × the ISO's index in the sweep, so no two ISOs share noise.
    """
    profile = camera.profile(iso)
    multiplier = camera.digital_multiplier(iso)
    noise_seed = seed + 1000 * (camera.isos.index(iso) if iso in camera.isos else 0)
    pattern = sensor_pattern(profile, noise_seed)
    scene_params = {"level": RAMP_PEAK_LEVEL / multiplier, "dark_fraction": DARK_FRACTION}
    light_e = sweep_scene((profile.height, profile.width), pr.saturation_capacity_e(profile),
                          **scene_params) * (1.0 + pattern.prnu)
    factors = illumination_factors(noise_seed, n_frames, 0.0)
    analog = Burst(profile, "sweep", noise_seed, light_e, dark_electrons(profile, pattern), factors)
    analog_truth = burst_truth(profile, "sweep", scene_params, noise_seed, 0.0, factors, pattern)
    frames: Sequence[Frame] = analog if multiplier == 1.0 else DigitalBurst(analog, multiplier)
    seg = camera.segment(iso)
    truth = IsoTruth(iso=float(iso), gain_e_per_dn=profile.gain_e_per_dn / multiplier,
                     read_noise_e=profile.read_noise_e,
                     read_noise_dn=profile.read_noise_e * multiplier / profile.gain_e_per_dn,
                     pre_gain_noise_e=seg.pre_gain_noise_e, post_gain_noise_dn=seg.post_gain_noise_dn,
                     digital_multiplier=multiplier, analog_iso=camera.analog_iso(iso),
                     segment=camera.segments.index(seg), analog=analog_truth)
    return frames, truth


@dataclass(frozen=True)
class SweepTruth:
    """What a sweep analysis should find (docs/sweep.md for the definitions).

    conversion_gain_switch_isos : the lowest swept ISO of each segment above the first.
    digital_isos : {ISO: multiplier}.  unity_gain_iso : where the analog K is 1 e-/DN.
    iso_invariant_from : the lowest swept analog ISO of the top segment from which the post-gain noise
        adds less than ``invariance_fraction`` to the input-referred read noise (None if none).
    segments : the conversion-gain modes.  isos : the per-ISO truths.
    """

    conversion_gain_switch_isos: list[float]
    digital_isos: dict[float, float]
    unity_gain_iso: float
    iso_invariant_from: float | None
    segments: list[dict]
    isos: list[IsoTruth] = field(default_factory=list)

    def to_dict(self) -> dict:
        """JSON-ready data (ISO keys as strings)."""
        data = asdict(self)
        data["digital_isos"] = {f"{k:g}": v for k, v in self.digital_isos.items()}
        return data


def sweep_truth(camera: SweepCamera, isos: list[IsoTruth], invariance_fraction: float = 0.1) -> SweepTruth:
    """The sweep-level truth of ``camera`` swept over the ISOs of ``isos``."""
    swept = sorted(t.iso for t in isos)
    analog = [i for i in swept if camera.digital_multiplier(i) == 1.0]
    switches = [min(i for i in analog if camera.segment(i) is seg) for seg in camera.segments[1:]
                if any(camera.segment(i) is seg for i in analog)]
    top = [i for i in analog if camera.segment(i) is camera.segment(analog[-1])]
    invariant = [i for i in top if camera.profile(i).read_noise_e < (1 + invariance_fraction)
                 * camera.segment(i).pre_gain_noise_e]
    return SweepTruth(
        conversion_gain_switch_isos=switches,
        digital_isos={i: camera.digital_multiplier(i) for i in swept if camera.digital_multiplier(i) != 1.0},
        unity_gain_iso=camera.base_gain_e_per_dn * camera.base_iso,
        iso_invariant_from=invariant[0] if invariant and invariant[-1] == top[-1] else None,
        segments=[asdict(s) for s in camera.segments],
        isos=sorted(isos, key=lambda t: t.iso),
    )

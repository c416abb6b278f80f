"""The registry of reported quantities: each is described once (key, label, unit, meaning).

The JSON keys, the printed tables and the plot labels all come from here, so a unit is written once.
Keys are part of the ``ptc.fit/1`` contract: add new ones, never rename or drop them.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Quantity:
    """One reported figure: its JSON key, a short label, its unit and what it means."""

    key: str
    label: str
    unit: str
    description: str
    digits: int = 4  # significant digits shown in tables


QUANTITIES: dict[str, Quantity] = {q.key: q for q in (
    Quantity("gain_e_per_dn", "Gain", "e-/DN",
             "Conversion gain K = 1/a, electrons per digital number (slope a of var = a·signal + b)."),
    Quantity("read_noise_dn", "Read noise", "DN",
             "Temporal noise at zero signal with quantization removed: sqrt(b − 1/12)."),
    Quantity("read_noise_e", "Read noise", "e-",
             "Read noise in electrons: sqrt(b − 1/12)·K."),
    Quantity("noise_floor_e", "Noise floor", "e-",
             "Total temporal noise at zero signal, quantization included: sqrt(b)·K."),
    Quantity("full_well_e", "Full well", "e-",
             "Saturation capacity: (clip level − black)·K, the electrons at which the output clips."),
    Quantity("dynamic_range_stops", "Dynamic range", "stops",
             "log2(full well / noise floor)."),
    Quantity("dynamic_range_db", "Dynamic range", "dB",
             "20·log10(full well / noise floor)."),
    Quantity("snr_18pct_db", "SNR at 18 % of full well", "dB",
             "20·log10(S / sqrt(S + noise floor²)) with S = 0.18·full well, in electrons."),
    Quantity("illumination_drift_percent", "Illumination drift", "%",
             "Frame-to-frame standard deviation of the illumination (global mean) relative to its mean; "
             "its contribution to the temporal variance is removed."),
)}

SUMMARY_KEYS = ("gain_e_per_dn", "read_noise_e", "read_noise_dn", "noise_floor_e", "full_well_e",
                "dynamic_range_stops", "dynamic_range_db", "snr_18pct_db")

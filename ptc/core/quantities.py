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
    Quantity("saturation_capacity_e", "Saturation capacity", "e-",
             "EMVA 1288 saturation: mean signal (dark subtracted) of the series level where the temporal "
             "variance peaks before it collapses, times K."),
    Quantity("linearity_error_percent", "Linearity error", "%",
             "Half the spread (max − min) of the relative deviations of the mean signal from a straight line "
             "in photons (or exposure) over 5–95 % of saturation."),
    Quantity("prnu_percent", "PRNU", "%",
             "Photo response non-uniformity: spatial sd of the averaged flat stack minus dark, temporal part "
             "removed, relative to the mean signal (EMVA 1288)."),
    Quantity("dsnu_e", "DSNU", "e-",
             "Dark signal non-uniformity: spatial sd of the averaged dark stack, temporal part removed, times K."),
    *(Quantity(f"{figure.lower()}_{part}_{unit_key}", f"{figure}, {part}s", unit,
               f"{part.capitalize()} part of the {figure} (EMVA 1288 Release 4): sd of {spread.format(source)}, "
               f"{removed} removed, {scale}.")
      for figure, unit_key, unit, source, scale in (
          ("DSNU", "e", "e-", "the averaged dark", "times K"),
          ("PRNU", "percent", "%", "the averaged flat less its dark", "relative to the mean signal"))
      for part, spread, removed in (
          ("row", "the row means (over the columns) of {}", "temporal and pixel parts"),
          ("column", "the column means (over the rows) of {}", "temporal and pixel parts"),
          ("pixel", "{} less its row and column means", "temporal part"))),
    Quantity("snr_max_db", "SNR max", "dB",
             "20·log10(sqrt(saturation capacity)): the shot-noise-limited SNR at saturation."),
    Quantity("quantum_efficiency", "Quantum efficiency", "e-/photon",
             "η = R·K: responsivity R (DN per photon, slope of mean signal vs photons) times K."),
    Quantity("dark_noise_e", "Dark noise", "e-",
             "Temporal dark noise from the dark frames, quantization removed: sqrt(σ²_y.dark − 1/12)·K, "
             "σ²_y.dark extrapolated to zero exposure."),
    Quantity("dark_noise_dn", "Dark noise", "DN",
             "Temporal dark noise from the dark frames, quantization included (EMVA σ_y.dark), at zero exposure."),
    Quantity("absolute_sensitivity_threshold_photons", "Absolute sensitivity threshold", "photons",
             "Photons per pixel giving SNR 1: (σ_y.dark·K + 1/2)/η (EMVA 1288)."),
    Quantity("dark_current_e_per_s", "Dark current", "e-/s",
             "Slope of the mean dark signal vs exposure time, times K; depends on the assumed exposure unit."),
    Quantity("dark_current_dn_per_s", "Dark current", "DN/s",
             "Slope of the mean dark signal (good pixels) vs exposure time, in DN: known without a gain."),
    Quantity("dark_current_doubling_c", "Dark current doubling", "°C",
             "Temperature rise that doubles the dark current: ln 2 / slope of ln(dark current) vs temperature."),
    Quantity("dark_temperature_c", "Dark frames' temperature", "°C",
             "Mean sensor temperature of the dark frames the dark current was measured from."),
    Quantity("dark_read_noise_dn", "Read noise (darks)", "DN",
             "Temporal noise per pixel, averaged, of the bias frames (else the darks at zero exposure), "
             "quantization removed: sqrt(σ² − 1/12)."),
    Quantity("dark_read_noise_e", "Read noise (darks)", "e-",
             "Read noise of the bias/dark frames in electrons: sqrt(σ² − 1/12)·K."),
    Quantity("measured_black_level_dn", "Black level (measured)", "DN",
             "Mean raw level of the bias frames (else the shortest darks), defects excluded."),
    Quantity("hot_pixel_count", "Hot pixels", "pixels",
             "Pixels whose dark-current rate lies above the false-alarm threshold of their CFA colour."),
    Quantity("dead_pixel_count", "Dead pixels", "pixels",
             "Pixels of the flat field far below their colour's response (false-alarm threshold and a fraction)."),
    Quantity("row_noise_e", "Row noise (temporal)", "e-",
             "Temporal noise common to a row in each frame: sd of the per-frame row offsets (fixed row pattern "
             "and illumination drift removed, the pixels' own noise subtracted), times K; part of the read noise."),
    Quantity("column_noise_e", "Column noise (temporal)", "e-",
             "Temporal noise common to a column in each frame: sd of the per-frame column offsets, times K; "
             "part of the read noise."),
    Quantity("gain_e_per_native_dn", "Gain (native ADC units)", "e-/native DN",
             "Conversion gain per native ADC step when the file stores the data scaled (bit_depth_scaled): "
             "gain_e_per_dn × the scale factor."),
)}

SUMMARY_KEYS = ("gain_e_per_dn", "read_noise_e", "read_noise_dn", "noise_floor_e", "full_well_e",
                "dynamic_range_stops", "dynamic_range_db", "snr_18pct_db")

#: The row, column and pixel parts of the DSNU and of the PRNU (EMVA 1288 Release 4), in that order.
DSNU_SPLIT_KEYS = ("dsnu_row_e", "dsnu_column_e", "dsnu_pixel_e")
PRNU_SPLIT_KEYS = ("prnu_row_percent", "prnu_column_percent", "prnu_pixel_percent")

#: Figures of a flat/dark series (EMVA 1288 data sets), reported after ``SUMMARY_KEYS``.
SERIES_SUMMARY_KEYS = ("saturation_capacity_e", "linearity_error_percent", "prnu_percent", *PRNU_SPLIT_KEYS,
                       "dsnu_e", *DSNU_SPLIT_KEYS, "snr_max_db",
                       "quantum_efficiency", "dark_noise_e", "dark_noise_dn",
                       "absolute_sensitivity_threshold_photons", "dark_current_e_per_s")

#: Figures of dark/flat/bias sets given with a burst (:mod:`ptc.characterize.calsets`), reported after those.
CALSET_SUMMARY_KEYS = ("dark_current_dn_per_s", "dark_current_doubling_c", "dark_temperature_c", "dark_read_noise_e", "dark_read_noise_dn",
                       "measured_black_level_dn", "hot_pixel_count", "dead_pixel_count")

#: Figures of the camera-raw analysis (:mod:`ptc.estimate.camera`), reported after the main summary.
CAMERA_SUMMARY_KEYS = ("row_noise_e", "column_noise_e", "gain_e_per_native_dn")

#: Every summary figure in the order tables and reports show them (each only when present).
REPORT_KEYS = SUMMARY_KEYS + CAMERA_SUMMARY_KEYS + SERIES_SUMMARY_KEYS + CALSET_SUMMARY_KEYS

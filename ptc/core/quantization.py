"""What rounding to whole DN adds to a value's variance: the one definition of this fact in ptc.

A uniform rounding error of one DN has variance 1/12 DN². Integer frames carry it; float frames that hold
only whole numbers (integer DN stored as float, e.g. BITPIX −32 FITS) carry it too; continuous float data
carries none worth modelling (its rounding is ~2⁻²⁴ of the value). Every stage that subtracts or floors
at the quantization variance takes the data's own value from :func:`quantization_variance_dn2`, never the
constant, so the burst, dark, series and alignment paths agree.
"""

from __future__ import annotations

import math

import numpy as np

#: The variance (DN²) of rounding to whole DN.
QUANTIZATION_VARIANCE_DN2 = 1.0 / 12.0

#: Values sampled (evenly spaced) to decide whether float data holds only whole numbers.
QUANTIZATION_SAMPLE = 100_000


def quantization_variance_dn2(pixels: np.ndarray) -> float:
    """The variance (DN²) rounding adds to frames like ``pixels``: 1/12 for integer data, and for float
    data holding only whole numbers; 0 for continuous float data."""
    if pixels.dtype.kind in "ui":
        return QUANTIZATION_VARIANCE_DN2
    sample = pixels.reshape(-1)[::max(1, pixels.size // QUANTIZATION_SAMPLE)]
    sample = sample[np.isfinite(sample)]
    return QUANTIZATION_VARIANCE_DN2 if sample.size and np.array_equal(sample, np.round(sample)) else 0.0


def noise_without_quantization_dn(variance_dn2: float, quantization_dn2: float) -> float:
    """√(σ² − q): a temporal noise (DN) with rounding's variance ``quantization_dn2`` (DN²) removed,
    clamped at 0 when the variance is below it."""
    return math.sqrt(max(variance_dn2 - quantization_dn2, 0.0))

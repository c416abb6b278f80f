"""The registry of findings: what a raw file shows that the sensor itself does not (camera firmware).

A finding is a stable code with a one-line message and its evidence (plain numbers), reported under
``inputs.findings`` of ``ptc.fit/1`` and shown in the text table, the HTML report and the noise budget.
Each code is described once here (what it means, what it does to a photon-transfer measurement); the
JSON, the tables and docs/schema.md all follow this registry. Codes are part of the contract: add new
ones, never rename or drop them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class FindingCode:
    """One kind of finding: its code, a short label, what it means, and (``caveat``) what the tables must
    say about the figures when it is found (empty: nothing beyond the finding itself)."""

    code: str
    label: str
    description: str
    caveat: str = ""


FINDING_CODES: dict[str, FindingCode] = {f.code: f for f in (
    FindingCode("black_clipped", "Black clipped",
                "The raw is clipped at its lowest code at (or above) black: part of the dark distribution "
                "piles up there. Plain means and variances of the low bins are biased; read noise and the "
                "low-signal points come from a censored (clipped-normal) model."),
    FindingCode("black_clamped", "Black clamped",
                "The camera re-centres black frame by frame: pixel means fall below black (or dark means fall "
                "while the variance rises over exposure). The mean cannot be trusted as signal: no gain or "
                "dark current from dark means; use variances, optical black or bias frames.",
                "gain and the figures from it are withheld: the camera clamps black, the means are not signal"),
    FindingCode("bit_depth_scaled", "Bit depth scaled",
                "Every value is a multiple of a power of two (native ADC data stored scaled into a wider "
                "container): gain is reported in file DN and in native ADC units, and the quantization "
                "variance is factor²/12 file DN². Not a lossy finding."),
    FindingCode("frame_inconsistent", "Frame inconsistent",
                "A frame, or a band of rows of a frame, disagrees with the rest of the burst (e.g. rows "
                "without dark signal): it is named and left out of the statistics when the frames can be "
                "read again."),
    FindingCode("white_clipped_early", "White clipped early",
                "The data pile up at a code below the declared white level: the raw clips there (firmware "
                "clipping); the full well comes from that code."),
    FindingCode("missing_codes", "Missing codes",
                "Codes inside the used range never occur: a lossy tone curve (steps growing with level) or a "
                "pre-scaled channel. Where the steps are known their quantization variance Δ(level)²/12 "
                "is included in the model."),
    FindingCode("digital_gain", "Digital gain",
                "The data were multiplied after the ADC (a digital ISO): only every m-th code is used. Gain "
                "in file DN is the sensor's divided by m; read noise in e- is unaffected."),
    FindingCode("noise_filtered", "Noise filtered",
                "Temporal noise is correlated between neighbouring same-colour pixels (in-camera raw noise "
                "reduction, 'star eater' filters): the variance is reduced, so gain and read noise are not "
                "sensor figures for this raw.",
                "gain and read noise are NOT sensor figures: the raw is noise-filtered in camera"),
    FindingCode("row_noise", "Row noise",
                "Temporal noise common to a row in each frame (per-frame row offsets), reported as "
                "row_noise_e; it is part of the total read noise."),
    FindingCode("column_noise", "Column noise",
                "Temporal noise common to a column in each frame (per-frame column offsets), reported as "
                "column_noise_e; it is part of the total read noise."),
    FindingCode("stream_inconsistent", "Stream inconsistent",
                "A frame's lossless-JPEG (LJ92) tile data are not an intact stream (a damaged file: a code "
                "outside its Huffman table, samples missing or left over, a marker out of place): the fast "
                "decoder would have decoded it to wrong pixels without a warning, so LibRaw (the reference) "
                "decoded it. LibRaw accepts some damaged streams too: that frame's pixels may be wrong; "
                "leave the file out (or replace it) to be sure."),
)}


@dataclass
class Finding:
    """One finding: a registered ``code``, a one-line ``message`` and its ``evidence`` (JSON-ready data)."""

    code: str
    message: str
    evidence: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        if self.code not in FINDING_CODES:
            raise ValueError(f"unregistered finding code {self.code!r}")

    def to_dict(self) -> dict[str, Any]:
        return {"code": self.code, "message": self.message, "evidence": dict(self.evidence)}


def finding_codes(findings: list[dict[str, Any]] | list[Finding]) -> list[str]:
    """The codes of a list of findings (dicts from JSON or :class:`Finding` objects), in order."""
    return [f.code if isinstance(f, Finding) else f["code"] for f in findings]


def finding_caveats(findings: list[dict[str, Any]]) -> list[str]:
    """The caveats of the findings' codes, once each, in registry order."""
    codes = set(finding_codes(findings))
    return [f.caveat for f in FINDING_CODES.values() if f.code in codes and f.caveat]


def finding_lines(findings: list[dict[str, Any]]) -> list[str]:
    """One readable line per finding (JSON form): ``label (code): message``."""
    return [f"{FINDING_CODES[f['code']].label} ({f['code']}): {f['message']}" for f in findings]

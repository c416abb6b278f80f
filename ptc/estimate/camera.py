"""Camera firmware effects on a burst: the findings, and what they change in the photon-transfer points.

One entry point per stage of the burst flow (:mod:`ptc.characterize.burst`):

* :func:`analyse_camera` — before binning: code usage (:mod:`ptc.estimate.codes`), filtered noise
  (:mod:`ptc.estimate.correlation`), clamped black (:mod:`ptc.estimate.clamp`), disagreeing row bands
  (:mod:`ptc.estimate.rowcol`), and the block variances the line noise needs (:func:`line_blocks`; for a static
  burst the binning pass measures them: :func:`ptc.estimate.bins.points_and_line_blocks`);
* :func:`adjust_points` — the points' quantization variance (ADC step²/12) and the variance a lossy
  curve's level-dependent steps add (Δ(level)²/12), so the fit measures the sensor;
* :func:`line_figures` — after the fit (it needs the gain): temporal row and column noise in e-.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np

from ptc.accumulate.burst import BurstStatistics
from ptc.core.findings import Finding
from ptc.core.results import Estimate, estimate
from ptc.estimate.bins import ChannelPoints, drift_variance, illumination_factors
from ptc.estimate.clamp import ClampParameters, below_black_share, clamp_finding
from ptc.estimate.codes import CodeParameters, CodeVerdict, code_usage, code_verdict, quantization_excess_dn2
from ptc.estimate.correlation import CorrelationParameters, filtered_finding, neighbour_correlation
from ptc.estimate.rowcol import (
    RowColumnParameters,
    block_variances,
    inconsistent_bands,
    line_finding,
    line_noise,
    noise_e,
)


@dataclass(frozen=True)
class CameraParameters:
    """Thresholds of the camera-raw findings (each recorded in the result's ``parameters``)."""

    codes: CodeParameters = field(default_factory=CodeParameters)
    correlation: CorrelationParameters = field(default_factory=CorrelationParameters)
    rowcol: RowColumnParameters = field(default_factory=RowColumnParameters)
    clamp: ClampParameters = field(default_factory=ClampParameters)


@dataclass
class CameraAnalysis:
    """What :func:`analyse_camera` found: the findings, the code verdict (None without histograms, e.g.
    float data), the disagreeing row bands, and whether noise is filtered / black clamped; ``line_blocks`` the
    block variances :func:`line_figures` takes (:func:`line_blocks`: measured beside the binning, before the fit)."""

    findings: list[Finding]
    verdict: CodeVerdict | None
    bands: list[dict]
    line_blocks: np.ndarray | None = None

    def has(self, code: str) -> bool:
        return any(f.code == code for f in self.findings)


def positions(info) -> list[tuple[int, int]]:
    """CFA tile positions in probe order (r·columns + c)."""
    rows, cols = info.period
    return [(r, c) for r in range(rows) for c in range(cols)]


def analyse_camera(burst: BurstStatistics, params: CameraParameters, threads: int = 2,
                   measure_blocks: bool = True) -> CameraAnalysis:
    """The findings that need no fit (see the module). The clamped-black share (a pass over the frame's sums), the
    row bands and (with ``measure_blocks``; else ``line_blocks`` is None, for the binning to measure:
    :func:`ptc.estimate.bins.points_and_line_blocks`) the line noise's block variances (:func:`line_blocks`) run in
    ``threads`` threads beside the code usage."""
    info, probe = burst.info, burst.probe
    findings: list[Finding] = []
    verdict = None
    if probe is None:
        return CameraAnalysis(findings, verdict, [])
    with ThreadPoolExecutor(max_workers=threads) as pool:
        share = pool.submit(below_black_share, burst.moments, [list(r) for r in info.black_level_dn], info.period,
                            params.clamp.z)
        bands = pool.submit(inconsistent_bands, probe, burst.paths, params.rowcol)
        blocks = pool.submit(line_blocks, burst) if measure_blocks else None
        where = positions(info)
        if len(probe.histograms) == len(where):
            usages = [code_usage(position_name(info, r, c), h, params.codes, info.black_level_dn[r][c])
                      for (r, c), h in zip(where, probe.histograms)]
            verdict = code_verdict(usages, [info.black_level_dn[r][c] for r, c in where], info.white_level_dn,
                                   info.bits_per_sample, params.codes)
            findings += verdict.findings
        filtered = filtered_finding(neighbour_correlation(probe), params.correlation)
        if filtered:
            findings.append(filtered)
        clamped = clamp_finding(share.result(), params.clamp)
        if clamped:
            findings.append(clamped)
        return CameraAnalysis(findings, verdict, bands.result(), None if blocks is None else blocks.result())


def position_name(info, r: int, c: int) -> str:
    """A CFA position's name: its channel, with the position when the channel has several (Gr/Gb are one each)."""
    return info.channel_names[info.cfa_channels[r][c]]


def adjust_points(points: list[ChannelPoints], analysis: CameraAnalysis, info) -> list[ChannelPoints]:
    """The points with each channel's quantization variance (its positions' largest ADC step²/12) and,
    for a lossy curve, the excess Δ(level)²/12 over it removed from the bins' variances."""
    verdict = analysis.verdict
    if verdict is None:
        return points
    where = positions(info)
    out = []
    for p in points:
        channel = info.channel_names.index(p.name)
        mine = [i for i, (r, c) in enumerate(where) if info.cfa_channels[r][c] == channel]
        q = max(verdict.quantization_variance_dn2[i] for i in mine)
        tables = [verdict.lossy[i] for i in mine if i in verdict.lossy]
        variance = p.variance_dn2
        if tables:
            variance = variance - np.mean([quantization_excess_dn2(p.signal_dn, p.black_dn, t, q) for t in tables],
                                          axis=0)
        out.append(replace(p, variance_dn2=variance, quantization_variance_dn2=q))
    return out


@dataclass
class LineFigures:
    """Row and column noise (e-): summary estimates, per channel estimates, and their findings."""

    summary: dict[str, Estimate]
    channels: dict[str, dict[str, Estimate]]
    findings: list[Finding]


def line_blocks(burst: BurstStatistics) -> np.ndarray | None:
    """Each CFA position's mean temporal variance (DN²) in the blocks of the probe's line segments
    (:func:`~ptc.estimate.rowcol.block_variances`), which :func:`line_figures` compares the line scatter with; None
    when there are no line figures to measure (no probe, fewer than 3 frames, segments of fewer than 2 pixels)."""
    blocks = line_block_count(burst)
    return block_variances(burst.moments, burst.info.period, blocks) if blocks else None


def line_block_count(burst: BurstStatistics) -> int:
    """How many blocks down and across :func:`line_blocks` measures: the probe's line segments; 0 for none."""
    probe = burst.probe
    if probe is None or probe.n_frames < 3 or min(probe.segment_pixels) < 2:
        return 0
    return int(probe.row_scatter.shape[2])


def line_figures(burst: BurstStatistics, channel_gains: dict[str, float], gain_e_per_dn: float,
                 read_noise_e: float, params: RowColumnParameters, blocks: np.ndarray | None) -> LineFigures | None:
    """Temporal row and column noise per channel and over all, from the burst's probe and its ``blocks``
    (:func:`line_blocks`; None without enough frames or probes: then None, as for a gain that is not finite)."""
    probe, info = burst.probe, burst.info
    if blocks is None or probe is None or not math.isfinite(gain_e_per_dn):
        return None
    where = positions(info)
    drift = drift_variance(illumination_factors(burst.frame_signal_dn))
    drift_per_position = np.array([drift[info.cfa_channels[r][c]] for r, c in where])
    lines = {"row_noise_e": (line_noise(probe.row_scatter, probe.n_frames, probe.segment_pixels[0], blocks,
                                        probe.row_mean, drift_per_position, probe.limits), info.period[0]),
             "column_noise_e": (line_noise(probe.column_scatter, probe.n_frames, probe.segment_pixels[1],
                                           blocks.transpose(0, 2, 1), probe.column_mean, drift_per_position,
                                           probe.limits),
                                info.period[1])}
    summary, channels, findings = {}, {name: {} for name in channel_gains}, []
    for key, (noise, sharing) in lines.items():
        if not np.isfinite(noise.variance_dn2).all():
            continue  # no cell clear of clipping: not measured
        variance = float(np.mean(noise.variance_dn2))
        stderr = float(math.sqrt(np.mean(noise.stderr_dn2 ** 2) / sharing))
        summary[key] = estimate(key, *noise_e(variance, stderr, gain_e_per_dn))
        for name, gain in channel_gains.items():
            mine = [i for i, (r, c) in enumerate(where) if info.channel_names[info.cfa_channels[r][c]] == name]
            v = float(np.mean(noise.variance_dn2[mine]))
            se = float(math.sqrt(np.mean(noise.stderr_dn2[mine] ** 2) / len(mine)))
            channels[name][key] = estimate(key, *noise_e(v, se, gain))
        found = line_finding(key[:-2], key.split("_")[0], variance, stderr, gain_e_per_dn, read_noise_e, params)
        if found:
            findings.append(found)
    return LineFigures(summary, channels, findings)

"""From per-pixel statistics to figures: bins and outliers, the noise-model fit, precision targets, pixel maps, non-uniformity, defects."""

"""Accumulate per-pixel statistics: grouping frames by settings, exact streaming moments, burst accumulation with drift correction."""

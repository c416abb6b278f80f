"""Report: turn results into text tables (and, later, plots, HTML and exports)."""

"""Handheld bursts: the shift measurement, whole-CFA-period shifts, misalignment and motion masks."""

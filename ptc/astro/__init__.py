"""Master frames for astro calibration: combining darks, calibrating lights, the master library."""

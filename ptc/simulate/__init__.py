"""Sensor simulator: raw bursts in capture order with exact, known truth (see capture.py).

Typical use::

    from ptc.simulate import load_profile, simulate_burst
    frames, truth = simulate_burst(load_profile("fullframe-base"), scene="ramp", n_frames=16)
    for frame in frames:      # generated lazily, one at a time
        ...
"""

from ptc.simulate.capture import Burst, SensorPattern, Truth, sensor_pattern, simulate_burst
from ptc.simulate.dng import dng_bytes, write_dng
from ptc.simulate.profiles import Profile, load_profile, profile_names
from ptc.simulate.scene import SCENES

__all__ = ["Burst", "Profile", "SCENES", "SensorPattern", "Truth", "dng_bytes", "load_profile",
           "profile_names", "sensor_pattern", "simulate_burst", "write_dng"]

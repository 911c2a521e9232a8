"""What the flight software, the emulated hardware and the ground tools share.

The airframe model and its files, the vehicle state and its frames, geodesy, the
simulator-link messages and transport, the mission wire format, the time-series contract,
the loop statistics and the numba switch. It imports none of `sitl`, `autopilot` or
`gcs_tools` (tests/test_layering.py), so the plant depends on it and not on the flight
software.
"""

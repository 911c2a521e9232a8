"""The autopilot's ground-station face: MAVLink 2 (common dialect) over UDP, as PX4 SITL offers it.

Socket-free protocol state machines (mission, command, parameter, telemetry scheduling)
driven by `link.GcsLink`, and `commander.Commander`, the vehicle-level logic (arming,
flight modes, mission executor, offboard, failsafes, land detection) that the fixed-rate
loop asks for the reference every control tick. docs/GCS_LINK.md is the contract.
"""

"""The autopilot's ground-station face: MAVLink 2 (common dialect) over UDP, as PX4 SITL offers it.

Socket-free protocol state machines (mission transfer, command, parameter, telemetry
scheduling) driven by `link.GcsLink`; they act on `autopilot.vehicle` (the commander, the
mission store). docs/GCS_LINK.md is the contract.
"""

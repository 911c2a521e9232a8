"""Vehicle logic: commander (arming, modes), mission store and executor, failsafes, offboard.

Socket-free; asks `autopilot.control` for nothing but its types and limits."""

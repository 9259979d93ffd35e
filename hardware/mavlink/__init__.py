"""MAVLink side of the vehicle: the link (MAVLink 2, signing), the NED/FRD <-> ENU/FLU boundary, the
onboard runner that flies the controller through a PX4 or ArduPilot autopilot, its failsafes and
mission state machine, and a PX4-style simulated autopilot that speaks the same MAVLink on UDP."""

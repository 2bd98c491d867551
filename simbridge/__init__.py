"""simbridge: SITL simulator of the disturbed AUV (MAVLink vehicle, episodes, sweeps)."""

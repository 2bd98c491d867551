"""simbridge: software-in-the-loop simulator of the disturbed AUV (MAVLink vehicle, episodes, sweeps)."""

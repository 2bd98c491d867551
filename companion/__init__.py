"""companion: onboard MAVLink companion running the paper's identification + PIQP MPC Pilot."""

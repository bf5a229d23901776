"""Control laws: PD, the tracking simulation and the feedforward torque of PLIANT."""

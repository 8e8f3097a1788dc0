"""The closed loop of a virtual HIL run: the co-simulation of the virtual string and the
emulated stand through measurements and setpoints, its phases, fidelity against the
all-software reference, stability, sensitivity, and recording a run."""

"""The HIL controller: its design on the stand model (observers O1, O3 and the MPC O2),
the C project generated from the same CasADi functions, the compiled library and its
ctypes wrapper, the FMU."""

"""The test stand as models (M2, M3): the specimen split at the cut, the actuator drives,
the controller's nominal stand, the channel tables, the rock the bit meets and the one the
controller believes, and the emulator that plays the hardware in a virtual HIL run."""

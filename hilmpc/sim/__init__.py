"""Time simulation of the drill string (M0 or M1) with exact sticking at the bit."""

"""Torque and drag in a surveyed well: the soft string (Johancsik), the stiff string on
the wall, and the study that tabulates both along the hole."""

"""Drill-string physics: sections, finite elements (M0), bit-rock interaction."""

"""Modes, stick-slip metrics, reduction error reports and plots."""

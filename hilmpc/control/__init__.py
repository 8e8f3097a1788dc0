"""Estimators and controllers that do not depend on the drill string (reusable cores)."""

"""Well paths: surveys and the minimum-curvature method (issue [G])."""

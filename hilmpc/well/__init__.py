"""Well paths: the hole's axis from survey stations by minimum curvature, and its geometry
(the wall's position and curvature along the string)."""

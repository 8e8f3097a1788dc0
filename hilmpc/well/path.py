"""The well path of a survey by the minimum-curvature method.

Between two stations (measured depths s1 < s2, unit tangents t1, t2 from inclination I
and azimuth A, t = (sin I cos A, sin I sin A, cos I) in north, east, down) the path is
the circular arc that turns t1 into t2 in their plane: the dogleg angle
beta = arccos(t1 . t2), the curvature kappa = beta / (s2 - s1). At the arc angle
phi = kappa (s - s1) the tangent is the spherical interpolation

    t(phi) = (sin(beta - phi) t1 + sin(phi) t2) / sin(beta)

and the position, its integral from s1,

    p(phi) = p1 + ((cos(beta - phi) - cos(beta)) t1 + (1 - cos(phi)) t2) / (kappa sin(beta)),

which at the next station is the familiar p2 = p1 + (s2 - s1) / 2 RF (t1 + t2) with the
ratio factor RF = 2 / beta tan(beta / 2). A straight segment (beta below 1e-9) is the
limit p = p1 + (s - s1) t1. Dogleg severity is reported in degrees per 30 m, the unit
drilling engineers read.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STRAIGHT = 1e-9  # [rad] a dogleg below this is a straight segment
DLS_LENGTH = 30.0  # [m] dogleg severity is given per this course length


def tangent(inclination: np.ndarray, azimuth: np.ndarray) -> np.ndarray:
    """Unit tangents (north, east, down) of inclinations and azimuths [rad], one row each."""
    inc, azi = np.asarray(inclination, float), np.asarray(azimuth, float)
    return np.stack([np.sin(inc) * np.cos(azi), np.sin(inc) * np.sin(azi), np.cos(inc)],
                    axis=-1)


@dataclass(frozen=True)
class WellPath:
    """The minimum-curvature path through survey stations (module docstring): measured
    depth ``md`` [m], ``inclination`` and ``azimuth`` [rad]; the path starts at the origin
    (north, east, true vertical depth 0 at the first station)."""

    md: np.ndarray
    inclination: np.ndarray
    azimuth: np.ndarray

    def __post_init__(self) -> None:
        t = tangent(self.inclination, self.azimuth)
        cos_beta = np.clip(np.sum(t[:-1] * t[1:], axis=1), -1.0, 1.0)
        beta = np.arccos(cos_beta)
        length = np.diff(self.md)
        rf = np.where(beta > STRAIGHT, 2.0 / np.maximum(beta, STRAIGHT) * np.tan(beta / 2), 1.0)
        steps = 0.5 * (length * rf)[:, None] * (t[:-1] + t[1:])
        positions = np.vstack([np.zeros(3), np.cumsum(steps, axis=0)])
        object.__setattr__(self, "_t", t)
        object.__setattr__(self, "_beta", beta)
        object.__setattr__(self, "_positions", positions)

    @property
    def stations(self) -> np.ndarray:
        """(north, east, TVD) [m] at each station, one row each."""
        return self._positions.copy()

    @property
    def dogleg(self) -> np.ndarray:
        """Dogleg angle of each segment [rad]."""
        return self._beta.copy()

    @property
    def curvature(self) -> np.ndarray:
        """Curvature of each segment [1/m] (constant along it)."""
        return self._beta / np.diff(self.md)

    @property
    def dogleg_severity(self) -> np.ndarray:
        """Dogleg severity of each segment [deg per 30 m]."""
        return np.degrees(self.curvature) * DLS_LENGTH

    def _segment(self, md: np.ndarray) -> np.ndarray:
        md = np.asarray(md, float)
        if np.any(md < self.md[0] - 1e-9) or np.any(md > self.md[-1] + 1e-9):
            raise ValueError(f"measured depth outside the survey [{self.md[0]:g}, "
                             f"{self.md[-1]:g}] m")
        return np.clip(np.searchsorted(self.md, md, side="right") - 1, 0, len(self.md) - 2)

    def _arc(self, md):
        """Per measured depth: the segment i, its tangents t1, t2, whether it is straight,
        its dogleg b (1 where straight, unused), curvature kappa and arc angle phi."""
        md = np.atleast_1d(np.asarray(md, float))
        i = self._segment(md)
        straight = self._beta[i] <= STRAIGHT
        b = np.where(straight, 1.0, self._beta[i])
        kappa = b / np.diff(self.md)[i]
        return i, self._t[i], self._t[i + 1], straight, b, kappa, kappa * (md - self.md[i])

    def at(self, md) -> tuple[np.ndarray, np.ndarray]:
        """(position (north, east, TVD) [m], unit tangent) at measured depths ``md`` [m],
        one row each, on the arcs between the stations."""
        i, t1, t2, straight, b, kappa, phi = self._arc(md)
        sb = np.sin(b)
        tan_arc = (np.sin(b - phi)[:, None] * t1 + np.sin(phi)[:, None] * t2) / sb[:, None]
        pos_arc = ((np.cos(b - phi) - np.cos(b))[:, None] * t1
                   + (1.0 - np.cos(phi))[:, None] * t2) / (kappa * sb)[:, None]
        tan = np.where(straight[:, None], t1, tan_arc)
        s = (phi / kappa)[:, None]  # the distance from the segment's start
        pos = self._positions[i] + np.where(straight[:, None], s * t1, pos_arc)
        return pos, tan / np.linalg.norm(tan, axis=1)[:, None]

    def curvature_vector_at(self, md) -> np.ndarray:
        """dt/ds [1/m] at measured depths ``md`` (one row each): kappa times the unit
        normal towards the centre of the arc, dt/dphi kappa with
        dt/dphi = (-cos(beta - phi) t1 + cos(phi) t2) / sin(beta); zero where straight."""
        _, t1, t2, straight, b, kappa, phi = self._arc(md)
        dt = (-np.cos(b - phi)[:, None] * t1 + np.cos(phi)[:, None] * t2) \
            * (kappa / np.sin(b))[:, None]
        return np.where(straight[:, None], 0.0, dt)

    def inclination_azimuth_at(self, md) -> tuple[np.ndarray, np.ndarray]:
        """Inclination and azimuth [rad] (azimuth in [0, 2 pi)) at measured depths [m]."""
        _, t = self.at(md)
        inc = np.arccos(np.clip(t[:, 2], -1.0, 1.0))
        azi = np.mod(np.arctan2(t[:, 1], t[:, 0]), 2 * np.pi)
        return inc, azi

    def vertical_section(self, md=None, azimuth: float | None = None) -> np.ndarray:
        """Horizontal displacement [m] projected on the section azimuth (default: that of
        the last station's position, the well's closure direction)."""
        pos = self._positions if md is None else self.at(md)[0]
        if azimuth is None:
            n, e = self._positions[-1, :2]
            azimuth = float(np.arctan2(e, n)) if np.hypot(n, e) > 1e-9 else 0.0
        return pos[:, 0] * np.cos(azimuth) + pos[:, 1] * np.sin(azimuth)

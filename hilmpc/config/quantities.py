"""Pydantic field types for unit-bearing values (see :mod:`hilmpc.units`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from pydantic import BeforeValidator, Field

from hilmpc.units import SI_UNIT, parse_quantity


@dataclass(frozen=True)
class Unit:
    """The physical dimension of a quantity field, kept in its metadata: the files'
    reference (:mod:`hilmpc.config.reference`) gives each key its SI unit from it."""

    dimension: str

    @property
    def symbol(self) -> str:
        """The SI unit's symbol (``"N*m"``)."""
        return SI_UNIT[self.dimension]


def quantity(dimension: str, **constraints: float):
    """A float field read with :func:`hilmpc.units.parse_quantity` then range-checked."""
    return Annotated[
        float,
        BeforeValidator(lambda v, _d=dimension: parse_quantity(v, _d)),
        Field(**constraints),
        Unit(dimension),
    ]


PositiveLength = quantity("length", gt=0)
NonNegLength = quantity("length", ge=0)
Pressure = quantity("pressure", gt=0)
Density = quantity("density", gt=0)
NonNegMass = quantity("mass", ge=0)
NonNegInertia = quantity("inertia", ge=0)
NonNegStiffness = quantity("stiffness", ge=0)
NonNegTorsionalStiffness = quantity("torsional_stiffness", ge=0)
NonNegDamping = quantity("damping", ge=0)
NonNegTorsionalDamping = quantity("torsional_damping", ge=0)
PositiveFrequency = quantity("frequency", gt=0)
PositiveTime = quantity("time", gt=0)
NonNegTime = quantity("time", ge=0)
AngularVelocity = quantity("angular_velocity")
PositiveAngularVelocity = quantity("angular_velocity", gt=0)
PositiveForce = quantity("force", gt=0)
NonNegForce = quantity("force", ge=0)
NonNegVelocity = quantity("velocity", ge=0)
Torque = quantity("torque")
Dimensionless = quantity("dimensionless")
PositiveDimensionless = quantity("dimensionless", gt=0)
NonNegDimensionless = quantity("dimensionless", ge=0)

"""Cross-section properties of tubular sections.

Polar moment J_p = pi/32 (OD^4 - ID^4), area A = pi/4 (OD^2 - ID^2); wave speeds
c_t = sqrt(G/rho), c_a = sqrt(E/rho); torsional impedance zeta = rho J_p c_t.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hilmpc.config.schema import Material, ModelDescription, PipeSection


@dataclass(frozen=True)
class SectionProperties:
    """Per-length properties of one section, in SI units."""

    torsional_stiffness: float  # G J_p [N*m^2/rad]
    axial_stiffness: float  # E A [N]
    bending_stiffness: float  # E I = E J_p / 2 [N*m^2]
    rotary_inertia_per_length: float  # rho J_p + tool joints [kg*m]
    mass_per_length: float  # rho A + tool joints [kg/m]


def polar_moment(od: float, id_: float) -> float:
    """J_p = pi/32 (OD^4 - ID^4) [m^4]."""
    return math.pi / 32.0 * (od**4 - id_**4)


def area(od: float, id_: float) -> float:
    """A = pi/4 (OD^2 - ID^2) [m^2]."""
    return math.pi / 4.0 * (od**2 - id_**2)


def torsional_wave_speed(mat: Material) -> float:
    return math.sqrt(mat.shear_modulus / mat.density)


def axial_wave_speed(mat: Material) -> float:
    return math.sqrt(mat.youngs_modulus / mat.density)


def torsional_impedance(section: PipeSection, mat: Material) -> float:
    """zeta = rho J_p c_t [N*m*s/rad] of a non-reflecting pipe (docs/physics.md)."""
    jp = polar_moment(section.outer_diameter, section.inner_diameter)
    return mat.density * jp * torsional_wave_speed(mat)


def buoyancy_factor(model: ModelDescription) -> float:
    """b = 1 - rho_mud / rho_steel (of the first pipe section's material)."""
    rho = next((model.material_of(s).density for s in model.sections
                if isinstance(s, PipeSection)), 7850.0)
    return 1.0 - model.mud_density / rho


def buoyed_weight_per_length(section, model: ModelDescription) -> float:
    """b g m [N/m] of a pipe section (its tool joints smeared, :func:`pipe_properties`);
    0 for a massless spring section."""
    if not isinstance(section, PipeSection):
        return 0.0
    return buoyancy_factor(model) * model.gravity * pipe_properties(section, model).mass_per_length


def pipe_properties(section: PipeSection, model: ModelDescription) -> SectionProperties:
    """Section properties with tool-joint mass smeared over the joint spacing.

    A tool joint of mass m is a thick ring between ID and the joint OD; its rotary
    inertia m (r_o^2 + r_i^2) / 2 and mass are spread evenly over one joint length.
    """
    mat = model.material_of(section)
    od, id_ = section.outer_diameter, section.inner_diameter
    jp, a = polar_moment(od, id_), area(od, id_)
    tj_mass = section.tool_joint_mass / section.tool_joint_spacing
    r_o = 0.5 * max(section.tool_joint_outer_diameter, od)
    r_i = 0.5 * id_
    tj_inertia = tj_mass * (r_o**2 + r_i**2) / 2.0
    return SectionProperties(
        torsional_stiffness=mat.shear_modulus * jp,
        axial_stiffness=mat.youngs_modulus * a,
        bending_stiffness=mat.youngs_modulus * jp / 2.0,
        rotary_inertia_per_length=mat.density * jp + tj_inertia,
        mass_per_length=mat.density * a + tj_mass,
    )

"""Schemas of the description files (``models/*.toml``) and scenario files.

All values are converted to SI on load (see :mod:`hilmpc.units`). Unknown keys are
rejected so that a misspelt key never silently falls back to a default.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, StrictBool, field_validator, model_validator

from hilmpc.config import budget
from hilmpc.config.quantities import (
    AngularVelocity,
    Density,
    NonNegDamping,
    NonNegDimensionless,
    NonNegInertia,
    NonNegLength,
    NonNegMass,
    NonNegStiffness,
    NonNegTime,
    NonNegTorsionalDamping,
    NonNegTorsionalStiffness,
    NonNegVelocity,
    PositiveAngularVelocity,
    PositiveDimensionless,
    PositiveForce,
    PositiveFrequency,
    PositiveLength,
    PositiveTime,
    Pressure,
    Torque,
    quantity,
)


class Strict(BaseModel):
    # unknown keys are errors; no field takes inf or nan (a quantity is checked the same
    # way by hilmpc.units.parse_quantity)
    model_config = ConfigDict(extra="forbid", frozen=False, allow_inf_nan=False)


# --------------------------------------------------------------------------- model files


class Material(Strict):
    youngs_modulus: Pressure = Field(description="Young's modulus E")
    shear_modulus: Pressure = Field(description="shear modulus G")
    density: Density = Field(description="density rho")


STEEL = Material(youngs_modulus=210e9, shear_modulus=79.3e9, density=7850.0)


class PipeSection(Strict):
    """A uniform tubular section (drill pipe, heavy-weight pipe, collar, shaft)."""

    kind: Literal["drill_pipe", "heavy_weight_pipe", "collar", "shaft", "pipe"] = Field(
        description="what the section is (all are uniform tubes)",
    )
    name: str = Field(default="", description="a label for plots and messages")
    length: PositiveLength = Field(description="length along the string")
    outer_diameter: PositiveLength = Field(description="outer diameter")
    inner_diameter: NonNegLength = Field(default=0.0, description="inner diameter (0: solid)")
    material: str | Material = Field(
        default="steel",
        description="\"steel\", the name of a [materials] entry, or a Material table",
    )
    bha: StrictBool = Field(
        default=False,
        description=(
            "part of the bottom hole assembly (below the cut when no cut_position is given)"
        ),
    )
    tool_joint_mass: NonNegMass = Field(
        default=0.0,
        description="mass of one tool joint, lumped every tool_joint_spacing",
    )
    tool_joint_spacing: PositiveLength = Field(
        default=9.144,
        description="distance between tool joints (30 ft pipe)",
    )
    tool_joint_outer_diameter: NonNegLength = Field(
        default=0.0,
        description=(
            "the tool joints' outer diameter (0: the pipe's), where the pipe meets the wall"
        ),
    )

    @model_validator(mode="after")
    def _check_geometry(self) -> PipeSection:
        if self.inner_diameter >= self.outer_diameter:
            raise ValueError(
                f"inner_diameter ({self.inner_diameter:g} m) must be smaller than "
                f"outer_diameter ({self.outer_diameter:g} m)"
            )
        return self


class SpringSection(Strict):
    """A massless spring (and damper) in series with the string: lab demonstrators."""

    kind: Literal["spring"] = Field(description="a massless spring (and damper) in series")
    name: str = Field(default="", description="a label")
    length: PositiveLength = Field(description="the length it spans along the string (no mass)")
    torsional_stiffness: quantity("torsional_stiffness", gt=0) = Field(
        description="torsional stiffness",
    )
    axial_stiffness: quantity("stiffness", gt=0) = Field(
        default=1e12,
        description="axial stiffness (default: nearly rigid)",
    )
    torsional_damping: NonNegTorsionalDamping = Field(
        default=0.0,
        description="torsional damper in parallel",
    )
    axial_damping: NonNegDamping = Field(default=0.0, description="axial damper in parallel")
    lateral_stiffness: quantity("stiffness", ge=0) = Field(
        default=0.0,
        description="shear spring, both planes",
    )
    lateral_damping: NonNegDamping = Field(default=0.0, description="lateral damper in parallel")
    bending_stiffness: NonNegTorsionalStiffness = Field(
        default=0.0,
        description="between the slopes [N*m/rad]",
    )
    bending_damping: NonNegTorsionalDamping = Field(
        default=0.0,
        description="bending damper in parallel",
    )
    bha: StrictBool = Field(default=False, description="part of the bottom hole assembly")


Section = Annotated[PipeSection | SpringSection, Field(discriminator="kind")]


class Lumped(Strict):
    """Lumped inertia, mass, and springs / dampers to ground at a position from the rig."""

    name: str = Field(default="", description="a label")
    at: NonNegLength = Field(description="position from the rig")
    inertia: NonNegInertia = Field(default=0.0, description="polar mass moment of inertia")
    mass: NonNegMass = Field(default=0.0, description="mass")
    lateral_mass: NonNegMass | None = Field(
        default=None,
        description="lateral DOFs (None: the same as mass)",
    )
    tilt_inertia: NonNegInertia = Field(
        default=0.0,
        description="on the lateral slopes (tilt about y and z)",
    )
    torsional_stiffness_to_ground: NonNegTorsionalStiffness = Field(
        default=0.0,
        description="torsional spring to the ground",
    )
    axial_stiffness_to_ground: NonNegStiffness = Field(
        default=0.0,
        description="axial spring to the ground",
    )
    torsional_damping_to_ground: NonNegTorsionalDamping = Field(
        default=0.0,
        description="torsional damper to the ground",
    )
    axial_damping_to_ground: NonNegDamping = Field(
        default=0.0,
        description="axial damper to the ground",
    )

    @model_validator(mode="after")
    def _not_empty(self) -> Lumped:
        values = (self.inertia, self.mass, self.torsional_stiffness_to_ground,
                  self.axial_stiffness_to_ground, self.torsional_damping_to_ground,
                  self.axial_damping_to_ground)
        if not any(v > 0 for v in values):
            raise ValueError("a lumped element needs at least one non-zero value")
        return self


class Stabiliser(Strict):
    """A stabiliser on the BHA: its mass and inertia are added at its position."""

    at: NonNegLength = Field(description="position from the rig")
    blade_diameter: PositiveLength = Field(description="the blades' diameter (the wall contact)")
    mass: NonNegMass = Field(default=0.0, description="added mass")
    inertia: NonNegInertia = Field(default=0.0, description="added polar inertia")


class FallingFriction(Strict):
    """mu(w) = mu_c + (mu_s - mu_c) exp(-decay |w| / reference_speed) (docs/physics.md)."""

    static_friction: PositiveDimensionless = Field(
        description="mu_s, the friction coefficient at rest (the breakaway)",
    )
    kinetic_friction: PositiveDimensionless = Field(
        description="mu_c, the friction coefficient at high speed",
    )
    decay: PositiveDimensionless = Field(
        default=0.9,
        description="gamma, how fast mu falls from mu_s to mu_c with the speed",
    )
    reference_speed: PositiveAngularVelocity = Field(
        default=1.0,
        description="nu_f, the speed that scales the decay",
    )

    @model_validator(mode="after")
    def _falling(self) -> FallingFriction:
        if self.kinetic_friction > self.static_friction:
            raise ValueError(
                f"kinetic_friction ({self.kinetic_friction:g}) must not exceed "
                f"static_friction ({self.static_friction:g})"
            )
        return self


class Bit(Strict):
    """The bit and its rock contact (used when ``operation.wob_mode = "axial"``).

    ``cutting``: ``"none"``: the rock surface descends at the rate of penetration whatever
    the bit does. ``"rotation"``: the bit cuts only as it turns, at the nominal depth of
    cut per radian ROP / W, so the surface lies at s0 + (ROP / W)(theta_bit - theta_bit,0)
    relative to the ROP reference: while the bit sticks the hook keeps descending and the
    WOB builds up (axial-torsional coupling through the cutting process).
    """

    diameter: PositiveLength = Field(description="bit diameter (the gauge hole's)")
    mass: NonNegMass = Field(default=0.0, description="added mass at the bit")
    inertia: NonNegInertia = Field(default=0.0, description="added polar inertia at the bit")
    friction: FallingFriction = Field(description="the bit-rock law (falling friction)")
    rock_stiffness: quantity("stiffness", gt=0) = Field(
        default=5e8,
        description=(
            "stiffness of the rock under the bit (unilateral contact, wob_mode = \"axial\")"
        ),
    )
    rock_damping: NonNegDamping = Field(default=2e5, description="damping of the rock contact")
    cutting: Literal["none", "rotation"] = Field(
        default="none",
        description=(
            "\"rotation\": the depth of cut follows the bit's rotation (regenerative cutting); "
            "\"none\": friction only"
        ),
    )


class TopDrive(Strict):
    """Rig drive. ``constant_speed``: the rig turns at the operation's speed whatever the
    string does. ``constant_torque``: J_d w' = torque - damping w - T_string.
    ``pi_speed``: J_d w' = kp (W_ref - w) + ki * integral(W_ref - w) - damping w - T_string.
    ``damping`` [N*m*s/rad] is the drive's own viscous loss to ground (bearings, the slope
    of a motor's torque-speed curve), on the absolute speed; a constant-speed drive has no
    use for it (its speed is prescribed: a loss there changes only the torque it
    supplies)."""

    kind: Literal["constant_speed", "constant_torque", "pi_speed"] = Field(
        default="constant_speed",
        description="constant_speed, constant_torque or pi_speed (the class docstring)",
    )
    inertia: NonNegInertia = Field(default=0.0, description="the drive's inertia")
    kp: NonNegTorsionalDamping = Field(default=0.0, description="pi_speed: proportional gain")
    ki: NonNegTorsionalStiffness = Field(default=0.0, description="pi_speed: integral gain")
    torque: Torque = Field(default=0.0, description="constant_torque: the motor torque")
    damping: NonNegTorsionalDamping = Field(
        default=0.0,
        description="the drive's loss to the ground",
    )

    @model_validator(mode="after")
    def _needs(self) -> TopDrive:
        used = {"constant_speed": (), "constant_torque": ("inertia", "torque", "damping"),
                "pi_speed": ("inertia", "kp", "ki", "damping")}[self.kind]
        for key in ("inertia", "kp", "ki", "torque", "damping"):
            if key not in used and getattr(self, key) != 0:
                raise ValueError(f"{key} has no effect on a {self.kind} top drive (it uses "
                                 f"{', '.join(used) or 'no other key'}): remove it or set 0")
        if self.kind != "constant_speed" and self.inertia <= 0:
            raise ValueError(f"inertia must be > 0 for a {self.kind} top drive")
        if self.kind == "pi_speed" and self.kp <= 0:
            raise ValueError("kp must be > 0 for a pi_speed top drive")
        return self


class Damping(Strict):
    """Rayleigh damping C = a M + b K (ratio at two frequencies), viscous drag of the mud
    per length on the absolute speed, and modal damping: every mode of the structure
    damped by ``modal_ratio`` alone (:func:`hilmpc.physics.fe.modal_damping`; on the
    relative motion; dense and non-local, so a simulation's torque through the cut leaves
    it out and a HIL scenario refuses it).

    Which to choose: without damping of the
    BHA's own torsional modes the falling bit law makes them chatter (the reference
    string's collars free-free at c / 2 L = 45 and 91 Hz); an exact solution of the
    undamped wave equation does the same, so the chatter is the model's physics, not the
    integrator's. The stiffness-proportional part of Rayleigh damping, or a modal ratio,
    damps them; mass-proportional damping and mud drag, falling as 1 / f, do not."""

    rayleigh_ratio: NonNegDimensionless = Field(
        default=0.0,
        description="Rayleigh damping: the damping ratio at both rayleigh_frequencies (0: none)",
    )
    rayleigh_frequencies: tuple[PositiveFrequency, PositiveFrequency] = Field(
        default=(0.5, 50.0),
        description="the two frequencies at which the Rayleigh damping has rayleigh_ratio",
    )
    torsional_viscous: quantity("torsional_damping_per_length", ge=0) = Field(
        default=0.0,
        description="the mud's viscous drag on the rotation, per length",
    )
    axial_viscous: quantity("damping_per_length", ge=0) = Field(
        default=0.0,
        description="the mud's viscous drag on the axial motion, per length",
    )
    modal_ratio: float = Field(
        default=0.0,
        ge=0.0,
        lt=1.0,
        description="every mode damped by this ratio (simulations only)",
    )

    @model_validator(mode="after")
    def _order(self) -> Damping:
        f1, f2 = self.rayleigh_frequencies
        if f1 >= f2:
            raise ValueError("rayleigh_frequencies must be two increasing frequencies")
        return self


class Mesh(Strict):
    """Largest element length; ``consistent`` or ``lumped`` (diagonal) mass matrices."""

    element_length: PositiveLength = Field(
        default=5.0, ge=1e-3, description="largest finite-element length (at least 1 mm)")
    mass: Literal["consistent", "lumped"] = Field(
        default="consistent",
        description="consistent or lumped (diagonal) mass matrices",
    )


class Boundary(Strict):
    """Boundary conditions used by the modal analysis (``hilmpc modes``)."""

    top: Literal["clamped", "free"] = Field(
        default="clamped",
        description="the rig end in hilmpc modes",
    )
    bottom: Literal["clamped", "free"] = Field(
        default="free",
        description="the bit end in hilmpc modes",
    )


class Well(Strict):
    """A straight borehole and the lateral behaviour of the string in it.

    ``inclination``: hole axis from the vertical (gravity has the components g cos i
    along and g sin i across the hole, towards its low side, the -z direction).
    Wall contact at every node: a penalty spring ``wall_stiffness`` and damper
    ``wall_damping`` per metre of string (so the contact frequency does not depend on
    the mesh) once the node's lateral displacement exceeds its radial clearance
    (hole diameter minus the local outer diameter, or a stabiliser's blade diameter,
    halved), and Coulomb friction ``wall_friction`` at the contact point (sliding or
    sticking; :mod:`hilmpc.physics.contact`). Lateral supports:
    ``lateral_top``/``lateral_bottom`` (``fixed``: displacement and slope held,
    ``pinned``: displacement held, ``free``).

    ``survey``: a survey file (CSV or TOML, :mod:`hilmpc.config.survey`; relative to the
    file that names it) for a curved hole in place of the straight one: the string
    follows its minimum-curvature path from the rig (measured depth 0) down, with
    gravity, the hole's curvature and the wall in the frame of
    :mod:`hilmpc.well.geometry` (the dynamics about the stiff string's static state,
    :mod:`hilmpc.sim.loads`). Give either an ``inclination`` or a ``survey``.

    A cased hole above ``shoe`` (the casing shoe's measured depth [m]): the wall there
    is the casing's, of ``casing_inner_diameter`` (default the open hole's) with the
    friction ``wall_friction_cased`` (default ``wall_friction``); below it the open hole.
    """

    inclination: quantity("angle", ge=0.0, le=math.pi / 2) = Field(
        default=0.0,
        description="a straight hole's inclination from vertical (or give a survey)",
    )
    survey: str | None = Field(
        default=None,
        description=(
            "a survey file (CSV or TOML: md, inclination, azimuth), relative to the model file"
        ),
    )
    hole_diameter: PositiveLength | None = Field(
        default=None,
        description="default: the bit diameter",
    )
    wall_stiffness: quantity("stiffness_per_length", gt=0) = Field(
        default=4e6,
        description="the wall's contact stiffness per length of pipe",
    )
    wall_damping: quantity("damping_per_length", ge=0) = Field(
        default=2e3,
        description="the wall's contact damping per length",
    )
    wall_friction: NonNegDimensionless = Field(
        default=0.3,
        description="the wall's Coulomb friction coefficient (open hole)",
    )
    shoe: NonNegLength | None = Field(
        default=None,
        description="the casing shoe's measured depth (cased above)",
    )
    casing_inner_diameter: PositiveLength | None = Field(
        default=None,
        description="the casing's inner diameter (the wall above the shoe)",
    )
    wall_friction_cased: NonNegDimensionless | None = Field(
        default=None,
        description="the friction coefficient in the casing (default: wall_friction)",
    )
    lateral_top: Literal["fixed", "pinned", "free"] = Field(
        default="fixed",
        description="the string's lateral support at the rig",
    )
    lateral_bottom: Literal["fixed", "pinned", "free"] = Field(
        default="pinned",
        description="the lateral support at the bit",
    )

    @model_validator(mode="after")
    def _one_hole(self) -> Well:
        if self.survey is not None and self.inclination != 0.0:
            raise ValueError("give either an inclination or a survey, not both")
        for key in ("casing_inner_diameter", "wall_friction_cased"):
            if getattr(self, key) is not None and self.shoe is None:
                raise ValueError(f"{key} describes the casing above the shoe: give the "
                                 "shoe's measured depth (well.shoe) too")
        return self

    def cased(self, md) -> np.ndarray:
        """Whether measured depths ``md`` [m] lie in the casing (above the shoe)."""
        md = np.asarray(md, dtype=float)
        return md < self.shoe if self.shoe is not None else np.zeros(md.shape, bool)


class ModelDescription(Strict):
    name: str = Field(description="the model's name (in titles and results)")
    description: str = Field(default="", description="free text")
    materials: dict[str, Material] = Field(
        default_factory=dict,
        description="named materials that sections refer to",
    )
    sections: list[Section] = Field(
        min_length=1,
        description="the string from the rig down: pipe sections and springs",
    )
    lumped: list[Lumped] = Field(
        default_factory=list,
        description="lumped inertias, masses, springs and dampers to the ground",
    )
    stabilisers: list[Stabiliser] = Field(
        default_factory=list,
        description="stabilisers on the BHA (wall contact with their blades)",
    )
    bit: Bit = Field(description="the bit and the rock under it")
    top_drive: TopDrive = Field(default_factory=TopDrive, description="the rig's drive")
    damping: Damping = Field(default_factory=Damping, description="structural and mud damping")
    mesh: Mesh = Field(default_factory=Mesh, description="finite-element mesh")
    boundary: Boundary = Field(
        default_factory=Boundary,
        description="boundary conditions of the modal analysis",
    )
    cut_position: NonNegLength | None = Field(
        default=None,
        description=(
            "where the stand's actuator sits (the top of the BHA specimen), from the rig; default "
            "the top of the BHA sections"
        ),
    )
    well: Well = Field(default_factory=Well, description="the borehole")
    gravity: quantity("acceleration", ge=0) = Field(
        default=9.81,
        description="gravitational acceleration",
    )
    mud_density: quantity("density", ge=0) = Field(
        default=0.0,
        description="drilling fluid's density (buoyancy; 0: in air)",
    )

    @property
    def total_length(self) -> float:
        return float(sum(s.length for s in self.sections))

    def material_of(self, section: PipeSection) -> Material:
        if isinstance(section.material, Material):
            return section.material
        if section.material in self.materials:
            return self.materials[section.material]
        return STEEL

    @property
    def hole_diameter(self) -> float:
        """Borehole diameter [m]: ``well.hole_diameter``, else the bit's (gauge hole)."""
        return self.well.hole_diameter or self.bit.diameter

    def hole_diameter_at(self, md) -> np.ndarray:
        """The wall's diameter [m] at measured depths ``md`` [m]: the casing's above the
        shoe, the open hole's below (``well``)."""
        casing = self.well.casing_inner_diameter or self.hole_diameter
        return np.where(self.well.cased(md), casing, self.hole_diameter)

    def wall_friction_at(self, md) -> np.ndarray:
        """The wall's friction coefficient at measured depths ``md`` [m]."""
        cased = self.well.wall_friction_cased
        return np.where(self.well.cased(md), self.well.wall_friction if cased is None
                        else cased, self.well.wall_friction)

    @property
    def cut(self) -> float:
        """Position of the cut (actuator) from the rig [m]: top of the first BHA section."""
        if self.cut_position is not None:
            return self.cut_position
        pos = 0.0
        for s in self.sections:
            if s.bha:
                return pos
            pos += s.length
        return pos

    @model_validator(mode="after")
    def _check(self) -> ModelDescription:
        total = self.total_length
        if "element_length" in self.mesh.model_fields_set and self.mesh.element_length > total:
            raise ValueError(f"mesh.element_length: {self.mesh.element_length:g} m is longer "
                             f"than the string ({total:g} m)")
        for i, s in enumerate(self.sections):
            if (isinstance(s, PipeSection) and isinstance(s.material, str)
                    and s.material not in self.materials and s.material != "steel"):
                raise ValueError(
                        f"sections[{i}].material: unknown material {s.material!r} "
                        f"(define it under [materials.{s.material}])"
                    )
        for i, lp in enumerate(self.lumped):
            if lp.at > total + 1e-9:
                raise ValueError(f"lumped[{i}].at: {lp.at:g} m is beyond the bit ({total:g} m)")
        for i, st in enumerate(self.stabilisers):
            if st.at > total + 1e-9:
                raise ValueError(
                    f"stabilisers[{i}].at: {st.at:g} m is beyond the bit ({total:g} m)")
        hole = self.hole_diameter
        top = 0.0
        for i, s in enumerate(self.sections):
            if isinstance(s, PipeSection) and s.outer_diameter >= hole:
                raise ValueError(
                    f"sections[{i}].outer_diameter: {s.outer_diameter:g} m does not fit "
                    f"in the hole ({hole:g} m, well.hole_diameter or the bit diameter)")
            casing = float(self.hole_diameter_at(top))
            if isinstance(s, PipeSection) and s.outer_diameter >= casing:
                raise ValueError(
                    f"sections[{i}].outer_diameter: {s.outer_diameter:g} m does not fit "
                    f"in the casing ({casing:g} m, well.casing_inner_diameter) above the "
                    f"shoe at {self.well.shoe:g} m")
            top += s.length
        for i, st in enumerate(self.stabilisers):
            if st.blade_diameter > hole:
                raise ValueError(
                    f"stabilisers[{i}].blade_diameter: {st.blade_diameter:g} m is larger "
                    f"than the hole ({hole:g} m)")
        if self.cut_position is not None and not 0 < self.cut_position < total:
            raise ValueError(
                f"cut_position: {self.cut_position:g} m must lie inside the string "
                f"(0, {total:g}) m")
        return self


# ---------------------------------------------------------------------- test-stand files


class Actuator(Strict):
    """M2's drive: inertia at the output shaft, inner loop as a first-order lag, limits.

    The axial channel (used when ``simulation.dofs`` has ``axial``): the moving ``mass``
    of the axial drive, its force loop (lag, limits) and its own speed loop. Its weight is
    compensated by the drive with the nominal mass (the stand frame carries it).
    """

    inertia: quantity("inertia", gt=0) = Field(
        description="the drive's inertia at the output shaft (M2)",
    )
    bandwidth: PositiveFrequency = Field(
        default=200.0,
        description="the torque loop's bandwidth (a first-order lag)",
    )
    torque_limit: quantity("torque", gt=0) = Field(
        default=50e3,
        description="the largest torque the drive applies",
    )
    torque_rate_limit: quantity("torque_rate", gt=0) = Field(
        default=5e6,
        description="the largest rate of change of its torque",
    )
    speed_kp: quantity("torsional_damping", gt=0) = Field(
        default=2000.0,
        description="inner speed loop (speed command)",
    )
    speed_ki: quantity("torsional_stiffness", ge=0) = Field(
        default=2e4,
        description="inner speed loop's integral gain (speed command)",
    )
    mass: quantity("mass", gt=0) | None = Field(default=None, description="axial channel")
    force_bandwidth: PositiveFrequency = Field(
        default=200.0,
        description="axial: the force loop's bandwidth",
    )
    force_limit: quantity("force", gt=0) = Field(
        default=500e3,
        description="axial: the largest force",
    )
    force_rate_limit: quantity("force_rate", gt=0) = Field(
        default=50e6,
        description="axial: the largest rate of change of the force",
    )
    axial_speed_kp: quantity("damping", gt=0) = Field(
        default=2e5,
        description="axial speed loop (speed command)",
    )
    axial_speed_ki: quantity("stiffness", ge=0) = Field(
        default=2e6,
        description="axial speed loop's integral gain (speed command)",
    )
    lateral_mass: quantity("mass", gt=0) | None = Field(
        default=None,
        description=(
            "lateral channel (simulation.dofs has \"lateral\"): per lateral axis a force drive "
            "pushing the specimen top sideways and a moment drive tilting it (the bending moment "
            "of the string at the cut), one loop each"
        ),
    )
    tilt_inertia: quantity("inertia", gt=0) | None = Field(
        default=None,
        description="of the tilting head",
    )
    lateral_moment_bandwidth: PositiveFrequency = Field(
        default=100.0,
        description="lateral: the moment drive's bandwidth",
    )
    lateral_moment_limit: quantity("torque", gt=0) = Field(
        default=20e3,
        description="lateral: the largest bending moment",
    )
    lateral_moment_rate_limit: quantity("torque_rate", gt=0) = Field(
        default=2e6,
        description="lateral: the largest rate of change of the moment",
    )
    tilt_speed_kp: quantity("torsional_damping", gt=0) = Field(
        default=2000.0,
        description="lateral: the tilt speed loop's proportional gain",
    )
    tilt_speed_ki: quantity("torsional_stiffness", ge=0) = Field(
        default=2e4,
        description="lateral: the tilt speed loop's integral gain",
    )
    lateral_force_bandwidth: PositiveFrequency = Field(
        default=100.0,
        description="lateral: the force drive's bandwidth",
    )
    lateral_force_limit: quantity("force", gt=0) = Field(
        default=50e3,
        description="lateral: the largest lateral force",
    )
    lateral_force_rate_limit: quantity("force_rate", gt=0) = Field(
        default=5e6,
        description="lateral: the largest rate of change of the lateral force",
    )
    lateral_speed_kp: quantity("damping", gt=0) = Field(
        default=2e4,
        description="lateral speed loop (speed command)",
    )
    lateral_speed_ki: quantity("stiffness", ge=0) = Field(
        default=2e5,
        description="lateral: the speed loop's integral gain",
    )


class Coupling(Strict):
    """M3: stand elasticity between actuator and specimen top."""

    torsional_stiffness: quantity("torsional_stiffness", gt=0) = Field(
        description="torsional stiffness between the actuator and the specimen's top (M3)",
    )
    torsional_damping: NonNegTorsionalDamping = Field(default=0.0, description="its damping")
    axial_stiffness: quantity("stiffness", gt=0) | None = Field(
        default=None,
        description="axial channel",
    )
    axial_damping: NonNegDamping = Field(default=0.0, description="the axial coupling's damping")
    lateral_stiffness: quantity("stiffness", gt=0) | None = Field(
        default=None,
        description="lateral channel",
    )
    lateral_damping: NonNegDamping = Field(
        default=0.0,
        description="the lateral coupling's damping",
    )
    bending_stiffness: quantity("torsional_stiffness", gt=0) | None = Field(
        default=None,
        description="tilt",
    )
    bending_damping: NonNegTorsionalDamping = Field(
        default=0.0,
        description="the tilt coupling's damping",
    )


class Sensors(Strict):
    torque_noise: quantity("torque", ge=0) = Field(default=0.0, description="standard deviation")
    speed_noise: quantity("angular_velocity", ge=0) = Field(
        default=0.0,
        description="standard deviation of the noise on the interface speed",
    )
    torque_resolution: quantity("torque", ge=0) = Field(
        default=0.0,
        description="quantisation step (0: none)",
    )
    speed_resolution: quantity("angular_velocity", ge=0) = Field(
        default=0.0,
        description="quantisation step of the interface speed (0: none)",
    )
    force_noise: quantity("force", ge=0) = Field(default=0.0, description="axial channel")
    axial_speed_noise: quantity("velocity", ge=0) = Field(
        default=0.0,
        description="standard deviation of the noise on the interface axial speed",
    )
    force_resolution: quantity("force", ge=0) = Field(
        default=0.0,
        description="quantisation step of the interface axial force (0: none)",
    )
    axial_speed_resolution: quantity("velocity", ge=0) = Field(
        default=0.0,
        description="quantisation step of the interface axial speed (0: none)",
    )
    lateral_force_noise: quantity("force", ge=0) = Field(
        default=0.0,
        description="lateral channel, each axis",
    )
    lateral_speed_noise: quantity("velocity", ge=0) = Field(
        default=0.0,
        description="standard deviation of the noise on each lateral interface speed",
    )
    lateral_force_resolution: quantity("force", ge=0) = Field(
        default=0.0,
        description="quantisation step of each lateral interface force (0: none)",
    )
    lateral_speed_resolution: quantity("velocity", ge=0) = Field(
        default=0.0,
        description="quantisation step of each lateral interface speed (0: none)",
    )
    moment_noise: quantity("torque", ge=0) = Field(
        default=0.0,
        description="lateral channel, bending moment",
    )
    tilt_rate_noise: quantity("angular_velocity", ge=0) = Field(
        default=0.0,
        description="standard deviation of the noise on each interface tilt rate",
    )
    moment_resolution: quantity("torque", ge=0) = Field(
        default=0.0,
        description="quantisation step of each interface bending moment (0: none)",
    )
    tilt_rate_resolution: quantity("angular_velocity", ge=0) = Field(
        default=0.0,
        description="quantisation step of each interface tilt rate (0: none)",
    )
    rock_load_cell: bool = Field(
        default=False,
        description=(
            "the rock sample on a load cell (lateral channel): the bending moments the rock "
            "exerts on the bit, both lateral axes, are measured (with the sensor delay) and go to "
            "the predictive controller, whose model holds them as known loads"
        ),
    )
    bit_moment_noise: quantity("torque", ge=0) = Field(
        default=0.0,
        description="standard deviation of the noise on the rock load cell's bending moments",
    )
    bit_moment_resolution: quantity("torque", ge=0) = Field(
        default=0.0,
        description="quantisation step of the rock load cell's bending moments (0: none)",
    )
    bit_torque_noise: quantity("torque", ge=0) = Field(
        default=0.0,
        description=(
            "the same load cell measures the torque and the weight on bit (the rock's reaction), "
            "sampled with the other measurements: the predictive controller identifies the "
            "bit-rock law from them (:mod:`hilmpc.control.rock_identification`)"
        ),
    )
    bit_torque_resolution: quantity("torque", ge=0) = Field(
        default=0.0,
        description="quantisation step of the rock load cell's torque on bit (0: none)",
    )
    wob_noise: quantity("force", ge=0) = Field(
        default=0.0,
        description="standard deviation of the noise on the rock load cell's weight on bit",
    )
    wob_resolution: quantity("force", ge=0) = Field(
        default=0.0,
        description="quantisation step of the rock load cell's weight on bit (0: none)",
    )
    bit_speed_sensor: bool = Field(
        default=False,
        description=(
            "optional near-bit speed sensor (an encoder on the bit sub), sampled with the others; "
            "without it the identification takes the observer's estimate of the bit speed"
        ),
    )
    bit_speed_noise: quantity("angular_velocity", ge=0) = Field(
        default=0.0,
        description="standard deviation of the noise on the bit speed sensor",
    )
    bit_speed_resolution: quantity("angular_velocity", ge=0) = Field(
        default=0.0,
        description="quantisation step of the bit speed sensor (0: none)",
    )


class Delays(Strict):
    sensor: NonNegTime = Field(default=0.0, description="from the measurement to the controller")
    actuator: NonNegTime = Field(default=0.0, description="from the setpoint to the drive")
    jitter: NonNegTime = Field(default=0.0, description="uniform extra sensor delay in [0, jitter]")


class TestStand(Strict):
    name: str = Field(description="the stand's name")
    description: str = Field(default="", description="free text")
    actuator: Actuator = Field(description="the actuator drives (M2)")
    coupling: Coupling = Field(description="the elastic coupling to the specimen (M3)")
    sensors: Sensors = Field(
        default_factory=Sensors,
        description="noise and resolution of the measurements",
    )
    delays: Delays = Field(default_factory=Delays, description="sensor and actuator delays")


# ------------------------------------------------------------------------ scenario files

# "rolling": the lateral motion of a string on its static wall in a curved hole, around
# the hole only (hilmpc.physics.fe, the rolling plane), without "lateral"
Dof = Literal["torsion", "axial", "lateral", "rolling"]


class RockLayer(Strict):
    """One rock layer of a formation (see :mod:`hilmpc.physics.formation`).

    ``top``: depth [m] at which the layer's upper interface crosses the borehole axis
    (not given for the first layer); ``interface_angle`` alpha: angle of that planar
    interface to the borehole axis, in (0, 90] deg (90 deg: across the hole, an
    instantaneous change; the bit face is in both rocks over D / tan alpha of drilling);
    ``azimuth``: direction in the bit plane, from the y axis towards z, in which the
    interface dips (lies deeper); the bit meets the new rock first on the opposite side.
    ``friction``: the rock's falling friction law;
    ``contact_stiffness``: axial stiffness of the rock under the whole bit face [N/m]
    (the WOB spreads over the face in proportion to it: the stiffer rock carries more);
    ``strength``: intrinsic specific energy epsilon [Pa], giving the cutting torque
    epsilon R^2 delta / 2 per unit face fraction at the depth of cut per revolution
    delta = 2 pi ROP / W (Detournay & Defourny 1992; 0: friction only).
    """

    name: str = Field(default="", description="a label")
    top: quantity("length") | None = Field(
        default=None,
        description=(
            "depth at which the layer's upper interface crosses the hole's axis (not for the "
            "first layer)"
        ),
    )
    interface_angle: quantity("angle") | None = Field(
        default=None,
        description="alpha, the interface's angle to the hole's axis, in (0, 90] deg",
    )
    azimuth: quantity("angle") = Field(
        default=0.0,
        description="the direction in the bit plane in which the interface dips",
    )
    friction: FallingFriction = Field(description="the rock's falling friction law")
    contact_stiffness: quantity("stiffness", gt=0) = Field(
        default=5e8,
        description="the rock's axial stiffness under the whole bit face",
    )
    strength: quantity("pressure", ge=0) = Field(
        default=0.0,
        description="intrinsic specific energy (the cutting torque's scale)",
    )

    @model_validator(mode="after")
    def _angle(self) -> RockLayer:
        a = self.interface_angle
        if a is not None and not 0.0 < a <= math.pi / 2 + 1e-12:
            raise ValueError(f"interface_angle: {math.degrees(a):g} deg is outside "
                             "(0, 90] deg (the angle between the interface and the hole "
                             "axis)")
        return self


class Formation(Strict):
    """Rock layers the bit drills through; depths are measured along the hole from the
    bit's position at t = 0 (``start_depth`` puts the bit elsewhere at t = 0).

    ``torque_weighting``: the friction torque of each rock weighted by its share of the
    bit-face ``area`` (docs/physics.md) or by its share of the WOB (``load``, consistent
    with the pressure that gives the bending moment).
    """

    start_depth: quantity("length") = Field(default=0.0, description="the bit's depth at t = 0")
    torque_weighting: Literal["area", "load"] = Field(
        default="area",
        description="area or load: how the rocks' torques are weighted",
    )
    layers: list[RockLayer] = Field(min_length=1, description="the rock layers from the top down")

    @model_validator(mode="after")
    def _ordered(self) -> Formation:
        first = self.layers[0]
        if first.top is not None or first.interface_angle is not None:
            raise ValueError("layers[0]: the first layer is the rock the bit starts in: "
                             "give it no top or interface_angle")
        for i, layer in enumerate(self.layers[1:], start=1):
            if layer.top is None or layer.interface_angle is None:
                raise ValueError(f"layers[{i}]: a layer below the first needs top and "
                                 "interface_angle")
        return self

    def check_layers(self, bit_diameter: float) -> None:
        """Transition zones (top +- R / tan alpha) must follow one another without
        overlapping: the face is then never in more than two rocks."""
        R = 0.5 * bit_diameter
        prev_end, prev = -math.inf, None
        for i, layer in enumerate(self.layers[1:], start=1):
            half = R / math.tan(layer.interface_angle) if layer.interface_angle < \
                math.pi / 2 else 0.0
            if layer.top - half < prev_end - 1e-12:
                raise ValueError(
                    f"formation.layers[{i}].top: {layer.top:g} m overlaps layer "
                    f"{prev}'s transition (the bit face, {bit_diameter:g} m, is in both "
                    f"rocks until {prev_end:g} m; this interface starts at "
                    f"{layer.top - half:g} m)")
            prev_end, prev = layer.top + half, i


class Operation(Strict):
    rig_speed: AngularVelocity = Field(default=2 * math.pi, description="the rig's rotary speed")
    weight_on_bit: PositiveForce = Field(
        default=100e3,
        le=1e7,
        description=(
            "at most 10 MN; "
            "weight on bit (wob_mode = \"constant\"), or the hook's set point from which the axial "
            "dynamics give it"
        ),
    )
    rate_of_penetration: NonNegVelocity = Field(
        default=10.0 / 3600.0,
        description="rate of penetration (the hook's descent)",
    )
    wob_mode: Literal["constant", "axial"] = Field(
        default="constant",
        description=(
            "\"constant\": a constant force on the bit; \"axial\": from the axial dynamics and the "
            "rock contact"
        ),
    )


class Simulation(Strict):
    duration: PositiveTime = Field(
        default=60.0, description="simulated time (its steps are bounded: hilmpc.config.budget)")
    time_step: PositiveTime = Field(default=1e-3, description="integration step")
    model: Literal["m0", "m1"] = Field(
        default="m0",
        description="m0 (the finite elements) or m1 (the reduction)",
    )
    dofs: list[Dof] = Field(
        default_factory=lambda: ["torsion", "axial"],
        min_length=1,
        description="the DOF families: torsion, axial, lateral (two planes) or rolling",
    )
    element_length: PositiveLength | None = Field(
        default=None,
        ge=1e-3,
        description="overrides mesh.element_length (at least 1 mm)",
    )
    reduction_cutoff: PositiveFrequency = Field(
        default=50.0,
        description="M1 keeps the fixed-interface modes below this",
    )
    lateral_cutoff: PositiveFrequency = Field(
        default=5.0,
        description=(
            "M1's lateral modes: fixed-interface modes below this [Hz]; and M1's wall contact, at "
            "the stabilisers, the cut and nodes about contact_spacing apart. Measured on "
            "formation_89 against M0 (lateral amplitude at the cut, RMS / peak / RMS above 5 Hz "
            "in the transition): 5 Hz, 100 m: -0.5 / +3 / +1 %; 2 Hz, 250 m: -6 / +17 / +28 %; 1 "
            "Hz, 1000 m misses the wall between the rig and the cut and whirls (wrong)"
        ),
    )
    contact_spacing: PositiveLength = Field(
        default=100.0,
        description="M1's wall-contact nodes about this far apart",
    )
    analysis_start: NonNegTime | None = Field(
        default=None,
        description="the metrics' window starts here (default: half the duration)",
    )
    initial_state: str = Field(
        default="steady_rotation",
        description=(
            "where a simulation run starts (hilmpc.sim.initial): the string turning steadily at "
            "the rig speed, at rest (the same case can settle on another stick-slip cycle), or "
            "the state a run ended in (a .npz file, hilmpc run's final_state.npz; relative to the "
            "scenario file)"
        ),
    )
    jit: StrictBool = Field(
        default=False,
        description="compile the step function to C first (pays off on long runs)",
    )
    wall_friction_passes: int = Field(
        default=3,
        ge=0,
        le=20,
        description=(
            "passes of the wall's friction with the other contacts' forces in each node's slip "
            "(hilmpc.sim.newmark.WALL_FRICTION_PASSES): 0 stops each node's slip alone, which "
            "lets a string lying on the wall along many nodes creep; taken where the contacts are "
            "coupled, with lateral DOFs"
        ),
    )

    @field_validator("initial_state")
    @classmethod
    def _initial_state(cls, v: str) -> str:
        if v in ("steady_rotation", "from_rest") or v.endswith(".npz"):
            return v
        raise ValueError("expected 'steady_rotation' or 'from_rest', or a state file "
                         "(.npz: hilmpc run writes final_state.npz)")

    @model_validator(mode="after")
    def _check(self) -> Simulation:
        if len(set(self.dofs)) != len(self.dofs):
            raise ValueError("dofs: each degree of freedom may be listed once")
        if "torsion" not in self.dofs:
            raise ValueError("dofs: torsion is required for a drilling simulation")
        if "rolling" in self.dofs and "lateral" in self.dofs:
            raise ValueError("dofs: 'rolling' is the lateral motion of a string without "
                             "'lateral' on its static wall; with 'lateral' it is in them")
        if self.time_step > self.duration:
            raise ValueError("time_step must be smaller than duration")
        if self.analysis_start is not None and self.analysis_start >= self.duration:
            raise ValueError("analysis_start must be before the end of the run (duration)")
        return self


class Outputs(Strict):
    plots: StrictBool = Field(default=True, description="write the PNG plots")
    animation: StrictBool = Field(
        default=False,
        description="write twist.gif (the twist along the string through one cycle)",
    )
    animation_frames: int = Field(default=40, ge=2, le=400, description="frames of twist.gif")
    field_interval: PositiveTime = Field(
        default=0.02,
        description="time between the twist field's snapshots",
    )


class SweepParameter(Strict):
    """A grid axis (``values`` or ``start``/``stop``/``count``) or, for a Monte-Carlo
    study, a uniformly distributed value in [``low``, ``high``]."""

    key: str = Field(description="the dotted key to vary (as --set takes it)")
    values: list[float | str | int] | None = Field(
        default=None,
        description="the values (a grid axis)",
    )
    start: float | None = Field(default=None, description="the first value of an even grid")
    stop: float | None = Field(default=None, description="the last value")
    count: int | None = Field(default=None, ge=1, description="the grid's points")
    low: float | None = Field(
        default=None,
        description="Monte-Carlo: the lower bound of a uniform draw",
    )
    high: float | None = Field(default=None, description="Monte-Carlo: the upper bound")

    @property
    def random(self) -> bool:
        return self.low is not None or self.high is not None

    @model_validator(mode="after")
    def _one_form(self) -> SweepParameter:
        ranged = (self.start, self.stop, self.count)
        if self.random:
            if self.low is None or self.high is None or self.low > self.high:
                raise ValueError("a random parameter needs low <= high")
            if self.values is not None or any(v is not None for v in ranged):
                raise ValueError("give either low/high or a grid, not both")
            return self
        if self.values is None and any(v is None for v in ranged):
            raise ValueError("give either values = [...] or start, stop and count")
        if self.values is not None and any(v is not None for v in ranged):
            raise ValueError("give either values = [...] or start, stop and count, not both")
        if self.values is not None and not self.values:
            raise ValueError("values must not be empty")
        return self

    def points(self) -> list:
        if self.values is not None:
            return list(self.values)
        if self.count == 1:
            return [self.start]
        step = (self.stop - self.start) / (self.count - 1)
        return [self.start + i * step for i in range(self.count)]


class Sweep(Strict):
    parameters: list[SweepParameter] = Field(
        min_length=1,
        description="the grid's axes (or Monte-Carlo draws)",
    )
    overlay: str | None = Field(
        default="omega_bit",
        description="plot every point's bit speed over each other",
    )
    samples: int | None = Field(default=None, ge=1, description="Monte-Carlo study: number of runs")
    seed: int = Field(default=0, description="the Monte-Carlo draws' seed")

    @model_validator(mode="after")
    def _monte_carlo(self) -> Sweep:
        rnd = [p.random for p in self.parameters]
        if any(rnd) and not all(rnd):
            raise ValueError("parameters: a Monte-Carlo study samples every parameter "
                             "(low/high); do not mix it with grid axes")
        if any(rnd) and self.samples is None:
            raise ValueError("samples: a Monte-Carlo study needs samples = N")
        return self


class FrequencyStudy(Strict):
    """First natural frequencies against the length of one section (log-log plot)."""

    section: int = Field(
        default=0,
        ge=0,
        description="the index of the section whose length varies",
    )
    lengths: list[PositiveLength] = Field(min_length=2, description="its lengths")
    specimen: str | None = Field(
        default=None,
        description="a model file whose first torsional frequency is marked (the BHA specimen)",
    )
    count: int = Field(default=3, ge=1, le=20, description="frequencies per length")


class TorqueDragStudy(Strict):
    """Soft-string torque and drag of the model's string in a surveyed well
    (``kind = "torque_drag"``; :mod:`hilmpc.drag.torque_drag`).

    ``survey``: the survey file (CSV or TOML, :mod:`hilmpc.config.survey`), relative to the
    scenario file; ``bit_depth``: the bit's measured depth (default: the survey's last
    station); friction factors of the cased hole above ``shoe`` [m MD] and of the open
    hole below; ``torque_on_bit`` on bottom (default: the bit law's at the rig speed,
    WOB R mu(rig speed)); the broomstick plot's friction factors (one for the whole hole)
    and its number of bit depths; the integration step; the stiff string's state beside
    the soft string's (``stiff_string``, its ``element_length``)."""

    survey: str = Field(description="the survey file, relative to the scenario file")
    bit_depth: PositiveLength | None = Field(
        default=None,
        description="the bit's measured depth (default: the survey's last station)",
    )
    friction_cased: NonNegDimensionless = Field(
        default=0.2,
        description="friction factor above the shoe",
    )
    friction_open: NonNegDimensionless = Field(
        default=0.3,
        description="friction factor of the open hole",
    )
    shoe: NonNegLength = Field(default=0.0, description="the casing shoe's measured depth")
    torque_on_bit: quantity("torque", ge=0) | None = Field(
        default=None,
        description="torque on bit, on bottom (default: the bit law's at the rig speed)",
    )
    broomstick_frictions: list[NonNegDimensionless] = Field(
        default_factory=lambda: [0.0, 0.1, 0.2, 0.3, 0.4],
        min_length=1,
        max_length=10,
        description="the broomstick plot's friction factors",
    )
    broomstick_depths: int = Field(
        default=10,
        ge=2,
        le=200,
        description="the broomstick plot's number of bit depths",
    )
    step: PositiveLength = Field(default=10.0, description="the soft string's integration step")
    stiff_string: StrictBool = Field(
        default=True,
        description=(
            "the stiff string's static state too (hilmpc.drag.stiff_string), beside the soft "
            "string's, with this element length (default the model's mesh)"
        ),
    )
    element_length: PositiveLength | None = Field(
        default=None,
        description="the stiff string's element length",
    )


class Mismatch(Strict):
    """True hardware parameters relative to the controller's nominal ones (0.1 = +10 %)."""

    actuator_inertia: float = Field(
        default=0.0,
        gt=-0.9,
        le=10.0,
        description="the true actuator inertia relative to the nominal (0.1: +10 %)",
    )
    coupling_stiffness: float = Field(
        default=0.0,
        gt=-0.9,
        le=10.0,
        description="the true torsional coupling stiffness, relative",
    )
    coupling_damping: float = Field(
        default=0.0,
        gt=-1.0,
        le=10.0,
        description="the true torsional coupling damping, relative",
    )
    actuator_mass: float = Field(
        default=0.0,
        gt=-0.9,
        le=10.0,
        description="axial channel (its inertia)",
    )
    weight_compensation: float = Field(
        default=0.0,
        gt=-1.0,
        le=10.0,
        description=(
            "relative error of the axial drive's weight compensation, calibrated on the stand "
            "against the true moving mass (0: exact)"
        ),
    )
    coupling_axial_stiffness: float = Field(
        default=0.0,
        gt=-0.9,
        le=10.0,
        description="axial coupling stiffness, relative",
    )
    coupling_axial_damping: float = Field(
        default=0.0,
        gt=-1.0,
        le=10.0,
        description="axial coupling damping, relative",
    )
    actuator_lateral_mass: float = Field(
        default=0.0,
        gt=-0.9,
        le=10.0,
        description="lateral channel",
    )
    coupling_lateral_stiffness: float = Field(
        default=0.0,
        gt=-0.9,
        le=10.0,
        description="lateral coupling stiffness, relative",
    )
    coupling_lateral_damping: float = Field(
        default=0.0,
        gt=-1.0,
        le=10.0,
        description="lateral coupling damping, relative",
    )
    actuator_tilt_inertia: float = Field(
        default=0.0,
        gt=-0.9,
        le=10.0,
        description="the tilting head's inertia, relative",
    )
    coupling_bending_stiffness: float = Field(
        default=0.0,
        gt=-0.9,
        le=10.0,
        description="the tilt coupling's stiffness, relative",
    )


class RockMismatch(Strict):
    """The true rock on the stand relative to the law it is described with (the model's
    ``bit.friction`` or each ``[formation]`` layer's): 0.2 = +20 %. The stand and the
    reference drill the true rock; the predictive controller starts from its prior
    (``hil.rock_prior``, default the described law) and is told nothing of this."""

    static_friction: float = Field(
        default=0.0,
        gt=-0.9,
        le=10.0,
        description="the true static friction relative to the described one (0.2: +20 %)",
    )
    kinetic_friction: float = Field(
        default=0.0,
        gt=-0.9,
        le=10.0,
        description="the true kinetic friction, relative",
    )
    decay: float = Field(default=0.0, gt=-0.9, le=10.0, description="-0.5: x0.5, 1.0: x2")

    def apply(self, law: FallingFriction) -> FallingFriction:
        """The true law: every parameter of ``law`` scaled by its relative mismatch (not
        validated here: the scenario checks that it still falls)."""
        return law.model_copy(update={
            "static_friction": law.static_friction * (1.0 + self.static_friction),
            "kinetic_friction": law.kinetic_friction * (1.0 + self.kinetic_friction),
            "decay": law.decay * (1.0 + self.decay)})


class HilPhase(Strict):
    """One configuration of a phased HIL figure (docs/hil.md)."""

    name: str = Field(description="the phase's name (in plots and metrics)")
    mode: Literal["ideal", "naive", "predictive"] = Field(description="ideal, naive or predictive")
    causality: Literal["torque", "speed"] | None = Field(
        default=None,
        description="torque or speed command at the cut",
    )
    actuator_delay: NonNegTime | None = Field(
        default=None,
        description="overrides the stand's actuator delay",
    )
    sensor_delay: NonNegTime | None = Field(
        default=None,
        description="overrides the stand's sensor delay",
    )
    rock_identification: Literal["on", "off"] | None = Field(
        default=None,
        description="predictive: see Hil",
    )


class Hil(Strict):
    """Virtual HIL run: the string above the cut in software, the BHA on the emulated stand."""

    stand: TestStand | None = Field(
        default=None,
        description="the test stand: a file (models/stands/*.toml) or a table",
    )
    mode: Literal["ideal", "naive", "predictive"] = Field(
        default="ideal",
        description="ideal (no stand, no delay), naive (uncompensated) or predictive",
    )
    causality: Literal["torque", "speed"] = Field(
        default="speed",
        description="what is commanded at the cut: the actuator's torque or its speed",
    )
    controller_rate: quantity("frequency", gt=0) = Field(
        default=1000.0,
        description="the control rate (1 / period)",
    )
    emulator_substeps: int = Field(
        default=4,
        ge=1,
        le=64,
        description="the emulated stand's steps per control period",
    )
    controller_substeps: int | None = Field(
        default=2,
        ge=1,
        le=64,
        description=(
            "the predictive controller's own stand model: steps per control period (None: as the "
            "emulator). The 140 Hz axial stand mode needs two; the C step's time is about "
            "proportional to it"
        ),
    )
    string_substeps: int = Field(
        default=4,
        ge=1,
        le=64,
        description=(
            "the virtual string's steps per control period (its cut speed ramped between the "
            "samples, :func:`hilmpc.sim.newmark.substepped`)"
        ),
    )
    compute_delay: NonNegTime = Field(
        default=0.0,
        description="the controller's own computing delay, added to the actuator delay",
    )
    seed: int = Field(default=0, description="the seed of the sensor noise")
    mismatch: Mismatch = Field(
        default_factory=Mismatch,
        description="the true stand against the controller's nominal one",
    )
    rock_mismatch: RockMismatch = Field(
        default_factory=RockMismatch,
        description=(
            "the rock: the true one relative to its description (stand and reference), and the "
            "predictive controller's prior belief of the bit law (default: the model's bit law)"
        ),
    )
    rock_prior: FallingFriction | None = Field(
        default=None,
        description="the controller's prior belief of the bit law (default: the described law)",
    )
    rock_identification: Literal["on", "off"] = Field(
        default="on",
        description=(
            "online identification of the bit-rock law from the rock load cell (torque and WOB on "
            "bit): \"on\" (default when the stand measures them) or \"off\" (the prior is kept)"
        ),
    )
    reference_sensitivity: float = Field(
        default=1e-3,
        ge=0.0,
        le=0.1,
        description=(
            "the reference's own sensitivity to its rock, reported beside the fidelity figures "
            "(hilmpc.hil.sensitivity): the reference run again with the true static friction "
            "scaled by 1 +- this (0: not run). 1e-3 is the rock load cell's noise (100 N of WOB "
            "at 100 kN): a HIL run cannot be judged closer to the reference than that"
        ),
    )
    divergence_speed: PositiveAngularVelocity = Field(
        default=100.0,
        description="|w| above this: unstable, stop",
    )
    divergence_axial_speed: quantity("velocity", gt=0) = Field(
        default=1.0,
        description="|v_bit| above: unstable",
    )
    divergence_lateral_speed: quantity("velocity", gt=0) = Field(
        default=5.0,
        description="|lateral speed at cut|",
    )
    mpc_horizon: int = Field(default=20, ge=1, le=200, description="control periods")
    free_response_nonlinear: int | None = Field(
        default=None,
        ge=0,
        le=200,
        description=(
            "the MPC's free response: the nonlinear block over its first this many periods, the "
            "block linearised at the initial steady state (with the prior law) over the rest of "
            "the horizon (None: nonlinear over all of it, the default: a wrong prior law would be "
            "linearised too). The five-channel block is about 16 000 operations a period"
        ),
    )
    mpc_move_weight: float = Field(default=1e-2, ge=0.0, description="r on (u_i - u_{i-1})^2")
    mpc_move_weight_lateral: float = Field(
        default=30.0,
        ge=0.0,
        description=(
            "the lateral channels' (force and moment, limit-scaled like the others): the virtual "
            "string's lateral cut is stiff at the control rate, and a compensation as eager as "
            "the torsional one drives the lateral loop unstable at any delay (1e-2 and 1 diverge "
            "on hil_lateral_phases). Below about 15 the lateral tracking falls off a cliff; 30 is "
            "twice that weight"
        ),
    )
    lateral_position_time: NonNegTime = Field(
        default=0.01,
        description=(
            "the lateral channels' position correction of the virtual string's cut, v = v_hat + "
            "(q_top - q_cut) / lateral_position_time (0: none: the cut then drifts from the top)"
        ),
    )
    mpc_solver: Literal["unconstrained", "qp-daqp"] = Field(
        default="qp-daqp",
        description=(
            "\"qp-daqp\": torque and rate limits as constraints, the QP by DAQP on its independent "
            "blocks (hilmpc.control.stand_mpc); \"unconstrained\": closed form, clipped"
        ),
    )
    observer_bit_torque_noise: quantity("torque", gt=0) = Field(
        default=2000.0,
        description="O3 process noise",
    )
    observer_bit_force_noise: quantity("force", gt=0) = Field(
        default=5000.0,
        description="axial channel",
    )
    observer_offset_torque_noise: quantity("torque", gt=0) = Field(
        default=1.0,
        description=(
            "O3 offset states (unmodelled constant efforts at the actuator: weight compensation "
            "error, bearing friction): standard deviation of their change per control period"
        ),
    )
    observer_offset_force_noise: quantity("force", gt=0) = Field(
        default=10.0,
        description="axial: the offset states' change per period, standard deviation",
    )
    observer_lateral_force_noise: quantity("force", gt=0) = Field(
        default=100.0,
        description=(
            "lateral channel: O3's process noise, the unknown lateral loads on the specimen (a "
            "force at its top, the bending moment at the bit), and the offsets"
        ),
    )
    observer_bit_moment_noise: quantity("torque", gt=0) = Field(
        default=500.0,
        description="lateral: O3's process noise on the bit's bending moment",
    )
    observer_offset_lateral_noise: quantity("force", gt=0) = Field(
        default=1.0,
        description="lateral: the offset states' change per period",
    )
    blind_time: quantity("time", gt=0) = Field(
        default=0.1,
        description=(
            "the predictive controller runs blind when no good sample (finite, in time) has come "
            "for this long: it enters safe mode (ramps every command to zero, latched)"
        ),
    )
    estimator: Literal["kalman", "mhe"] = Field(default="mhe", description="O3")
    mhe_horizon: int = Field(default=5, ge=1, le=100, description="control periods in the window")
    phases: list[HilPhase] = Field(
        default_factory=list,
        description="the phases of a phased figure, each run against the reference",
    )


# what a HIL channel needs of the stand file: (table, key, what it is)
STAND_NEEDS = {
    "axial": (("actuator", "mass", "the axial drive's moving mass"),
              ("coupling", "axial_stiffness", "the stand's axial stiffness")),
    "lateral": (("actuator", "lateral_mass", "the lateral drive's moving mass"),
                ("coupling", "lateral_stiffness", "the stand's lateral stiffness"),
                ("actuator", "tilt_inertia", "the inertia of the tilting head"),
                ("coupling", "bending_stiffness", "the stand's bending stiffness")),
}


class Scenario(Strict):
    hilmpc_version: str | None = Field(
        default=None,
        description="the version that wrote a resolved scenario",
    )
    name: str = Field(description="the scenario's name (the default result directory)")
    description: str = Field(default="", description="free text")
    kind: Literal["simulation", "frequency_vs_length", "hil", "torque_drag"] = Field(
        default="simulation",
        description=(
            "what runs: a simulation, first frequencies against length, a HIL run, or torque and "
            "drag"
        ),
    )
    model: ModelDescription = Field(
        description="the model: a file (model = \"../models/x.toml\") or a table inline",
    )
    operation: Operation = Field(default_factory=Operation, description="the operating point")
    simulation: Simulation = Field(
        default_factory=Simulation,
        description="the run's length, step and model",
    )
    outputs: Outputs = Field(default_factory=Outputs, description="plots and animation")
    sweep: Sweep | None = Field(default=None, description="the parameter grid of hilmpc sweep")
    study: FrequencyStudy | None = Field(
        default=None,
        description="kind = \"frequency_vs_length\": the lengths",
    )
    hil: Hil | None = Field(
        default=None,
        description="kind = \"hil\": the stand, its delays and the controller",
    )
    formation: Formation | None = Field(
        default=None,
        description="rock layers and their interfaces",
    )
    torque_drag: TorqueDragStudy | None = Field(
        default=None,
        description="kind = \"torque_drag\": the study",
    )

    @model_validator(mode="after")
    def _check(self) -> Scenario:
        if (self.kind == "torque_drag") != (self.torque_drag is not None):
            raise ValueError("torque_drag: a [torque_drag] table goes with kind = "
                             "\"torque_drag\" (and that kind needs one)")
        if self.formation is not None:
            self.formation.check_layers(self.model.bit.diameter)
        if self.operation.wob_mode == "axial" and "axial" not in self.simulation.dofs:
            raise ValueError(
                "operation.wob_mode: 'axial' needs 'axial' in simulation.dofs")
        if self.hil is not None:
            self._check_true_rock()
        if self.kind == "hil" and "rolling" in self.simulation.dofs:
            raise ValueError("simulation.dofs: a HIL run's strings take no rolling plane "
                             "yet (their curved-hole wall is the rolling spring of "
                             "dofs = [\"torsion\", \"axial\"])")
        if self.kind != "simulation" and self.simulation.initial_state != "steady_rotation":
            raise ValueError(f"simulation.initial_state: {self.simulation.initial_state!r} "
                             f"is for kind = \"simulation\" runs (a {self.kind} scenario "
                             "starts from the steady rotation)")
        if self.kind == "hil":
            if self.hil is None or (self.hil.stand is None and self.hil.mode != "ideal"):
                raise ValueError("hil.stand: a hil scenario needs a test stand (hil.stand = "
                                 "\"file.toml\") unless hil.mode = \"ideal\"")
            runs = [(f"hil.phases[{i}]", f"phase {ph.name!r}", ph.mode,
                     ph.causality or self.hil.causality)
                    for i, ph in enumerate(self.hil.phases)] or \
                [("hil", "the run", self.hil.mode, self.hil.causality)]
            for where, what, mode, causality in runs:
                if mode == "predictive" and causality != "torque":
                    raise ValueError(f"{where}.causality: {what} is predictive, which commands "
                                     f"the actuator's torque: set causality = \"torque\" "
                                     f"(not \"{causality}\")")
            if not 0 < self.model.cut < self.model.total_length:
                raise ValueError("model.cut_position: the cut must lie inside the string")
            if self.model.damping.modal_ratio > 0:
                raise ValueError("model.damping.modal_ratio: modal damping couples every "
                                 "DOF to every other, across the cut too, so the string "
                                 "cannot be split at the cut: use Rayleigh damping or "
                                 "viscous drag in a hil scenario")
            stand = self.hil.stand
            if stand is not None and self.hil.mode != "ideal":
                if "axial" in self.simulation.dofs and self.operation.wob_mode != "axial":
                    raise ValueError("operation.wob_mode: the axial HIL channel needs "
                                     "'axial' (the specimen rests on the rock)")
                for family, needs in STAND_NEEDS.items():
                    if family not in self.simulation.dofs:
                        continue
                    for part, key, what in needs:
                        if getattr(getattr(stand, part), key) is None:
                            raise ValueError(f"hil.stand.{part}.{key}: the {family} channel "
                                             f"(simulation.dofs has '{family}') needs {what}")
        if self.kind == "frequency_vs_length":
            if self.study is None:
                raise ValueError("study: a frequency_vs_length scenario needs a [study] table")
            if self.study.section >= len(self.model.sections):
                raise ValueError(
                    f"study.section: the model has {len(self.model.sections)} sections")
        budget.check_scenario(self)
        return self

    def _check_true_rock(self) -> None:
        """The true rock (``hil.rock_mismatch`` applied) must keep a falling law."""
        m = self.hil.rock_mismatch
        laws = [("model.bit.friction", self.model.bit.friction)]
        if self.formation is not None:
            laws += [(f"formation.layers[{i}].friction", lay.friction)
                     for i, lay in enumerate(self.formation.layers)]
        for where, law in laws:
            true = m.apply(law)
            mu_s, mu_c = true.static_friction, true.kinetic_friction
            if mu_c > mu_s:
                raise ValueError(f"hil.rock_mismatch: the true rock of {where} would have "
                                 f"kinetic friction {mu_c:.4g} above its static friction "
                                 f"{mu_s:.4g}")

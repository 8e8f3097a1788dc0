"""The two sides of a HIL run, derived from the one drill-string description.

``split_at_cut`` cuts the model at the actuator position: above it the *virtual string*
(software side: the rig, its drive and the pipe, ending at the cut), below it the
*specimen* (the BHA and bit on the stand). ``hardware_model`` puts the specimen on the
stand: the actuator inertia (M2) at the top, the stand's elastic coupling (M3) as a spring
section between actuator and specimen, so that the FE assembly, the integrator and the
bit-rock law are exactly those of the full string (nothing is modelled twice).
"""

from __future__ import annotations

import numpy as np

from hilmpc.config.schema import (
    Lumped,
    ModelDescription,
    SpringSection,
    Stabiliser,
    TestStand,
    TopDrive,
)
from hilmpc.config.survey import cached_survey

COUPLING_LENGTH = 0.1  # [m] nominal length of the stand's coupling (massless spring)


def _sections_between(model: ModelDescription, a: float, b: float) -> list:
    out, pos = [], 0.0
    for s in model.sections:
        lo, hi = pos, pos + s.length
        pos = hi
        cut_lo, cut_hi = max(lo, a), min(hi, b)
        if cut_hi - cut_lo <= 1e-9:
            continue
        if isinstance(s, SpringSection) and (cut_lo > lo + 1e-9 or cut_hi < hi - 1e-9):
            raise ValueError("the cut lies inside a spring section")
        out.append(s.model_copy(update={"length": cut_hi - cut_lo, "bha": False}))
    return out


def split_at_cut(model: ModelDescription) -> tuple[ModelDescription, ModelDescription]:
    """(virtual string above the cut, specimen below it). Positions of the specimen start
    at the cut; its first section is the BHA top (its cut is its node 0)."""
    cut, total = model.cut, model.total_length
    upper = _sections_between(model, 0.0, cut)
    lower = _sections_between(model, cut, total)
    lower[0] = lower[0].model_copy(update={"bha": True})
    no_bit_mass = model.bit.model_copy(update={"mass": 0.0, "inertia": 0.0})
    string = model.model_copy(update={
        "name": f"{model.name}-virtual-string", "sections": upper, "bit": no_bit_mass,
        "lumped": [lp for lp in model.lumped if lp.at < cut - 1e-9],
        "stabilisers": [st for st in model.stabilisers if st.at < cut - 1e-9],
        "cut_position": None,
        # its lower end is the cut, laterally free (the BHA, not the hole, continues it)
        "well": model.well.model_copy(update={"lateral_bottom": "free"})})
    specimen = model.model_copy(update={
        "name": f"{model.name}-specimen", "sections": lower,
        "lumped": [lp.model_copy(update={"at": lp.at - cut}) for lp in model.lumped
                   if lp.at >= cut - 1e-9],
        "stabilisers": [st.model_copy(update={"at": st.at - cut}) for st in model.stabilisers
                        if st.at >= cut - 1e-9],
        "top_drive": TopDrive(kind="constant_speed"), "cut_position": None,
        # on the stand the BHA is straight: in a surveyed hole at the inclination of the
        # hole around it, gravity along it as in the well (its wall is the stand's)
        "well": _straight_well(model)})
    return (ModelDescription.model_validate(string.model_dump()),
            ModelDescription.model_validate(specimen.model_dump()))


def _straight_well(model: ModelDescription):
    """The well of the specimen below the cut: the model's own in a straight hole; in a
    surveyed one a straight hole of the mean inclination between the cut and the bit
    (at most horizontal)."""
    well = model.well
    if well.survey is None:
        return well
    depths = np.linspace(model.cut, model.total_length, 9)
    inclination, _ = cached_survey(well.survey).inclination_azimuth_at(depths)
    return well.model_copy(update={"survey": None,
                                   "inclination": float(min(inclination.mean(), np.pi / 2))})


def hardware_model(specimen: ModelDescription, stand: TestStand,
                   mismatch=None) -> ModelDescription:
    """Actuator inertia (and the axial and lateral moving masses) at the top, the stand
    coupling as a spring (shear and bending laterally), then the specimen.

    ``mismatch`` (relative deviations, :class:`hilmpc.config.schema.Mismatch`) turns the
    nominal stand into the "true" one of the emulator.
    """
    def scale(field: str) -> float:
        return 1.0 + (getattr(mismatch, field) if mismatch else 0.0)

    cp = stand.coupling
    coupling = SpringSection(
        kind="spring", name="stand coupling", length=COUPLING_LENGTH,
        torsional_stiffness=cp.torsional_stiffness * scale("coupling_stiffness"),
        torsional_damping=cp.torsional_damping * scale("coupling_damping"),
        **({} if cp.axial_stiffness is None else {
            "axial_stiffness": cp.axial_stiffness * scale("coupling_axial_stiffness"),
            "axial_damping": cp.axial_damping * scale("coupling_axial_damping")}),
        **({} if cp.lateral_stiffness is None else {
            "lateral_stiffness": cp.lateral_stiffness * scale("coupling_lateral_stiffness"),
            "lateral_damping": cp.lateral_damping * scale("coupling_lateral_damping"),
            "bending_stiffness": (cp.bending_stiffness or 0.0)
            * scale("coupling_bending_stiffness"),
            "bending_damping": cp.bending_damping}))
    shifted = [s.model_copy(update={"bha": i == 0}) for i, s in enumerate(specimen.sections)]
    mass = (stand.actuator.mass or 0.0) * scale("actuator_mass")
    lateral = stand.actuator.lateral_mass
    lumped = [Lumped(name="actuator", at=0.0,
                     inertia=stand.actuator.inertia * scale("actuator_inertia"), mass=mass,
                     lateral_mass=None if lateral is None else
                     lateral * scale("actuator_lateral_mass"),
                     tilt_inertia=(stand.actuator.tilt_inertia or 0.0)
                     * scale("actuator_tilt_inertia"))]
    lumped += [lp.model_copy(update={"at": lp.at + COUPLING_LENGTH}) for lp in specimen.lumped]
    stabs = [Stabiliser(**{**st.model_dump(), "at": st.at + COUPLING_LENGTH})
             for st in specimen.stabilisers]
    doc = specimen.model_copy(update={
        "name": f"{specimen.name}-on-{stand.name}", "sections": [coupling, *shifted],
        "lumped": lumped, "stabilisers": stabs, "cut_position": COUPLING_LENGTH})
    return ModelDescription.model_validate(doc.model_dump())

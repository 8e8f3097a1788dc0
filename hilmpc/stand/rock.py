"""The rock on the stand and the controller's belief of it are two different things.

The scenario describes the rock the stand drills: the model's ``bit.friction`` law, or
the ``[formation]`` layers. ``hil.rock_mismatch`` scales every law parameter of that
description (relative, like the stand's ``hil.mismatch``):

    mu_s,true = (1 + m_s) mu_s,   mu_c,true = (1 + m_c) mu_c,   gamma_true = (1 + m_g) gamma.

The emulated stand and the all-software reference drill the true rock
(:func:`true_rock`). The predictive controller's copy of the hardware starts from its
prior (:func:`believed_rock`: ``hil.rock_prior``, default the described bit law) and
knows no formation; it learns the law online (:mod:`hilmpc.control.rock_identification`).
"""

from __future__ import annotations

from hilmpc.config.schema import FallingFriction, RockMismatch, Scenario


def true_rock(scenario: Scenario) -> Scenario:
    """A copy of ``scenario`` whose bit law and formation layers are the true rock's."""
    hil = scenario.hil
    m = hil.rock_mismatch if hil is not None else RockMismatch()
    if m == RockMismatch():
        return scenario
    sc = scenario.model_copy(deep=True)
    sc.model.bit.friction = m.apply(sc.model.bit.friction)
    if sc.formation is not None:
        for layer in sc.formation.layers:
            layer.friction = m.apply(layer.friction)
    return sc


def prior_friction(scenario: Scenario) -> FallingFriction:
    """The controller's prior of the bit law: ``hil.rock_prior`` or the model's law."""
    hil = scenario.hil
    prior = hil.rock_prior if hil is not None else None
    return prior if prior is not None else scenario.model.bit.friction


def believed_rock(scenario: Scenario) -> Scenario:
    """A copy of ``scenario`` with the controller's prior as the bit law (no formation:
    the controller is not told of one)."""
    prior = prior_friction(scenario)
    if prior is scenario.model.bit.friction and scenario.formation is None:
        return scenario
    sc = scenario.model_copy(deep=True)
    sc.model.bit.friction = prior.model_copy()
    sc.formation = None
    return sc

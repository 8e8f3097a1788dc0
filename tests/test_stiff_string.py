"""The stiff string's static state in a surveyed hole (hilmpc.well.
stiff_string) against closed forms and the soft string."""

import math

import numpy as np
import pytest

from hilmpc.config.loader import load_model
from hilmpc.config.survey import checked_survey, read_survey
from hilmpc.drag.stiff_string import stiff_string
from hilmpc.drag.torque_drag import OPERATIONS, StringLoads, torque_drag
from tests.conftest import ROOT

MODEL = ROOT / "models/reference_string.toml"


def test_a_straight_string_forced_into_an_arc():
    """Weightless, untensioned, pinned at both ends in a hole too wide to touch: the
    string stays straight, so its offset from an arc of curvature kappa is the chord's,
    kappa s (L - s) / 2 towards the centre of the bend (the hole's curvature forcing the
    beam; exact for the cubic elements), nothing across the plane."""
    model = load_model(MODEL, {"gravity": 0.0, "well.lateral_top": "pinned",
                               "well.hole_diameter": "10 m"})
    rate = math.radians(1.0) / 30.0  # 1 deg/30 m, building towards north
    md = np.arange(0.0, 201.0, 10.0)
    st = stiff_string(checked_survey(None, md, rate * md, np.zeros(md.size)), model, 200.0,
                      "rotate_off_bottom")
    chord = rate * st.md * (200.0 - st.md) / 2
    np.testing.assert_allclose(st.offset[:, 0], chord, rtol=0, atol=1e-9 * chord.max())
    assert np.abs(st.offset[:, 1]).max() < 1e-12
    assert st.normal.max() == 0.0 and abs(st.hook_load) < 1e-9
    # straight: no bending moment (EI kappa = 0.73 kN m would be the arc's)
    assert np.abs(st.bending_moment).max() < 1e-6


def test_a_straight_inclined_hole_against_the_soft_string():
    """30 deg from the surface: the soft string's closed forms (hook load
    w L (cos I +- mu sin I), torque mu r w sin I L) hold for the stiff string within 1 %
    and 3 %: its supports at the rig (fixed) and at the bit (pinned) carry the lateral
    weight of the spans before the first contacts (the stiff collars' most), which the
    wall does not, so it has less normal force and less torque."""
    model = load_model(MODEL)
    md = np.array([0.0, 1000.0, 2000.0])
    well = checked_survey(None, md, np.radians([30.0] * 3), np.zeros(3))
    string = StringLoads.from_model(model)
    for op in ("trip_out", "trip_in", "rotate_off_bottom"):
        stiff = stiff_string(well, model, 2000.0, op, mu_cased=0.25, mu_open=0.25)
        soft = torque_drag(well, string, 2000.0, op, mu_cased=0.25, mu_open=0.25)
        assert stiff.hook_load == pytest.approx(soft.hook_load, rel=0.01), op
        if op == "rotate_off_bottom":
            assert stiff.hook_load == pytest.approx(soft.hook_load, rel=1e-12)
            assert 0.97 * soft.surface_torque <= stiff.surface_torque < soft.surface_torque


def test_the_stiff_string_on_the_j_well_agrees_with_the_soft_string():
    """The J-well of 3 deg/30 m; measured: hook loads within 0.45 %, torques 2.0 % (off bottom)
    and 1.1 % (on bottom) lower, for the reason of the straight hole. Converged in the
    element: 10 m and 5 m within 0.5 %."""
    model = load_model(MODEL)
    well = read_survey(ROOT / "models/wells/j_well.csv")
    string = StringLoads.from_model(model)
    kw = {"mu_cased": 0.2, "mu_open": 0.3, "shoe": 1000.0, "wob": 1e5,
          "torque_on_bit": 5e3}
    for op in OPERATIONS:
        stiff = stiff_string(well, model, 2500.0, op, **kw)
        soft = torque_drag(well, string, 2500.0, op, **kw)
        assert stiff.hook_load == pytest.approx(soft.hook_load, rel=0.01), op
        assert stiff.surface_torque == pytest.approx(soft.surface_torque, rel=0.03, abs=1.0)
        assert stiff.iterations < 20
    # along the build (600-1050 m MD) the string follows the hole: M = EI kappa (5" pipe,
    # 3 deg/30 m: 2.18 kN m); along the 45 deg hold it is straight
    st = stiff_string(well, model, 2500.0, "rotate_off_bottom", **kw)
    moment = np.hypot(*st.bending_moment.T)
    ei = math.pi / 64 * (0.127**4 - 0.1086**4) * 210e9
    build = (st.element_md > 700) & (st.element_md < 1000)
    hold = (st.element_md > 1100) & (st.element_md < 2400)
    np.testing.assert_allclose(moment[build], ei * math.radians(3) / 30, rtol=1e-4)
    assert moment[hold].max() < 1e-3 * ei * math.radians(3) / 30
    coarse = stiff_string(well, model, 2500.0, "trip_out", element_length=10.0, **kw)
    fine = stiff_string(well, model, 2500.0, "trip_out", **kw)
    assert coarse.hook_load == pytest.approx(fine.hook_load, rel=0.005)


def test_a_state_not_found_is_reported(monkeypatch):
    """Where Newton's method does not reach the static state (here: allowed one step),
    the torque_drag scenario reports the reason per operation instead of a figure."""
    import hilmpc.drag.stiff_string as ss
    from hilmpc.config.loader import load_scenario
    from hilmpc.drag.study import DragCase, stiff_states, stiff_summary

    monkeypatch.setattr(ss, "NEWTON_STEPS", 1)
    sc = load_scenario(ROOT / "scenarios/j_well_torque_drag.toml")
    well = read_survey(sc.torque_drag.survey)
    case = DragCase(2500.0, 0.2, 0.3, 1000.0, 1e5, 5e3)
    soft = {op: torque_drag(well, StringLoads.from_model(sc.model), 2500.0, op)
            for op in OPERATIONS}
    out = stiff_summary(stiff_states(well, sc, case, soft), soft)
    for op in OPERATIONS:
        assert "did not converge in 1 Newton steps" in out[op]["not_found"], op
        assert "compressed by up to" in out[op]["not_found"]

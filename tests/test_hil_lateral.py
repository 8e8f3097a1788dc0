"""The lateral HIL channel: force and bending moment per lateral plane at the cut.

What is covered: the ideal coupling reproduces the all-software reference's lateral
displacement at the actuator position (the cut); the uncompensated stand and the
predictive coupling over 20 ms run stable, and the predictive one, with the rock load
cell's bending moments held in its model, reaches the issue's figure (J2 <= 10 %) through
the 89 deg shock; the load cell's readings reach the model, a bad one does not."""

import numpy as np
import pytest

from hilmpc.config.phases import hil_phases
from hilmpc.hil.cosim import run_reference
from hilmpc.hil.fidelity import fidelity
from hilmpc.hil.runner import run_mode
from hilmpc.runner import load
from hilmpc.stand.channels import interface_dofs
from tests.conftest import ROOT

# the generated C step is built (the loop's controller, a project, a harness)
pytestmark = pytest.mark.compiler

SHORT = {"simulation.duration": 2.5, "simulation.analysis_start": 1.5}


@pytest.fixture(scope="module")
def lateral():
    sc, _ = load(ROOT / "scenarios/hil_lateral_phases.toml", SHORT)
    return sc, dict(hil_phases(sc)), run_reference(sc)


def test_channels():
    sc, _ = load(ROOT / "scenarios/hil_lateral_phases.toml", SHORT)
    assert interface_dofs(sc) == ("theta", "y", "ty", "z", "tz")


def test_ideal_coupling_reproduces_the_lateral_reference(lateral):
    """Global J2 of the lateral displacement vector at the cut (the 89 deg shock at 1 s)
    below 1 % (measured 4e-4), bit speed below 1 %, against the reference at the
    coupling's own step T_c (as in test_hil.py)."""
    sc, phases, ref = lateral
    res = run_mode(phases["1_ideal"])
    f = fidelity(res, run_reference(sc, substeps=1), 1.5)
    assert res.stable
    assert f["whole_run"]["lateral_cut"]["J2_vector"] < 0.01
    assert f["global"]["bit_speed"]["J2"] < 0.01
    assert np.abs(ref.signals["y_cut"]).max() > 1e-4  # there is a lateral response


def test_naive_and_predictive_lateral_couplings_run_stable(lateral):
    """Both stable; the predictive coupling over 20 ms follows the lateral displacement at
    the cut through the shock within J2 10 % (the issue's figure; measured 0.027 over
    0-2.45 s, the uncompensated stand without delay 0.35, the predictive without the load
    cell 0.32)."""
    sc, phases, ref = lateral
    from hilmpc.controller.predictive import PredictiveController

    j2, box = {}, {}

    def factory(*args):
        box["ctl"] = PredictiveController(*args)
        return box["ctl"]

    for name in ("2_stand_elasticity", "4_predictive"):
        s = phases[name].model_copy(deep=True)
        s.hil.estimator = "kalman"
        res = run_mode(s, controller_factory=factory)
        f = fidelity(res, ref, 1.5)
        assert res.stable, name
        assert not res.info["safe_mode"], name
        j2[name] = f["global"]["lateral_cut"]["J2_vector"]
    assert j2["4_predictive"] <= 0.10
    assert j2["4_predictive"] < 0.5 * j2["2_stand_elasticity"]
    # the load cell's readings are the model's bit moments; a non-finite one is rejected
    ctl = box["ctl"]
    assert ctl.held == ("bit_ty", "bit_tz") and ctl.rock_signals == ("torque_bit", "wob")
    design, Tc = ctl.design, ctl.design.Tc
    nx, held = design.o3.x.size, design.nominal.i_held
    t = len(ctl.status) * Tc  # the next period
    x, _ = ctl.estimate(nx)
    efforts, speeds = design.nominal.output(x)[:5], design.nominal.output(x)[5:]
    rock = [2000.0, s.operation.weight_on_bit]  # torque and weight on bit
    ctl.step(t, t - 0.01, efforts, speeds, [120.0, -80.0, *rock])
    assert np.array_equal(ctl.estimate(nx)[0][held], [120.0, -80.0])
    with pytest.raises(ValueError, match="readings"):  # the load cell's four, not two
        ctl.step(t + Tc, t + Tc - 0.01, efforts, speeds, [120.0, -80.0])
    faults = ctl.faults
    ctl.step(t + Tc, t + Tc - 0.01, efforts, speeds, [np.nan, 5.0, *rock])
    assert ctl.faults == faults + 1
    # the last good reading stays (the filter moves it by 1e-6 N*m per period at most)
    np.testing.assert_allclose(ctl.estimate(nx)[0][held], [120.0, -80.0], atol=1e-3)


def test_in_an_inclined_hole_the_split_starts_from_the_string_on_the_wall():
    """At 1 deg the string lies on the low side (hilmpc.sim.wall_static). The cut's static
    efforts come from the whole string's static state, not from the specimen as a free
    rigid body (which put 807 N across the cut and left the specimen's lateral state at
    zero: the ideal coupling was 38 % from the reference, every stand phase diverged at
    0.14 s); for torsion the two agree. The stand starts where the reference does, and
    the predictive coupling over 20 ms runs stable and follows the lateral displacement
    at the cut (measured over 6 s: bit 1.28 %, lateral J2 0.059 over the first cycle and
    the whole run, where the vertical hole's neutral side gives 0.13-0.25)."""
    from hilmpc.stand.emulator import interface_preload

    sc, _ = load(ROOT / "scenarios/hil_lateral_phases.toml",
                 {"simulation.duration": 1.5, "simulation.analysis_start": 1.0,
                  "model.well.inclination": "1 deg"})
    torsion_only, _ = load(ROOT / "scenarios/hil_phases.toml")
    assert interface_preload(sc)[0] == pytest.approx(interface_preload(torsion_only)[0],
                                                     rel=1e-9)
    ref = run_reference(sc)
    phases = dict(hil_phases(sc))
    res = run_mode(phases["4_predictive"])
    f = fidelity(res, ref, 1.0)
    assert res.stable and not res.info["safe_mode"]
    start = np.hypot(res.signals["interface_lateral_y"][0] - ref.signals["y_cut"][0],
                     res.signals["interface_lateral_z"][0] - ref.signals["z_cut"][0])
    assert start < 5e-5  # on the wall with the reference (25.4 mm below the axis)
    assert ref.signals["z_cut"][0] < -0.025
    assert f["whole_run"]["lateral_cut"]["J2_vector"] <= 0.10
    assert f["global"]["bit_speed"]["J2"] <= 0.03


@pytest.mark.slow
def test_the_five_channel_run_writes_its_files(tmp_path):
    """`hilmpc run` of the lateral phases writes every channel's time series with its unit
    in the column's name, as CSV and as .mat (struct fields past MATLAB's old 31
    characters: software_cut_lateral_speed_y_m_s)."""
    import scipy.io

    from hilmpc.cli import main

    out = tmp_path / "lat"
    assert main(["run", "hil_lateral_phases", "--out", str(out), "--quiet", "--set",
                 "simulation.duration=0.4", "--set", "simulation.analysis_start=0.2"]) == 0
    header = (out / "timeseries_4_predictive.csv").read_text().splitlines()[0].split(",")
    assert {"interface_tilt_rate_y_rad_s", "software_cut_lateral_speed_y_m_s",
            "interface_moment_z_Nm", "bit_speed_rad_s"} <= set(header)
    mat = scipy.io.loadmat(out / "timeseries.mat")
    assert set(header) == set(mat["phase_4_predictive"].dtype.names)
    assert "bit_speed_rad_s" in mat["reference"].dtype.names

"""Stick-slip metrics on signals whose features are known by construction."""

import numpy as np
import pytest

from hilmpc.analysis.stick_slip import stick_slip_metrics


def synthetic(period=2.0, stick=0.5, peak=15.0, t_end=40.0, dt=1e-3, jitter=0.0):
    """Bit speed: zero for ``stick`` s, then a half sine of ``peak`` for the rest of a cycle."""
    t = np.arange(0, t_end, dt)
    w = np.zeros_like(t)
    rng = np.random.default_rng(0)
    t0 = 0.0
    while t0 < t_end:
        p = period * (1 + jitter * rng.uniform(-1, 1))
        slip = (t >= t0 + stick) & (t < t0 + p)
        w[slip] = peak * np.sin(np.pi * (t[slip] - t0 - stick) / (p - stick))
        t0 += p
    return t, w, (w == 0).astype(float)


def test_known_features():
    t, w, s = synthetic()
    m = stick_slip_metrics(t, w, 5000 + 0 * w, s, start=10.0)
    assert m["period_s"] == pytest.approx(2.0, rel=1e-3)
    assert m["stick_time_fraction"] == pytest.approx(0.25, abs=2e-3)
    mean = 15.0 * 2 / np.pi * 0.75  # mean of the half sine over the slip share
    assert m["bit_speed_mean_rad_s"] == pytest.approx(mean, rel=2e-3)
    assert m["severity"] == pytest.approx(15.0 / (2 * mean), rel=2e-3)
    assert m["limit_cycle"] and m["periodic"]
    assert m["state"] == "stick-slip"


def test_chatter_while_coming_to_rest_is_one_cycle():
    t, w, s = synthetic()
    # a 5 ms re-stick inside each stick phase (the bit rattles as it comes to rest)
    for k in range(20):
        i = (t > 2 * k + 0.1) & (t < 2 * k + 0.105)
        w[i] = 0.3
        s[i] = 0.0
    m = stick_slip_metrics(t, w, w, s, start=10.0)
    assert m["period_s"] == pytest.approx(2.0, rel=1e-3)


def test_irregular_cycles_are_not_periodic():
    t, w, s = synthetic(jitter=0.2)
    m = stick_slip_metrics(t, w, w, s, start=10.0)
    assert not m["periodic"]


def test_steady_rotation():
    t = np.arange(0, 10, 1e-3)
    w = 6.0 + 0.01 * np.sin(3 * t)
    m = stick_slip_metrics(t, w, w, np.zeros_like(t), start=2.0)
    assert m["state"] == "steady"
    assert not m["limit_cycle"]
    assert m["period_s"] is None
    assert m["severity"] == pytest.approx(0.01 / 6.0, rel=1e-2)


def test_hil_plot_titles_state_the_fidelity():
    """Each run's title in hil.png states its bit-speed J2 and stick-slip
    errors (in %), and says nothing it does not have."""
    from hilmpc.hil.runner import _fidelity_label

    fid = {"global": {"bit_speed": {"J2": 0.0059}},
           "features": {"period_s_relative_error": -0.012, "severity_relative_error": 0.003}}
    assert _fidelity_label(fid) == "\nJ2 bit speed 0.59 %, period -1.2 %, severity +0.3 %"
    assert _fidelity_label({"global": {"bit_speed": {"J2": 0.5}}, "features": {}}) == \
        "\nJ2 bit speed 50.00 %"
    assert _fidelity_label(None) == ""


def test_the_start_chooses_the_stick_slip_cycle():
    """`stick_slip` (1000 m, 100 kN, 60 rpm) from the steady rotation settles
    on a cycle near the second torsional mode (period x f1 near f1 / f2 = 0.33, 0.516 s),
    from rest on one of the first mode (period x f1 above 1: 2.06 s); the run from rest
    starts with the string at rest below the constant-speed rig."""
    from hilmpc.analysis.stick_slip import stick_slip_metrics
    from hilmpc.config.loader import load_scenario
    from hilmpc.runner import torsional_mode_metrics
    from hilmpc.sim.simulate import simulate
    from tests.conftest import ROOT

    out = {}
    for start in ("steady_rotation", "from_rest"):
        sc = load_scenario(ROOT / "scenarios/stick_slip.toml",
                           {"simulation.model": "m1", "simulation.initial_state": start,
                            "outputs.animation": False})
        res = simulate(sc)
        s = res.signals
        ss = stick_slip_metrics(res.t, s["omega_bit"], s["torque_bit"], s["stick"],
                                sc.simulation.analysis_start)
        out[start] = torsional_mode_metrics(sc.model, ss["period_s"])
        if start == "from_rest":
            w = sc.operation.rig_speed
            assert abs(s["omega_bit"][0]) < 1e-3 * w and abs(s["omega_cut"][0]) < 0.01 * w
            assert s["omega_rig"][0] == pytest.approx(w)
    ratio = out["steady_rotation"]["f1_torsion_hz"] / out["steady_rotation"]["f2_torsion_hz"]
    assert out["steady_rotation"]["period_times_f1"] == pytest.approx(ratio, rel=0.1)
    assert out["from_rest"]["period_times_f1"] > 1.0


def test_a_run_restarts_from_the_state_another_ended_in(tmp_path, capsys):
    """`hilmpc run` writes its final state (final_state.npz); a run started
    from it goes on exactly as the uninterrupted run (2 s + 2 s against 4 s, M1 torsion:
    every signal equal to 1e-9), and a state of another structure is refused in one line
    naming what differs."""
    import numpy as np

    from hilmpc.cli import main
    from hilmpc.config.loader import load_scenario
    from hilmpc.sim.simulate import simulate
    from tests.conftest import ROOT

    base = {"simulation.model": "m1", "simulation.analysis_start": 0.5,
            "outputs.animation": False}
    s = str(ROOT / "scenarios/stick_slip.toml")
    assert main(["run", s, "--out", str(tmp_path / "a"), "--quiet", "--set",
                 "simulation.duration=2", "--set", "simulation.model=m1", "--set",
                 "simulation.analysis_start=0.5", "--set", "outputs.animation=false"]) == 0
    state = tmp_path / "a" / "final_state.npz"
    whole = simulate(load_scenario(s, {**base, "simulation.duration": 4.0}))
    second = simulate(load_scenario(s, {**base, "simulation.duration": 2.0,
                                        "simulation.initial_state": str(state)}))
    n = len(second.t)
    for key, v in second.signals.items():
        np.testing.assert_allclose(v, whole.signals[key][-n:], rtol=1e-9, atol=1e-9,
                                   err_msg=key)
    capsys.readouterr()
    assert main(["run", s, "--out", str(tmp_path / "b"), "--quiet", "--set",
                 f"simulation.initial_state={state}", "--set", "simulation.duration=1",
                 "--set", "simulation.analysis_start=0.5"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "final_state.npz" in err
    assert "another structure" in err and "model m1 (this run: m0)" in err
    assert not (tmp_path / "b").exists()

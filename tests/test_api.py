"""The public API (``import hilmpc``): the verbs take the same path as the command line and
give the same figures; results carry one signal vocabulary with units."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import hilmpc
from hilmpc.cli import main
from hilmpc.signals import vocabulary

SHORT = {"simulation__duration": "3 s", "simulation__analysis_start": "1.5 s"}


def test_the_package_loads_the_api_only_when_used():
    code = ("import sys, hilmpc; assert 'casadi' not in sys.modules\n"
            "hilmpc.load_scenario; assert 'hilmpc.api' in sys.modules\n"
            "assert set(hilmpc.__all__) <= set(dir(hilmpc))")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_no_module_shadows_a_name_of_the_api():
    """``hilmpc.sweep`` is the API's function even after every module is imported (a
    module hilmpc/sweep.py would take its place as an attribute of the package)."""
    import importlib
    import pkgutil

    modules = {m.name.split(".")[1] for m in pkgutil.iter_modules(hilmpc.__path__,
                                                                  "hilmpc.")}
    assert not modules & set(hilmpc._API)
    for m in pkgutil.walk_packages(hilmpc.__path__, "hilmpc."):
        importlib.import_module(m.name)
    assert all(callable(getattr(hilmpc, name)) for name in hilmpc._API)


def test_load_scenario_by_name_with_overrides_and_errors(tmp_path):
    sc = hilmpc.load_scenario("stick_slip", operation__weight_on_bit="120 kN")
    assert sc.operation.weight_on_bit == pytest.approx(120e3)
    again = hilmpc.load_scenario(sc, **{"operation.rig_speed": "80 rpm"})
    assert again.operation.rig_speed == pytest.approx(80 * 2 * np.pi / 60)
    assert sc.operation.rig_speed == pytest.approx(2 * np.pi)  # the original untouched
    with pytest.raises(hilmpc.InputError, match="stick_slip.toml.*no_such_key"):
        hilmpc.load_scenario("stick_slip", operation__no_such_key=1)
    with pytest.raises(hilmpc.InputError, match="hil_phases.*phase"):
        hilmpc.run_hil("hil_phases", phase="5_none")
    with pytest.raises(hilmpc.InputError, match="kind"):
        hilmpc.simulate("hil_phases")


def test_simulate_gives_the_cli_s_metrics_in_one_vocabulary(tmp_path):
    res = hilmpc.simulate("stick_slip", **SHORT)
    out = tmp_path / "cli"
    assert main(["run", "stick_slip", "--out", str(out), "--set",
                 "simulation.duration=3", "--set", "simulation.analysis_start=1.5"]) == 0
    cli = json.loads((out / "metrics.json").read_text())["stick_slip"]
    for key in ("period_s", "severity", "stick_time_fraction", "f1_torsion_hz"):
        assert res.metrics["stick_slip"][key] == cli[key]
    names = {s.name for s in vocabulary()}
    assert {"bit_speed", "bit_torque", "wob", "rig_speed"} <= set(res.signals) <= names
    assert res.units["bit_speed"] == "rad/s" and res.units["bit_torque"] == "N*m"
    np.testing.assert_array_equal(res.signals["bit_speed"], res.raw.signals["omega_bit"])
    frame = res.to_dataframe()
    assert frame.attrs["units"]["wob"] == "N" and len(frame) == len(res.t)
    figures = res.plot()
    assert figures and all(f.get_label() for f in figures)
    saved = res.save(tmp_path / "api")
    assert {"metrics.json", "timeseries.csv", "scenario.resolved.toml",
            "stick_slip.png"} <= {p.name for p in saved.iterdir()}
    header = (saved / "timeseries.csv").read_text().splitlines()[0]
    assert "bit_speed_rad_s" in header and "bit_torque_Nm" in header


def test_save_never_deletes_a_user_s_file(tmp_path):
    res = hilmpc.simulate("stick_slip", **SHORT)
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    with pytest.raises(hilmpc.InputError):
        res.save(mine)
    assert (mine / "notes.txt").read_text() == "keep"


def test_modes_well_path_and_torque_drag_agree_with_the_cli(capsys):
    f = hilmpc.modes("reference_string", count=2)
    # the two-section closed form of the reference string gives 0.66 Hz (docs/physics.md)
    assert f["torsion"][0] == pytest.approx(0.66, abs=0.005)
    well = hilmpc.well_path("models/wells/j_well.csv")
    assert well.md[-1] == pytest.approx(2500.0)
    profiles = hilmpc.torque_drag("models/wells/j_well.csv", "j_well_string")
    assert main(["drag", "models/wells/j_well.csv", "models/j_well_string.toml",
                 "--json"]) == 0
    cli = json.loads(capsys.readouterr().out)
    for op, p in profiles.items():
        assert p.hook_load / 1e3 == pytest.approx(cli["hook_load_kN"][op], rel=1e-12)


@pytest.mark.compiler
def test_run_hil_picks_the_predictive_phase_and_judges_it(tmp_path):
    hil = hilmpc.run_hil("hil_phases", reference=True, **SHORT)
    assert hil.metrics["phase"] == "4_predictive" and hil.metrics["stable"]
    assert hil.metrics["global"]["bit_speed"]["J2"] < 0.03
    assert hil.reference.kind == "reference" and "bit_speed" in hil.reference.signals
    [fig] = hil.plot()
    assert fig.get_label() == "hil"


def test_every_signal_has_its_unit():
    from hilmpc.signals import column, unit_of

    expected = {"bit_speed": "rad/s", "interface_speed": "rad/s", "interface_torque": "N*m",
                "interface_axial_speed": "m/s", "software_cut_axial_speed": "m/s",
                "interface_force": "N", "interface_lateral_force_y": "N",
                "interface_lateral_speed_z": "m/s", "interface_moment_y": "N*m",
                "interface_tilt_rate_y": "rad/s", "software_cut_tilt_rate_z": "rad/s",
                "actuator_torque": "N*m", "actuator_moment_y": "N*m", "actuator_speed": "rad/s",
                "interface_lateral_y": "m", "contact_force_max": "N", "wob": "N",
                "stick": "1", "identified_static_friction": "1", "identified_decay": "1",
                "bit_axial_speed": "m/s", "cut_tilt_rate_y": "rad/s", "hook_load": "N"}
    assert {n: unit_of(n) for n in expected} == expected
    assert column("interface_tilt_rate_y") == "interface_tilt_rate_y_rad_s"


def test_a_directory_named_like_a_scenario_does_not_hide_it(tmp_path, monkeypatch):
    """A result directory called ``hil_phases`` in the working directory (hilmpc run
    hil_phases --out hil_phases) leaves ``hilmpc bench hil_phases`` the shipped scenario."""
    from hilmpc.shipped import resolve

    (tmp_path / "hil_phases").mkdir()
    (tmp_path / "mine.toml").write_text("name = 'x'\n")
    monkeypatch.chdir(tmp_path)
    assert resolve("hil_phases").endswith("scenarios/hil_phases.toml")
    assert resolve("mine.toml") == "mine.toml"  # a file of the user's is taken as it is

"""End-to-end: `hilmpc run`, `sweep` (processes and a local Dask cluster), `modes`, `reduce`."""

import json

import numpy as np
import pytest
import scipy.io

from hilmpc.cli import main
from hilmpc.config.loader import load_scenario
from hilmpc.errors import NumericalFailure
from tests.conftest import ROOT, run_cli

SHORT = ["--set", "simulation.duration=6", "--set", "simulation.analysis_start=3",
         "--set", "outputs.field_interval=0.05"]


@pytest.mark.slow
def test_run_writes_a_complete_directory(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", str(ROOT / "scenarios/stick_slip.toml"), "--out", str(out),
                 "--model", "m1", "--quiet", *SHORT]) == 0
    assert "results in" in capsys.readouterr().out
    for name in ("metrics.json", "timeseries.csv", "timeseries.mat", "scenario.resolved.toml",
                 "stick_slip.png", "twist.gif", "reduction_admittance.png"):
        assert (out / name).is_file(), name
    m = json.loads((out / "metrics.json").read_text())
    ss = m["stick_slip"]
    for key in ("severity", "stick_time_fraction", "period_s", "bit_torque_mean_Nm",
                "bit_torque_peak_Nm", "limit_cycle"):
        assert key in ss
    assert ss["state"] == "stick-slip"
    # The string's first two torsional modes beside the cycle (the two-section
    # closed form, docs/physics.md; the bit's own inertia moves them by < 0.5 %) and the
    # period in units of the first mode's
    from hilmpc.physics.closed_forms import two_section_clamped_free
    from hilmpc.physics.sections import polar_moment, torsional_wave_speed

    sc = load_scenario(ROOT / "scenarios/stick_slip.toml")
    pipe, collar = sc.model.sections
    f = two_section_clamped_free(pipe.length, polar_moment(pipe.outer_diameter,
                                                           pipe.inner_diameter),
                                 collar.length, polar_moment(collar.outer_diameter,
                                                             collar.inner_diameter),
                                 torsional_wave_speed(sc.model.material_of(pipe)), count=2)
    assert [ss["f1_torsion_hz"], ss["f2_torsion_hz"]] == pytest.approx(f, rel=5e-3)
    assert ss["period_s"] is None and ss["period_times_f1"] is None  # 6 s: no cycle yet
    from hilmpc.runner import torsional_mode_metrics

    assert torsional_mode_metrics(sc.model, 0.516)["period_times_f1"] == pytest.approx(
        0.516 * f[0], rel=5e-3)  # the 60 s run's cycle: 0.34, near f1 / f2 (the 2nd mode)
    assert m["reduction"]["frequencies"]["torsion"]["max_abs_relative_error"] < 0.01
    csv = np.loadtxt(out / "timeseries.csv", delimiter=",", skiprows=1)
    assert csv.shape == (6000, 14)  # t, nine signals, axial cut force and speed, hook, rig
    mat = scipy.io.loadmat(out / "timeseries.mat")
    np.testing.assert_allclose(mat["bit_speed_rad_s"].ravel(), csv[:, 3])
    assert mat["twist_rad"].shape[1] == mat["node_x_m"].size
    assert not list(tmp_path.glob(".run.partial-*"))


@pytest.mark.slow
def test_resolved_scenario_reproduces_the_run(tmp_path):
    """The written scenario.resolved.toml is self-contained and gives identical results."""
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["run", str(ROOT / "scenarios/stick_slip.toml"), "--out", str(a), "--quiet",
                 "--model", "m1", *SHORT]) == 0
    assert main(["run", str(a / "scenario.resolved.toml"), "--out", str(b), "--quiet"]) == 0
    ta = np.loadtxt(a / "timeseries.csv", delimiter=",", skiprows=1)
    tb = np.loadtxt(b / "timeseries.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(ta, tb)


def test_failed_run_leaves_no_directory(tmp_path, monkeypatch):
    import hilmpc.runner as runner

    def boom(*args, **kwargs):
        raise NumericalFailure("simulation state became non-finite")

    monkeypatch.setattr(runner, "simulate", boom)
    out = tmp_path / "run"
    assert main(["run", str(ROOT / "scenarios/stick_slip.toml"), "--out", str(out),
                 "--quiet", "--model", "m1", *SHORT]) == 3
    assert not out.exists()
    assert not list(tmp_path.iterdir())


@pytest.mark.slow
def test_rerun_replaces_only_what_hilmpc_wrote(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["run", str(ROOT / "scenarios/stick_slip.toml"), "--out", str(out), "--quiet",
            "--model", "m1", *SHORT]
    assert main(args) == 0
    first = (out / "metrics.json").stat().st_mtime_ns
    assert main(args) == 0  # its own result: replaced
    assert (out / "metrics.json").stat().st_mtime_ns != first
    (out / "notes.txt").write_text("mine")  # a user's file inside the result: refused
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "notes.txt" in err and "is not a hilmpc output" in err
    assert (out / "notes.txt").read_text() == "mine" and (out / "metrics.json").exists()
    (out / "notes.txt").unlink()
    (out / "user").mkdir()  # the user's folder in an output is carried over
    (out / "user" / "io.c").write_text("/* mine */")
    assert main(args) == 0
    assert (out / "user" / "io.c").read_text() == "/* mine */"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    # a result of an older version kept no list of its files: never replaced
    (out / ".hilmpc-result").write_text("written by hilmpc\n")
    assert main(args) == 2
    assert "older hilmpc" in capsys.readouterr().err


SWEEP = ["--set", "simulation.duration=6", "--set", "simulation.analysis_start=3",
         "--param", "operation.weight_on_bit=60000:120000:2", "--quiet"]


def test_sweep_local_processes(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert main(["sweep", str(ROOT / "scenarios/stick_slip_length_sweep.toml"), "--out", str(out),
                 "--jobs", "2", *SWEEP]) == 0
    table = (out / "table.csv").read_text().splitlines()
    assert len(table) == 3
    assert table[0].startswith("point,operation.weight_on_bit,severity")
    assert (out / "sweep_metrics.png").is_file() and (out / "sweep_omega_bit.png").is_file()
    assert (out / "points/000/metrics.json").is_file()
    summary = json.loads((out / "sweep.json").read_text())
    assert [row["operation.weight_on_bit"] for row in summary["table"]] == [60000.0, 120000.0]
    capsys.readouterr()


@pytest.mark.slow
def test_sweep_on_a_local_dask_cluster(tmp_path, capsys):
    distributed = pytest.importorskip("distributed")
    out_d, out_p = tmp_path / "dask", tmp_path / "proc"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        assert main(["sweep", str(ROOT / "scenarios/stick_slip_length_sweep.toml"),
                     "--out", str(out_d), "--scheduler", cluster.scheduler_address,
                     *SWEEP]) == 0
    assert main(["sweep", str(ROOT / "scenarios/stick_slip_length_sweep.toml"),
                 "--out", str(out_p), *SWEEP]) == 0
    d = json.loads((out_d / "sweep.json").read_text())
    p = json.loads((out_p / "sweep.json").read_text())
    assert d["executor"].startswith("dask:")
    # the same to rounding across executors: a dask worker runs its BLAS on one thread
    # (distributed sets OMP/OPENBLAS_NUM_THREADS=1), this process on every core, and
    # OpenBLAS sums in another order with another thread count (measured 7e-13)
    for row_d, row_p in zip(d["table"], p["table"], strict=True):
        assert row_d["severity"] == pytest.approx(row_p["severity"], rel=1e-9)
    capsys.readouterr()


def test_two_parameter_sweep_map(tmp_path, capsys):
    out = tmp_path / "map"
    assert main(["sweep", str(ROOT / "scenarios/wob_speed_map.toml"), "--out", str(out),
                 "--quiet", "--set", "simulation.duration=4", "--set",
                 "simulation.analysis_start=2",
                 "--param", "operation.weight_on_bit=50000,150000",
                 "--param", "operation.rig_speed=3,12"]) == 0
    assert (out / "map_severity.png").is_file()
    assert (out / "map_period_times_f1.png").is_file()
    assert len((out / "table.csv").read_text().splitlines()) == 5
    # The shipped map from both starts gives the regime map
    out = tmp_path / "regime"
    assert main(["sweep", str(ROOT / "scenarios/wob_speed_map.toml"), "--out", str(out),
                 "--quiet", "--set", "simulation.duration=4", "--set",
                 "simulation.analysis_start=2",
                 "--param", "operation.weight_on_bit=50000,150000",
                 "--param", "operation.rig_speed=3,12",
                 "--param", "simulation.initial_state=steady_rotation,from_rest"]) == 0
    assert (out / "regime_map.png").is_file()
    assert len((out / "table.csv").read_text().splitlines()) == 9
    capsys.readouterr()


def test_a_sweep_over_two_named_parameters(tmp_path, capsys):
    """Two parameters that are names, not numbers (here the start and the model): the
    metrics against the first, a line per value of the second, and the bit-speed overlay
    of every point (it raised a TypeError in the plot before)."""
    out = tmp_path / "named"
    assert main(["sweep", str(ROOT / "scenarios/stick_slip_length_sweep.toml"), "--out",
                 str(out), "--quiet", "--set", "simulation.duration=4", "--set",
                 "simulation.analysis_start=2",
                 "--param", "simulation.initial_state=steady_rotation,from_rest",
                 "--param", "simulation.model=m0,m1"]) == 0
    assert (out / "sweep_metrics.png").is_file() and (out / "sweep_omega_bit.png").is_file()
    assert len((out / "table.csv").read_text().splitlines()) == 5
    capsys.readouterr()


def test_sweep_without_parameters_is_an_input_error(tmp_path, capsys):
    assert main(["sweep", str(ROOT / "scenarios/stick_slip.toml"), "--out",
                 str(tmp_path / "x")]) == 2
    assert "sweep" in capsys.readouterr().err


def test_modes_json_and_shapes(tmp_path, capsys):
    shapes = tmp_path / "shapes.csv"
    assert main(["modes", str(ROOT / "models/reference_string.toml"), "--json", "--count", "3",
                 "--shapes", str(shapes)]) == 0
    data = json.loads(capsys.readouterr().out)
    assert len(data["torsion_hz"]) == 3 and len(data["axial_hz"]) == 3
    assert data["torsion_hz"][0] == pytest.approx(0.659, abs=0.002)
    lines = shapes.read_text().splitlines()
    assert lines[0].startswith("dof,")
    assert len(lines) == 1 + data["dofs"]


def test_modes_boundary_override(capsys):
    assert main(["modes", str(ROOT / "models/bha_specimen.toml"), "--json", "--count", "1",
                 "--dofs", "torsion", "--bottom", "clamped", "--element-length", "0.5"]) == 0
    data = json.loads(capsys.readouterr().out)
    # clamped-clamped 35 m collar: c / (2 L) = 45.4 Hz
    assert data["torsion_hz"][0] == pytest.approx(3178.3 / 70.0, rel=5e-3)


def test_reduce_report(capsys):
    assert main(["reduce", str(ROOT / "scenarios/stick_slip.toml"), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["frequencies"]["torsion"]["max_abs_relative_error"] < 0.01
    assert rep["interface_admittance"]["relative_l2_error"] < 0.01


def test_console_script_entry_point():
    proc = run_cli("--version")
    assert proc.returncode == 0 and "hilmpc" in proc.stdout


@pytest.mark.compiler
def test_monte_carlo_sweep_is_seeded_and_reproducible(tmp_path, capsys):
    args = ["--set", "simulation.duration=3", "--set", "simulation.analysis_start=1.5",
            "--set", "sweep.samples=2", "--quiet"]
    a, b = tmp_path / "a", tmp_path / "b"
    for out in (a, b):
        assert main(["sweep", str(ROOT / "scenarios/hil_mismatch_sweep.toml"), "--out",
                     str(out), "--jobs", "2", *args]) == 0
    ta, tb = (json.loads((d / "sweep.json").read_text())["table"] for d in (a, b))
    assert ta == tb
    for row in ta:
        for key in ("hil.mismatch.actuator_inertia", "hil.mismatch.coupling_stiffness"):
            assert -0.2 <= row[key] <= 0.2
        assert row["stable"] and row["global_J2_bit_speed"] <= 0.05
    assert ta[0]["hil.mismatch.coupling_stiffness"] != ta[1]["hil.mismatch.coupling_stiffness"]
    capsys.readouterr()


def test_monte_carlo_cannot_mix_with_grid(tmp_path, capsys):
    code = main(["sweep", str(ROOT / "scenarios/hil_mismatch_sweep.toml"), "--out",
                 str(tmp_path / "x"), "--set", "sweep.parameters[0].values=[0.1]"])
    assert code == 2
    assert "sweep.parameters" in capsys.readouterr().err


@pytest.mark.compiler
def test_delay_study_over_modes(tmp_path, capsys):
    """A mode x delay sweep: one line per mode; predictive beats naive at 20 ms."""
    out = tmp_path / "delay"
    assert main(["sweep", str(ROOT / "scenarios/hil_delay_sweep.toml"), "--out", str(out),
                 "--jobs", "2", "--quiet", "--set", "simulation.duration=3",
                 "--set", "simulation.analysis_start=1.5",
                 "--param", "hil.mode=naive,predictive",
                 "--param", "hil.stand.delays.sensor=0.02"]) == 0
    assert (out / "sweep_metrics.png").is_file()
    rows = {r["hil.mode"]: r for r in json.loads((out / "sweep.json").read_text())["table"]}
    assert rows["predictive"]["global_J2_bit_speed"] < 0.05
    assert rows["naive"]["global_J2_bit_speed"] > 2 * rows["predictive"]["global_J2_bit_speed"]
    capsys.readouterr()


@pytest.mark.parametrize("name", ["stick_slip", "stick_slip_axial", "lab_stick_slip",
                                  "stick_slip_length_sweep", "wob_speed_map"])
def test_every_shipped_simulation_scenario_runs(tmp_path, capsys, name):
    out = tmp_path / name
    assert main(["run", str(ROOT / f"scenarios/{name}.toml"), "--out", str(out), "--quiet",
                 "--set", "simulation.duration=2", "--set", "simulation.analysis_start=1",
                 "--set", "outputs.animation=false"]) == 0
    assert json.loads((out / "metrics.json").read_text())["stick_slip"]["severity"] > 0
    capsys.readouterr()


def test_frequency_study_scenario(tmp_path, capsys):
    out = tmp_path / "f"
    assert main(["run", str(ROOT / "scenarios/frequency_vs_length.toml"), "--out", str(out),
                 "--quiet"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    f1 = [row["f1_hz"] for row in m["lengths"]]
    assert all(a > b for a, b in zip(f1, f1[1:], strict=False))  # longer is softer
    assert m["specimen_first_torsional_hz"] > 20 * f1[3]  # specimen >> 1000 m string
    capsys.readouterr()


def test_every_option_is_documented_with_its_default(capsys):
    """`--help` of every command documents each argument and shows the
    defaults of the options that have one."""
    import argparse

    from hilmpc.cli import build_parser

    parser = build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, sub in commands.choices.items():
        for action in sub._actions:
            assert action.help, (name, action.option_strings or action.dest)
    with pytest.raises(SystemExit):
        main(["bench", "--help"])
    out = capsys.readouterr().out
    assert "(default: 100000)" in out and "override a scenario value" in out
    with pytest.raises(SystemExit):
        main(["modes", "--help"])
    assert "(default: torsion,axial)" in capsys.readouterr().out.replace("\n", " ").replace(
        "  ", " ")


@pytest.mark.slow
def test_shipped_examples_by_name_and_copied(tmp_path):
    """The scenarios and models ship with the package: a command outside the
    checkout takes a shipped name (``stick_slip``, ``models/wells/j_well.csv``);
    ``hilmpc examples DIR`` copies them into a set that runs where it lands, and refuses
    a second time without touching a file (one line, exit 2)."""
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    proc = run_cli("run", "stick_slip", *SHORT, "--set", "simulation.duration=2",
                   "--set", "simulation.analysis_start=1", "--quiet", "--out",
                   str(tmp_path / "run"), cwd=elsewhere)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "run" / "metrics.json").is_file()
    well = run_cli("well", "models/wells/j_well.csv", "--json", cwd=elsewhere)
    assert well.returncode == 0 and json.loads(well.stdout)["stations"] > 10

    proc = run_cli("examples", str(tmp_path / "mine"), cwd=elsewhere)
    assert proc.returncode == 0, proc.stderr
    shipped = sorted(p.relative_to(ROOT / "hilmpc/examples")
                     for p in (ROOT / "hilmpc/examples").rglob("*") if p.is_file())
    copied = sorted(p.relative_to(tmp_path / "mine")
                    for p in (tmp_path / "mine").rglob("*") if p.is_file())
    assert copied == shipped and len(copied) > 20
    mine = tmp_path / "mine" / "scenarios" / "stick_slip.toml"
    mine.write_text(mine.read_text().replace("60 rpm", "80 rpm"))  # the user's edit
    again = run_cli("examples", str(tmp_path / "mine"), cwd=elsewhere)
    assert again.returncode == 2 and len(again.stderr.strip().splitlines()) == 1
    assert "never overwrites" in again.stderr and "80 rpm" in mine.read_text()
    assert not [p for p in (tmp_path / "mine").iterdir() if p.name.startswith(".")]
    proc = run_cli("run", str(mine), *SHORT, "--set", "simulation.duration=2",
                   "--set", "simulation.analysis_start=1", "--quiet", "--out",
                   str(tmp_path / "run2"), cwd=elsewhere)
    assert proc.returncode == 0, proc.stderr  # the copy's model paths resolve in the copy


@pytest.mark.slow
def test_the_wheel_carries_the_examples(tmp_path):
    """A ``pip install`` user gets the examples: the built wheel holds every shipped file."""
    import subprocess
    import sys
    import zipfile

    subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "-q",
                    "-w", str(tmp_path)], check=True, timeout=600, capture_output=True)
    (wheel,) = tmp_path.glob("hilmpc-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for p in (ROOT / "hilmpc/examples").rglob("*"):
        if p.is_file():
            assert str(p.relative_to(ROOT)) in names, p


def test_modes_takes_set_and_lateral(capsys):
    """``modes --set`` overrides the model (the clamped-clamped collar made
    70 m long: c / (2 L) = 22.7 Hz) and ``--dofs lateral`` gives the bending modes, in
    pairs (the y and z planes of a round string), a bad ``--set`` key one line (exit 2)."""
    base = ["modes", str(ROOT / "models/bha_specimen.toml"), "--json", "--bottom", "clamped",
            "--element-length", "0.5"]
    assert main([*base, "--count", "1", "--dofs", "torsion",
                 "--set", "sections[0].length=70"]) == 0
    assert json.loads(capsys.readouterr().out)["torsion_hz"][0] == pytest.approx(
        3178.3 / 140.0, rel=5e-3)
    assert main([*base, "--count", "4", "--dofs", "lateral,torsion"]) == 0
    lateral = np.array(json.loads(capsys.readouterr().out)["lateral_hz"])
    assert lateral.size == 4 and np.all(lateral > 0)
    np.testing.assert_allclose(lateral[0::2], lateral[1::2], rtol=1e-6)
    assert lateral[2] > 2 * lateral[0]
    proc = run_cli("modes", "models/bha_specimen.toml", "--set", "sections[0].nope=1")
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1

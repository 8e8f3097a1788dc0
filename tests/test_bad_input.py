"""Every bad-input case: one line naming the file, the key and the problem; exit code 2;
no traceback; no result directory."""

from pathlib import Path

import pytest

from hilmpc.cli import main
from tests.conftest import ROOT, model_text, run_cli

SCENARIO = """
name = "bad"
model = "{model}"
[simulation]
duration = "2 s"
model = "m1"
dofs = ["torsion"]
analysis_start = "1 s"
{extra}
"""


def scenario_text(model: str = "m.toml", extra: str = "") -> str:
    return SCENARIO.format(model=model, extra=extra)


def check_error(capsys, argv, file_fragment: str, key: str | None, problem: str) -> str:
    code = main(argv)
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    assert file_fragment in err, err
    if key is not None:
        assert key in err, err
    assert problem in err, err
    return err


MODEL_CASES = [
    # (description, replace-from, replace-to, key, problem)
    ("misspelt key", 'outer_diameter = "127.0 mm"', 'outer_diamter = "127.0 mm"',
     "sections[0].outer_diamter", "unknown key (did you mean 'outer_diameter'?)"),
    ("wrong type", 'length = "1000 m"', "length = true", "sections[0].length", "boolean"),
    ("wrong unit", 'length = "1000 m"', 'length = "1000 rpm"', "sections[0].length",
     "expected a length"),
    ("negative length", 'length = "1000 m"', 'length = "-5 m"', "sections[0].length",
     "must be > 0"),
    ("zero length", 'length = "1000 m"', "length = 0", "sections[0].length", "must be > 0"),
    ("ID >= OD", 'inner_diameter = "108.6 mm"', 'inner_diameter = "130 mm"', "sections[0]",
     "must be smaller than outer_diameter"),
    ("missing unit-bearing value", 'diameter = "215.9 mm"\n', "\n", "bit.diameter",
     "required value is missing"),
    ("unknown section kind", 'kind = "drill_pipe"', 'kind = "drill_pipes"', "sections[0]",
     "drill_pipe"),
    ("kinetic above static", "kinetic_friction = 0.5", "kinetic_friction = 0.9",
     "bit.friction", "must not exceed"),
]


@pytest.mark.parametrize("case", MODEL_CASES, ids=[c[0] for c in MODEL_CASES])
def test_bad_model_file(case, write, capsys):
    _, old, new, key, problem = case
    text = model_text()
    assert old in text
    m = write("m.toml", text.replace(old, new, 1))
    check_error(capsys, ["modes", str(m)], "m.toml", key, problem)
    s = write("s.toml", scenario_text())
    out = Path(s).parent / "out"
    check_error(capsys, ["run", str(s), "--out", str(out)], "m.toml", key, problem)
    assert not out.exists()


def test_a_key_the_top_drive_kind_ignores_is_an_error(write, capsys):
    """Kp on a constant-torque drive has no effect; it is refused, not ignored."""
    m = write("m.toml", model_text(extra='[top_drive]\nkind = "constant_torque"\n'
                                         'inertia = "1 kg*m^2"\ntorque = "100 N*m"\n'
                                         'kp = "5 N*m*s/rad"'))
    check_error(capsys, ["modes", str(m)], "m.toml", "top_drive",
                "kp has no effect on a constant_torque top drive")
    m = write("m2.toml", model_text(extra='[top_drive]\ndamping = "5 N*m*s/rad"'))
    check_error(capsys, ["modes", str(m)], "m2.toml", "top_drive",
                "damping has no effect on a constant_speed top drive")


def test_malformed_toml(write, capsys):
    m = write("m.toml", model_text() + "\n[bit\n")
    check_error(capsys, ["modes", str(m)], "m.toml", None, "malformed TOML")


def test_missing_model_file(write, capsys):
    s = write("s.toml", scenario_text(model="nowhere.toml"))
    check_error(capsys, ["run", str(s)], "s.toml", "model", "model file not found: nowhere.toml")


def test_missing_scenario_file(capsys, tmp_path):
    check_error(capsys, ["run", str(tmp_path / "none.toml")], "none.toml", None, "file not found")


@pytest.mark.parametrize("extra,key,problem", [
    ("[operation]\nrig_speed = \"60 m\"", "operation.rig_speed", "expected a angular velocity"),
    ("[operation]\nweight_on_bit = \"-10 kN\"", "operation.weight_on_bit", "must be > 0"),
    ("[simulaton]\nduration = 1", "simulaton", "unknown key (did you mean 'simulation'?)"),
    ("[outputs]\nanimation = \"yes\"", "outputs.animation", "valid boolean"),
])
def test_bad_scenario_values(write, capsys, extra, key, problem):
    write("m.toml", model_text())
    s = write("s.toml", scenario_text(extra=extra))
    check_error(capsys, ["run", str(s)], "s.toml", key, problem)


def test_bad_set_override(write, capsys):
    write("m.toml", model_text())
    s = write("s.toml", scenario_text())
    check_error(capsys, ["run", str(s), "--set", "simulation.durration=3"], "s.toml",
                "simulation.durration", "unknown key (did you mean 'duration'?)")
    check_error(capsys, ["run", str(s), "--set", "model.sections[3].length=3"], "s.toml",
                "model.sections[3].length", "index 3 does not exist")
    check_error(capsys, ["run", str(s), "--set", "model.sections[0].length=-1"], "m.toml",
                "sections[0].length", "must be > 0")


def test_wob_mode_needs_axial_dofs(write, capsys):
    write("m.toml", model_text())
    s = write("s.toml", scenario_text(extra="[operation]\nwob_mode = \"axial\""))
    check_error(capsys, ["run", str(s)], "s.toml", "operation.wob_mode", "needs 'axial'")


def test_no_traceback_from_the_console_script(write):
    """The real process: stderr is one line, exit code 2."""
    m = write("m.toml", model_text().replace('length = "1000 m"', 'length = "-1 m"'))
    proc = run_cli("modes", str(m))
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0
    assert "Traceback" not in proc.stderr
    assert "sections[0].length" in proc.stderr


def test_shipped_files_are_valid(capsys):
    for p in sorted((ROOT / "models").glob("*.toml")):
        assert main(["modes", str(p), "--json", "--count", "1"]) == 0, p
    capsys.readouterr()
    from hilmpc.config.loader import load_scenario, load_stand

    for p in sorted((ROOT / "models/stands").glob("*.toml")):
        load_stand(p)
    for p in sorted((ROOT / "scenarios").glob("*.toml")):
        load_scenario(p)


HIL = """
name = "badhil"
kind = "hil"
model = "m.toml"
[simulation]
duration = "2 s"
model = "m1"
dofs = ["torsion"]
analysis_start = "1 s"
[hil]
{hil}
"""


@pytest.mark.parametrize("hil,file,key,problem", [
    ('stand = "nowhere.toml"', "s.toml", "hil.stand", "file not found: nowhere.toml"),
    ('stand = "stand.toml"\nmode = "predicitve"', "s.toml", "hil.mode", "predictive"),
    ('stand = "stand.toml"\ncausality = "force"', "s.toml", "hil.causality", "torque"),
    ('stand = "stand.toml"\nmode = "predictive"', "s.toml", "hil.causality",
     "the run is predictive, which commands the actuator's torque"),
    ('mode = "naive"', "s.toml", "hil.stand", "needs a test stand"),
    ('stand = "stand.toml"\n[hil.mismatch]\ncoupling_stiffness = -0.95', "s.toml",
     "hil.mismatch.coupling_stiffness", "must be >"),
    ('stand = "stand.toml"\ncontroller_rate = "1 kHz"\nemulator_substeps = 0', "s.toml",
     "hil.emulator_substeps", "must be >="),
    ('stand = "badstand.toml"', "badstand.toml", "coupling.torsional_stiffness",
     "required value is missing"),
    # the rock: its mismatch, the controller's prior and the load cell
    ('stand = "stand.toml"\n[hil.rock_mismatch]\nstatic_friction = -0.3\n'
     'kinetic_friction = 0.3', "s.toml", "hil.rock_mismatch", "above its static friction"),
    ('stand = "stand.toml"\n[hil.rock_mismatch]\ndecay = -0.95', "s.toml",
     "hil.rock_mismatch.decay", "must be >"),
    ('stand = "stand.toml"\nrock_prior = {static_friction = 0.3, kinetic_friction = 0.5}',
     "s.toml", "hil.rock_prior", "must not exceed"),
    ('stand = "stand.toml"\nrock_identification = "maybe"', "s.toml",
     "hil.rock_identification", "on"),
    ('stand = "sensorstand.toml"', "sensorstand.toml", "sensors.bit_torque_noise",
     "must be >= 0"),
])
def test_bad_hil_input(write, capsys, hil, file, key, problem):
    write("m.toml", model_text())
    write("stand.toml", (ROOT / "models/stands/lab_stand.toml").read_text())
    write("badstand.toml", (ROOT / "models/stands/lab_stand.toml").read_text().replace(
        'torsional_stiffness = "2e5 N*m/rad"', ""))
    write("sensorstand.toml", (ROOT / "models/stands/lab_stand.toml").read_text().replace(
        'bit_torque_noise = "5 N*m"', 'bit_torque_noise = "-5 N*m"'))
    s = write("s.toml", HIL.format(hil=hil))
    check_error(capsys, ["run", str(s), "--out", str(Path(s).parent / "out")], file, key,
                problem)
    assert not (Path(s).parent / "out").exists()


AXIAL_HIL = """
name = "badaxial"
kind = "hil"
model = "m.toml"
[operation]
{operation}
[simulation]
duration = "2 s"
model = "m1"
dofs = ["torsion", "axial"]
analysis_start = "1 s"
[hil]
stand = "stand.toml"
mode = "naive"
"""


@pytest.mark.parametrize("operation,stand_edit,file,key,problem", [
    ('wob_mode = "constant"', None, "s.toml", "operation.wob_mode", "rests on the rock"),
    ('wob_mode = "axial"', ('mass = "250 kg"', ""), "stand.toml", "actuator.mass",
     "moving mass"),
    ('wob_mode = "axial"', ('axial_stiffness = "2e8 N/m"', ""), "stand.toml",
     "coupling.axial_stiffness", "axial stiffness"),
    ('wob_mode = "axial"', ('force_limit = "300 kN"', 'force_limit = "-3 kN"'),
     "stand.toml", "actuator.force_limit", "must be > 0"),
])
def test_bad_axial_hil_input(write, capsys, operation, stand_edit, file, key, problem):
    write("m.toml", (ROOT / "models/reference_string.toml").read_text())
    stand = (ROOT / "models/stands/lab_stand.toml").read_text()
    if stand_edit:
        stand = stand.replace(*stand_edit)
    write("stand.toml", stand)
    s = write("s.toml", AXIAL_HIL.format(operation=operation))
    check_error(capsys, ["run", str(s), "--out", str(Path(s).parent / "out")], file, key,
                problem)
    assert not (Path(s).parent / "out").exists()


FORMATION = """
[formation]
[[formation.layers]]
contact_stiffness = "200 MN/m"
{first}
[formation.layers.friction]
static_friction = 0.4
kinetic_friction = 0.4
[[formation.layers]]
top = "{top}"
interface_angle = "{alpha}"
strength = "{strength}"
[formation.layers.friction]
static_friction = 0.8
kinetic_friction = 0.5
[[formation.layers]]
top = "0.5 m"
interface_angle = "45 deg"
[formation.layers.friction]
static_friction = 0.6
kinetic_friction = 0.5
"""


@pytest.mark.parametrize("edit,key,problem", [
    (dict(top="0.4 m"), "formation.layers[2].top", "overlaps layer 1's transition"),
    (dict(alpha="0 deg"), "formation.layers[1].interface_angle", "outside (0, 90] deg"),
    (dict(alpha="95 deg"), "formation.layers[1].interface_angle", "outside (0, 90] deg"),
    (dict(strength="-3 MPa"), "formation.layers[1].strength", "must be >= 0"),
    (dict(first='top = "1 m"'), "formation.layers[0]", "first layer is the rock"),
])
def test_bad_formation_input(write, capsys, edit, key, problem):
    """Overlapping layers, alpha outside (0, 90] deg, negative strengths."""
    values = dict(top="0.15 m", alpha="45 deg", strength="150 MPa", first="")
    values.update(edit)
    write("m.toml", model_text())
    s = write("s.toml", scenario_text(extra=FORMATION.format(**values)))
    out = Path(s).parent / "out"
    check_error(capsys, ["run", str(s), "--out", str(out)], "s.toml", key, problem)
    assert not out.exists()


@pytest.mark.parametrize("stand_edit,key,problem", [
    (('lateral_mass = "100 kg"', ""), "actuator.lateral_mass", "lateral drive's moving mass"),
    (('tilt_inertia = "20 kg*m^2"', ""), "actuator.tilt_inertia", "tilting head"),
    (('lateral_stiffness = "5e7 N/m"', ""), "coupling.lateral_stiffness",
     "lateral stiffness"),
    (('bending_stiffness = "5e6 N*m/rad"', ""), "coupling.bending_stiffness",
     "bending stiffness"),
])
def test_bad_lateral_hil_input(write, capsys, stand_edit, key, problem):
    """A lateral HIL run needs the stand's lateral drive, tilting head and couplings."""
    write("m.toml", (ROOT / "models/reference_string.toml").read_text())
    stand = (ROOT / "models/stands/lab_stand.toml").read_text()
    assert stand_edit[0] in stand
    write("stand.toml", stand.replace(*stand_edit))
    s = write("s.toml", AXIAL_HIL.format(operation='wob_mode = "constant"').replace(
        'dofs = ["torsion", "axial"]', 'dofs = ["torsion", "lateral"]'))
    check_error(capsys, ["run", str(s), "--out", str(Path(s).parent / "out")], "stand.toml",
                key, problem)
    assert not (Path(s).parent / "out").exists()


def test_bad_initial_state(capsys):
    """An unknown initial state, or one a HIL scenario cannot start from, is
    a one-line error naming the key."""
    from tests.conftest import ROOT

    check_error(capsys, ["run", str(ROOT / "scenarios/stick_slip.toml"), "--set",
                         "simulation.initial_state=sideways"], "stick_slip.toml",
                "simulation.initial_state", "'steady_rotation' or 'from_rest'")
    check_error(capsys, ["run", str(ROOT / "scenarios/hil_phases.toml"), "--set",
                         "simulation.initial_state=from_rest"], "hil_phases.toml",
                "simulation.initial_state", "is for kind = \"simulation\" runs")


def test_an_input_error_in_a_sweep_worker_reaches_the_parent(tmp_path):
    """A point whose input is refused in a worker process (a ProcessPoolExecutor's)
    reports its own error: InputError survives pickling (file, key, problem); before,
    its unpickling failed and the pool broke ("a sweep worker process died")."""
    import pickle

    from hilmpc.errors import InputError
    from hilmpc.parameter_sweep import _execute

    err = pickle.loads(pickle.dumps(InputError("f.toml", "a.b", "is wrong")))
    assert (err.file, err.key, err.problem, str(err)) == ("f.toml", "a.b", "is wrong",
                                                         "f.toml: a.b: is wrong")
    point = (0, ({"name": "x"}, "point.toml", {}, {}), tmp_path / "p")
    with pytest.raises(InputError, match="point.toml"):
        _execute([point, point], jobs=2, scheduler=None, progress=False, retries=1)
    assert not (tmp_path / "p").exists()


IMPLAUSIBLE = [
    # (--set or --param, the key the line names, its problem)
    (["--set", "model.mesh.element_length=1e308"], "mesh.element_length",
     "longer than the string"),
    (["--set", "model.mesh.element_length=1e-5"], "mesh.element_length", "must be >= 0.001"),
    (["--set", f"simulation.duration={10**400}"], "simulation.duration",
     "(401 digits) is too large for a time"),
    (["--set", "simulation.duration=1e8"], "simulation.duration", "steps"),
    (["--set", "operation.weight_on_bit=1e308"], "operation.weight_on_bit",
     "must be <= 10000000.0"),
]


@pytest.mark.parametrize("extra,key,problem", IMPLAUSIBLE,
                         ids=[c[1] + ": " + c[2][:20] for c in IMPLAUSIBLE])
def test_an_implausible_value_is_one_line(capsys, tmp_path, extra, key, problem):
    # the model's keys are named in the model's file
    file = "reference_string.toml" if key.startswith("mesh") else "stick_slip.toml"
    check_error(capsys, ["run", str(ROOT / "scenarios/stick_slip.toml"), *extra, "--out",
                         str(tmp_path / "o")], file, key, problem)
    assert not (tmp_path / "o").exists()


def test_a_sweep_grid_of_no_points_is_one_line(capsys, tmp_path):
    check_error(capsys, ["sweep", str(ROOT / "scenarios/stick_slip.toml"), "--param",
                         "operation.rig_speed=1:2:0", "--out", str(tmp_path / "o")],
                "--param", "operation.rig_speed", "greater than or equal to 1")


@pytest.mark.parametrize("content,key,problem", [
    (b"\x7fELF\x02\x01\x01\xd0\xff binary", None, "not a UTF-8 text file"),
    (b"md [m],inclination [deg],azimuth [deg]\n-100,0,0\n500,10,0\n", "station[0].md",
     "-100 m is outside 0-20000 m"),
    (b"md [m],inclination [deg],azimuth [deg]\n0,0,0\n1e300,10,0\n", "station[1].md",
     "is outside 0-20000 m"),
], ids=["binary", "negative md", "md 1e300"])
def test_a_survey_out_of_this_world_is_one_line(capsys, tmp_path, content, key, problem):
    survey = tmp_path / "s.csv"
    survey.write_bytes(content)
    check_error(capsys, ["well", str(survey)], "s.csv", key, problem)


def test_a_well_path_step_that_would_fill_the_disk_is_one_line(capsys, tmp_path):
    survey = tmp_path / "s.csv"
    survey.write_text("md [m],inclination [deg],azimuth [deg]\n0,0,0\n500,10,0\n")
    check_error(capsys, ["well", str(survey), "--step", "1e-9", "--out",
                         str(tmp_path / "o")], "--step", None, "5e+11 points")
    assert not (tmp_path / "o").exists()

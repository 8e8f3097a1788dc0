"""The CLI battery of: every hostile or absurd input is one line with exit code 2
before any work starts; ``--out`` never deletes nor renames what is not a hilmpc result;
SIGTERM cleans up like Ctrl-C; sweep workers end with their parent; a killed worker is one
line; an interrupted sweep resumes from its completed points."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hilmpc.cli import main
from hilmpc.results import MARKER
from tests.conftest import ROOT

HIL = str(ROOT / "scenarios/hil_phases.toml")
SIM = str(ROOT / "scenarios/stick_slip.toml")
MODEL = str(ROOT / "models/reference_string.toml")


def one_line_error(capsys, argv: list[str], *fragments: str) -> str:
    """``main(argv)`` exits 2 with one line holding every fragment, no traceback."""
    t0 = time.perf_counter()
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse
        code = exc.code
    elapsed = time.perf_counter() - t0
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    for f in fragments:
        assert f in err, err
    # a refusal comes before the work: far below the 10 s (only a guard against a
    # run that starts before it refuses; the figure is not a benchmark)
    assert elapsed < 60, elapsed
    return err


BATTERY = [
    # (case, arguments after the scenario, fragments of the message)
    ("move weight inf", ["--set", "hil.mpc_move_weight=inf"],
     ["hil.mpc_move_weight", "finite"]),
    ("coupling stiffness inf", ["--set", "hil.mismatch.coupling_stiffness=inf"],
     ["hil.mismatch.coupling_stiffness", "finite"]),
    ("coupling stiffness 1e300", ["--set", "hil.mismatch.coupling_stiffness=1e300"],
     ["hil.mismatch.coupling_stiffness", "<= 10"]),
    ("duration 1e308", ["--set", "simulation.duration=1e308"],
     ["simulation.duration", "steps", "GB"]),
    ("duration 1e9 s", ["--set", "simulation.duration='1e9 s'"],
     ["simulation.duration", "1e+12 steps"]),
    ("time step 1 ns", ["--set", "simulation.time_step='1e-9 s'"],
     ["simulation.duration", "limit"]),
    ("controller 1 GHz", ["--set", "hil.controller_rate='1e9 Hz'"],
     ["hil.controller_rate", "emulator steps"]),
    ("controller 0.1 Hz", ["--set", "hil.controller_rate='0.1 Hz'"],
     ["hil.controller_rate", "1.2 control periods"]),
    ("5 s + 5 s delay", ["--set", "hil.phases[4].sensor_delay='5 s'",
                         "--set", "hil.phases[4].actuator_delay='5 s'"],
     ["hil.phases[4]", "loop delay of 10 s"]),
    ("predictive delay 1 s", ["--set", "simulation.duration='30 s'",
                              "--set", "hil.phases[4].sensor_delay='1 s'"],
     ["hil.phases[4]", "control periods to predict across"]),
    ("1 mm elements", ["--set", "simulation.element_length='1 mm'"],
     ["simulation.element_length", "elements (limit"]),
    ("rig speed 1e308", ["--set", "operation.rig_speed=1e308"],
     ["operation.rig_speed", "beyond"]),
    ("rig speed 1e6 rpm", ["--set", "operation.rig_speed='1e6 rpm'"],
     ["operation.rig_speed", "beyond 10000 rpm"]),
]


@pytest.mark.parametrize("case,extra,fragments", BATTERY, ids=[c[0] for c in BATTERY])
def test_absurd_scenario_values_are_refused(tmp_path, capsys, case, extra, fragments):
    scenario = SIM if case.startswith(("duration", "time step", "1 mm", "rig speed")) else HIL
    one_line_error(capsys, ["run", scenario, "--quiet", "--out", str(tmp_path / "o"), *extra],
                   *fragments)
    assert not list(tmp_path.iterdir())


def test_hil_phases_has_a_predictive_fifth_phase():
    """The battery's phase index: hil_phases' fifth phase is the predictive one."""
    from hilmpc.config.loader import load_scenario

    assert load_scenario(HIL).hil.phases[4].mode == "predictive"


def test_deep_toml_and_unreadable_files(tmp_path, capsys, monkeypatch):
    deep = tmp_path / "deep.toml"
    deep.write_text('name = "x"\na = ' + "[" * 100_000 + "]" * 100_000 + "\n")
    one_line_error(capsys, ["run", str(deep)], "deep.toml", "nested too deep")
    one_line_error(capsys, ["run", str(tmp_path)], "file not found")
    unreadable = tmp_path / "s.toml"
    unreadable.write_text((ROOT / "scenarios/stick_slip.toml").read_text())

    def refuse(self, *args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(Path, "open", refuse)  # root reads a chmod 000 file anyway
    one_line_error(capsys, ["run", str(unreadable)], "s.toml", "cannot read",
                   "Permission denied")


@pytest.mark.parametrize("argv,fragments", [
    (["modes", MODEL, "--element-length", "nan"], ["--element-length", "finite"]),
    (["modes", MODEL, "--element-length", "-5"], ["--element-length", "> 0"]),
    (["modes", MODEL, "--element-length", "0.001"], ["--element-length", "elements"]),
    (["modes", MODEL, "--count", "0"], ["--count", ">= 1"]),
    (["bench", HIL, "--steps", "0"], ["--steps", ">= 1"]),
    (["sweep", HIL, "--jobs", "0"], ["--jobs", ">= 1"]),
    (["emulate", HIL, "--udp", "127.0.0.1:9", "--timeout-ms", "nan"], ["--timeout-ms"]),
    (["emulate", HIL, "--udp", "127.0.0.1:9", "--watchdog-ms", "-1"], ["--watchdog-ms"]),
    (["emulate", HIL, "--udp", "::1:9999"], ["--udp", "IPv6"]),
    (["emulate", HIL, "--udp", "[::1]:9999"], ["--udp", "IPv6"]),
    (["emulate", HIL, "--udp", "no-such-host.invalid:9999"], ["--udp", "cannot resolve"]),
    (["emulate", HIL, "--udp", "127.0.0.1:99999"], ["--udp", "HOST:PORT"]),
    (["run"], ["required"]),
], ids=lambda v: " ".join(v) if isinstance(v, list) and v and v[0] in (
    "modes", "bench", "sweep", "emulate", "run") else None)
def test_bad_command_line_arguments(capsys, argv, fragments):
    one_line_error(capsys, argv, *fragments)


def test_a_million_point_sweep_is_refused(tmp_path, capsys):
    one_line_error(capsys, ["sweep", SIM, "--out", str(tmp_path / "s"), "--param",
                            "operation.rig_speed=1:10:1000", "--param",
                            "operation.weight_on_bit=1e4:1e5:1000"],
                   "sweep", "1000000 points (limit")
    assert not list(tmp_path.iterdir())


# ------------------------------------------------------------------ --out never deletes

def test_out_refuses_what_is_not_a_hilmpc_result(tmp_path, capsys):
    user = tmp_path / "thesis"
    user.mkdir()
    (user / "chapter1.tex").write_text("precious")
    a_file = tmp_path / "notes.txt"
    a_file.write_text("precious")
    link = tmp_path / "link"
    link.symlink_to(user)
    for out, problem in ((user, "not a hilmpc result"), (a_file, "is a file"),
                         (a_file / "o", "is a file, not a directory"),
                         (link, "is a file")):
        one_line_error(capsys, ["run", SIM, "--quiet", "--out", str(out)], "--out", problem)
        one_line_error(capsys, ["sweep", SIM, "--quiet", "--out", str(out), "--param",
                                "operation.rig_speed=1:2:2"], "--out", problem)
    one_line_error(capsys, ["codegen", HIL, "--no-build", "--out", str(user)], "--out",
                   "not a hilmpc result")
    one_line_error(capsys, ["emulate", HIL, "--udp", "127.0.0.1:9", "--out", str(user)],
                   "--out", "not a hilmpc result")
    # everything as it was, nothing renamed beside it
    assert (user / "chapter1.tex").read_text() == "precious"
    assert sorted(p.name for p in user.iterdir()) == ["chapter1.tex"]
    assert a_file.read_text() == "precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link", "notes.txt", "thesis"]


def test_a_generated_project_keeps_the_rig_engineer_s_files(tmp_path, capsys):
    """A file of the user's in a generated project stops the next generation (one line,
    nothing deleted); the project's user/ folder, where the README says the rig's own
    files go, is carried over into the new project."""
    project = tmp_path / "ctl"
    argv = ["codegen", HIL, "--no-build", "--out", str(project)]
    assert main(argv) == 0
    (project / "programs" / "rig_io.c").write_text("/* the rig's I/O */")
    one_line_error(capsys, argv, "rig_io.c", "is not a hilmpc output")
    assert (project / "programs" / "rig_io.c").read_text() == "/* the rig's I/O */"
    (project / "user").mkdir()
    (project / "programs" / "rig_io.c").rename(project / "user" / "rig_io.c")
    assert main(argv) == 0
    assert (project / "user" / "rig_io.c").read_text() == "/* the rig's I/O */"
    assert "user/" in (project / "README.md").read_text()


def test_out_accepts_an_empty_directory_and_marks_its_results(tmp_path, capsys):
    out = tmp_path / "empty"
    out.mkdir()
    assert main(["run", SIM, "--quiet", "--out", str(out), "--model", "m1",
                 "--set", "simulation.duration=3", "--set", "simulation.analysis_start=1",
                 "--set", "outputs.plots=false"]) == 0
    assert (out / MARKER).is_file() and (out / "metrics.json").is_file()


# -------------------------------------------------------------- signals and sweep workers

SLOW_SWEEP = """
name = "slow"
model = "{model}"
[simulation]
duration = "50 s"
model = "m0"
dofs = ["torsion", "axial"]
[outputs]
plots = false
[[sweep.parameters]]
key = "operation.rig_speed"
values = ["40 rpm", "50 rpm", "60 rpm", "70 rpm"]
"""


def _start(args: list[str], cwd: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "hilmpc.cli", *args], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _children(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout
    return [int(x) for x in out.split()]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (exited, not yet reaped by init) counts as gone
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.exists() and stat.read_text().split(")")[-1].split()[0] == "Z")


def _wait_for(predicate, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.2)
    return False


@pytest.fixture
def slow_sweep(tmp_path) -> Path:
    p = tmp_path / "slow.toml"
    p.write_text(SLOW_SWEEP.format(model=ROOT / "models/reference_string.toml"))
    return p


@pytest.mark.slow
def test_sigterm_keeps_completed_points_and_resume_finishes(tmp_path, slow_sweep):
    out = tmp_path / "sw"
    work = tmp_path / ".sw.partial"
    args = ["sweep", str(slow_sweep), "--jobs", "2", "--quiet", "--out", str(out)]
    proc = _start(args, tmp_path)
    assert _wait_for(lambda: (work / "points" / "000" / "metrics.json").is_file() or
                     (work / "points" / "001" / "metrics.json").is_file(), 240)
    workers = _children(proc.pid)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert "Traceback" not in err
    assert "--resume" in err and "terminated" in err
    assert _wait_for(lambda: not any(_alive(w) for w in workers), 10)
    assert not out.exists()
    done = sorted(p.name for p in (work / "points").iterdir() if not p.name.startswith("."))
    assert 1 <= len(done) < 4
    finished = subprocess.run([sys.executable, "-m", "hilmpc.cli", *args, "--resume"],
                              cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert finished.returncode == 0, finished.stderr
    assert f"{len(done)} kept from before" in finished.stdout
    summary = json.loads((out / "sweep.json").read_text())
    assert summary["resumed_points"] == len(done) and len(summary["table"]) == 4
    assert not work.exists()


def test_workers_end_with_a_killed_parent(tmp_path, slow_sweep):
    proc = _start(["sweep", str(slow_sweep), "--jobs", "2", "--quiet", "--out",
                   str(tmp_path / "sw")], tmp_path)
    assert _wait_for(lambda: len(_children(proc.pid)) == 2, 60)
    workers = _children(proc.pid)
    time.sleep(1.0)
    proc.kill()
    proc.communicate(timeout=30)
    assert _wait_for(lambda: not any(_alive(w) for w in workers), 10)


def test_a_killed_worker_is_one_line(tmp_path, slow_sweep):
    proc = _start(["sweep", str(slow_sweep), "--jobs", "2", "--quiet", "--out",
                   str(tmp_path / "sw")], tmp_path)
    assert _wait_for(lambda: len(_children(proc.pid)) == 2, 60)
    time.sleep(1.0)
    os.kill(_children(proc.pid)[0], signal.SIGKILL)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, err
    assert err.strip().splitlines()[-1].startswith("hilmpc: failed: a sweep worker")
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err


def test_sigterm_of_a_run_leaves_no_directory(tmp_path):
    out = tmp_path / "run"
    proc = _start(["run", SIM, "--quiet", "--out", str(out), "--set",
                   "simulation.duration=600"], tmp_path)
    assert _wait_for(lambda: any(p.name.startswith(".run.partial-")
                                 for p in tmp_path.iterdir()), 60)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert err.strip() == "hilmpc: terminated; no result directory was completed", err
    assert not list(tmp_path.iterdir())

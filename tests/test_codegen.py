"""The generated C controller. The generated project, built by its own
Makefile, replays the HIL loop's controller (the same C step: compiled once
per model at the tests' flags and called through ctypes) on the loop's recorded
measurements (relative error <= 1e-6; one, two and five channels), the same under
AddressSanitizer and UndefinedBehaviorSanitizer, warning-free builds with gcc and clang
(-Wall -Wextra -Werror), the project's library in the loop, bad input."""

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from hilmpc.cli import main
from hilmpc.config.loader import load_scenario
from hilmpc.controller.project import build, controller_scenario, generate
from hilmpc.controller.sil import c_controller_factory
from hilmpc.hil.cosim import IDENTIFIED_SIGNALS
from hilmpc.hil.record import record
from hilmpc.hil.runner import run_mode
from tests.conftest import CHECK_CFLAGS, ROOT

# the generated C step is built (the loop's controller, a project, a harness)
pytestmark = pytest.mark.compiler

KALMAN = {"hil.estimator": "kalman", "hil.mpc_solver": "qp-daqp",
          "simulation.duration": 2.0, "simulation.analysis_start": 1.0}
SANITIZE = "-O1 -g -fno-omit-frame-pointer -fsanitize=address,undefined " \
           "-fno-sanitize-recover=all"
# any sanitizer report aborts the program
SANITIZER_ENV = {"ASAN_OPTIONS": "detect_leaks=1:abort_on_error=1",
                 "UBSAN_OPTIONS": "halt_on_error=1:print_stacktrace=1"}


def _scenario(name: str, **extra):
    return controller_scenario(load_scenario(ROOT / f"scenarios/{name}.toml",
                                             {**KALMAN, **extra}))


def _replay(project: Path, rec, env=None) -> np.ndarray:
    rec.write_inputs(project / "recorded.txt")
    subprocess.run([str(project / "hilmpc_replay"), str(project / "recorded.txt"),
                    str(project / "out.txt")], check=True, env=env, capture_output=True)
    return np.loadtxt(project / "out.txt", ndmin=2)


def _relative_error(c: np.ndarray, py: np.ndarray) -> float:
    """Largest |replay - loop| / max(|loop|, 1) over commands, predicted speeds and desired
    efforts (the status column of the C output is dropped)."""
    out = c[:, :py.shape[1]]
    return float(np.max(np.abs(out - py) / np.maximum(np.abs(py), 1.0)))


@pytest.fixture(scope="module")
def torsion(tmp_path_factory):
    sc = _scenario("hil_phases")
    project = tmp_path_factory.mktemp("c") / "torsion"
    generate(sc, project)
    build(project, cflags="-O2 -Werror")
    _, rec = record(sc)
    return sc, project, rec


def test_the_public_header_stands_alone(torsion, tmp_path):
    """A program that includes hilmpc.h compiles with the project's include/
    alone (the sizes are public; the generated functions stay in src/)."""
    _, project, _ = torsion
    user = tmp_path / "user.c"
    user.write_text('#include "hilmpc.h"\nint main(void) { return (int)sizeof(hilmpc_params) > 0 '
                    '? 0 : 1; }\n')
    subprocess.run(["cc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-fsyntax-only",
                    f"-I{project / 'include'}", str(user)], check=True)
    assert not any(p.name.startswith("hilmpc_model") for p in (project / "include").iterdir())


def test_the_project_replays_the_loops_controller(torsion):
    sc, project, rec = torsion
    c = _replay(project, rec)
    py = np.array(rec.outputs)
    assert c.shape[0] == py.shape[0] == 2000
    assert _relative_error(c, py) <= 1e-6
    assert np.all(c[:, -1] == 0)  # nominal status on every step


def _sanitized_copy(project: Path, san: Path) -> Path:
    """A copy ``san`` of ``project`` with its library built with ASan and UBSan."""
    shutil.copytree(project, san)
    subprocess.run(["make", "-s", "-C", str(san), "clean"], check=True)
    build(san, cflags=SANITIZE, target="libhilmpc.a")
    return san


@pytest.fixture(scope="module")
def sanitized(torsion, tmp_path_factory) -> Path:
    """The torsional project's sanitized library, built once for the tests that link
    programs against it (the replay and the real-time loop, the FMU driver, the fuzzer)."""
    return _sanitized_copy(torsion[1], tmp_path_factory.mktemp("san") / "torsion")


def _sanitized_replay(san: Path, rec) -> np.ndarray:
    """The replay of ``rec`` by the program linked against the sanitized library of
    :func:`_sanitized_copy` (any report aborts)."""
    build(san, cflags=SANITIZE, target="hilmpc_replay",
          extra_env={"LDFLAGS": "-fsanitize=address,undefined"})
    env = {**os.environ, **SANITIZER_ENV}
    return _replay(san, rec, env)


def test_equivalence_under_address_and_undefined_behaviour_sanitizers(torsion, sanitized):
    _, _, rec = torsion
    san = sanitized
    c = _sanitized_replay(san, rec)
    assert _relative_error(c, np.array(rec.outputs)) <= 1e-6
    # the real-time loop under the sanitizers: its setpoints are the replay's
    build(san, cflags=SANITIZE, target="hilmpc_rt",
          extra_env={"LDFLAGS": "-fsanitize=address,undefined"})
    env = {**os.environ, **SANITIZER_ENV}
    subprocess.run([str(san / "hilmpc_rt"), "-p", "0", "-n", "300", "-o",
                    str(san / "rt.txt"), str(san / "recorded.txt")], check=True, env=env,
                   capture_output=True)
    rt = np.loadtxt(san / "rt.txt", ndmin=2)
    ok = rt[:, 1] >= 0  # up to the first period the loop missed
    first = int(np.argmin(ok)) if not ok.all() else len(ok)
    assert first > 0
    np.testing.assert_allclose(rt[:first, 0], c[:first, 0], rtol=1e-12, atol=1e-9)


def test_the_fmu_wrapper_under_address_and_undefined_behaviour_sanitizers(torsion, sanitized,
                                                                          tmp_path):
    """The FMU's C (the FMI functions around hilmpc_step) linked into a
    program with ASan and UBSan, driven as a master would (instantiate, a parameter, 500
    steps of the recorded measurements, an FMU state got and set back, free): no report,
    and its commands are the replay's."""
    from hilmpc.controller.fmu import build_fmu

    sc, project, rec = torsion
    build_fmu(project, sc)
    md = (project / "fmu" / "modelDescription.xml").read_text()
    import re

    vr = dict(re.findall(r'name="(\w+)" valueReference="(\d+)"', md))
    guid = re.search(r'guid="([^"]+)"', md).group(1)
    period = 1.0 / sc.hil.controller_rate
    driver = tmp_path / "driver.c"
    driver.write_text(f"""#include <stdio.h>
#include <stdlib.h>
#include "fmi2Functions.h"
static void logger(fmi2ComponentEnvironment e, fmi2String n, fmi2Status s, fmi2String c,
                   fmi2String m, ...) {{ (void)e; (void)n; (void)s; (void)c; puts(m); }}
int main(int argc, char **argv) {{
    (void)argc;
    fmi2CallbackFunctions cb = {{logger, calloc, free, NULL, NULL}};
    fmi2Component f = fmi2Instantiate("san", fmi2CoSimulation, "{guid}", "", &cb, 0, 0);
    if (!f || fmi2SetupExperiment(f, 0, 0.0, 0.0, 0, 0.0) || fmi2EnterInitializationMode(f))
        return 1;
    fmi2Boolean on = fmi2True;
    fmi2ValueReference constrained = {vr["constrained"]};
    if (fmi2SetBoolean(f, &constrained, 1, &on) || fmi2ExitInitializationMode(f)) return 1;
    fmi2ValueReference in[5] = {{{vr["t_sample"]}, {vr["measured_torque"]},
                                 {vr["measured_speed"]}, {vr["rock_torque_bit"]},
                                 {vr["rock_wob"]}}}, out = {vr["command_torque"]};
    FILE *rec = fopen(argv[1], "r");
    double row[6], cmd;
    fmi2FMUstate state = NULL;
    for (int k = 0; k < 500 && fscanf(rec, "%lf %lf %lf %lf %lf %lf", &row[0], &row[1],
                                      &row[2], &row[3], &row[4], &row[5]) == 6; ++k) {{
        if (k == 250 && fmi2GetFMUstate(f, &state)) return 1;
        if (fmi2SetReal(f, in, 5, row + 1) || fmi2DoStep(f, row[0], {period!r}, 1) ||
            fmi2GetReal(f, &out, 1, &cmd)) return 1;
        printf("%.17g\\n", cmd);
    }}
    if (fmi2SetFMUstate(f, state) || fmi2FreeFMUstate(f, &state)) return 1;
    fclose(rec);
    fmi2Terminate(f);
    fmi2FreeInstance(f);
    return 0;
}}
""")
    exe = tmp_path / "driver"
    # the FMU's wrapper and the driver compiled with the sanitizers, linked against the
    # sanitized library (the controller and DAQP)
    subprocess.run(["cc", "-std=c99", "-Wall", "-Wextra", "-Werror", *SANITIZE.split(),
                    f"-I{project / 'include'}", f"-I{project / 'src'}",
                    f"-I{project / 'fmu'}", str(driver), str(project / "fmu" / "hilmpc_fmu.c"),
                    str(sanitized / "libhilmpc.a"), "-lm", "-o", str(exe)],
                   check=True, capture_output=True)
    rec.write_inputs(tmp_path / "recorded.txt")
    env = {**os.environ, **SANITIZER_ENV}
    proc = subprocess.run([str(exe), str(tmp_path / "recorded.txt")], env=env,
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    commands = np.array(proc.stdout.split(), float)
    assert commands.size == 500
    np.testing.assert_allclose(commands, np.array(rec.outputs)[:500, 0], rtol=1e-9,
                               atol=1e-9)


def _config_value(project: Path, name: str) -> int:
    import re

    text = (project / "include" / "hilmpc_config.h").read_text()
    return int(re.search(rf"#define {name} (\d+)", text).group(1))


def test_fuzz_rig_datagram_path_under_sanitizers(torsion, sanitized, tmp_path):
    """The rig's datagram path (rig_handle, hilmpc_step behind
    it) under ASan and UBSan, fed the reproducers of every hostile case of the issue
    (tests/fuzz/corpus.py) and seeded mutations of them (tests/fuzz/fuzz_rig.c): no
    sanitizer report, every setpoint finite, within the limit and within one rate step of
    the last one, no datagram beyond the time bound (generous here: a sanitized build is
    several times slower; the 10 ms figure is the -O2 long run of the README). A short
    run: about 1 000 inputs, 10^5 datagrams."""
    from tests.fuzz.corpus import write_corpus

    sc, san = torsion[0], sanitized
    harness = ROOT / "tests" / "fuzz" / "fuzz_rig.c"
    subprocess.run(["cc", "-std=c99", "-Wall", "-Wextra", "-Werror", *SANITIZE.split(),
                    "-DHILMPC_RIG_NO_MAIN", "-DHILMPC_FUZZ_MAX_S=0.2", "-Iinclude", "-Isrc",
                    "-include", "programs/hilmpc_rig.c", str(harness), "libhilmpc.a",
                    "-fsanitize=address,undefined", "-lm", "-o", "fuzz_rig"],
                   cwd=san, check=True)
    corpus = write_corpus(tmp_path / "corpus", _config_value(san, "HILMPC_NC"),
                          _config_value(san, "HILMPC_NL"), 1.0 / sc.hil.controller_rate)
    env = {**os.environ, **SANITIZER_ENV}
    run = subprocess.run([str(san / "fuzz_rig"), "1000", "7", *map(str, corpus)],
                         capture_output=True, text=True, env=env, timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    words = run.stdout.split()
    counts = dict(zip(words[::2], words[1::2], strict=True))
    assert int(counts["executions"]) == 1000 + len(corpus)
    assert int(counts["datagrams"]) > 50_000


def test_warning_free_with_clang(torsion, tmp_path):
    """clang (zig cc, installed with the test extra) with -Wall -Wextra -Werror."""
    _, project, _ = torsion
    cl = tmp_path / "clang"
    shutil.copytree(project, cl)
    subprocess.run(["make", "-s", "-C", str(cl), "clean"], check=True)
    for target in ("hilmpc_replay", "hilmpc_rt"):
        proc = build(cl, cflags="-O2 -Werror", cc=f"{sys.executable} -m ziglang cc",
                     target=target)
        assert "warning" not in proc.stderr


def _equivalence(tmp_path, name: str, channels: int, **extra) -> float:
    """Generate, build (-Werror) and replay a scenario's controller against the loop's."""
    sc = _scenario(name, **extra)
    project = tmp_path / name
    summary = generate(sc, project)
    assert summary["channels"] == channels
    build(project, cflags=CHECK_CFLAGS, target="hilmpc_replay")
    _, rec = record(sc)
    return _relative_error(_replay(project, rec), np.array(rec.outputs))


@pytest.mark.parametrize("name, channels, duration", [("hil_phases", 1, 1.0),
                                                     ("hil_axial_phases", 2, 1.0),
                                                     ("hil_lateral_phases", 5, 0.2)])
def test_equivalence_with_the_limits_binding(tmp_path, name, channels, duration):
    """With the drive limits at 5 % (bench --tight 0.05) the MPC solves its QP
    (DAQP on its blocks, warm-started; five channels: three blocks) in most steps
    (measured: 998 of 1000, 998 of 1000, 157 of 200): the project's replay equals the
    loop to 1e-6, no QP fails (status 0 on every step, in the loop and the replay)."""
    from hilmpc.bench import tightened
    from hilmpc.controller.predictive import PredictiveController

    sc = tightened(_scenario(name, **{"simulation.duration": duration,
                                      "simulation.analysis_start": duration / 2}), 0.05)
    project = tmp_path / name
    assert generate(sc, project)["channels"] == channels
    build(project, cflags="-O2 -Werror", target="hilmpc_replay")
    ctls = []

    def factory(*args):
        ctls.append(PredictiveController(*args))
        return ctls[-1]

    result, rec = record(sc, factory)
    c = _replay(project, rec)
    assert result.stable
    assert ctls[0].qp_calls >= 0.75 * len(rec.outputs) and not any(ctls[0].status)
    assert _relative_error(c, np.array(rec.outputs)) <= 1e-6
    assert np.all(c[:, -1] == 0)


@pytest.mark.parametrize("estimator", ["kalman", "mhe"])
def test_two_channel_equivalence(tmp_path, estimator):
    assert _equivalence(tmp_path, "hil_axial_phases", 2, **{"hil.estimator": estimator}) \
        <= 1e-6


def test_the_projects_library_in_the_loop_gives_the_loops_run(torsion):
    """The generated project's own library (-O2) in the emulator's loop: the loop's run
    (the cached library at the tests' flags), and the identified law as the project's
    library reports it (hilmpc_identified)."""
    sc, project, rec = torsion
    build(project, cflags="-O2", target="libhilmpc.so")
    c_run = run_mode(sc, controller_factory=c_controller_factory(project))
    py_run, _ = record(sc)
    assert c_run.stable and c_run.info["safe_mode"] is False
    for key in ("bit_speed", "interface_torque", "actuator_torque", *IDENTIFIED_SIGNALS):
        a, b = c_run.signals[key], py_run.signals[key]
        assert np.max(np.abs(a - b)) <= 1e-6 * max(np.abs(b).max(), 1.0), key
    rock_c, rock_py = c_run.info["rock"], py_run.info["rock"]
    assert rock_c["identification"] and rock_py["identification"]
    assert rock_c["breakaways"] == rock_py["breakaways"] >= 1
    for name, value in rock_py["identified"].items():
        assert rock_c["identified"][name] == pytest.approx(value, rel=1e-6), name


def test_non_finite_measurements_are_rejected_and_never_reach_the_command(torsion, tmp_path):
    sc, project, rec = torsion
    rows = np.array(rec.inputs)
    rows[500:505, 2] = np.nan  # a torque sensor dropping out for 5 ms
    rows[900, 3] = np.inf
    (tmp_path / "bad.txt").write_text(
        "\n".join(" ".join(f"{v:.17g}" for v in r) for r in rows) + "\n")
    subprocess.run([str(project / "hilmpc_replay"), str(tmp_path / "bad.txt"),
                    str(tmp_path / "out.txt")], check=True)
    out = np.loadtxt(tmp_path / "out.txt")
    assert np.all(np.isfinite(out[:, 0]))
    assert np.all(out[500:505, -1].astype(int) & 1) and int(out[900, -1]) & 1
    assert np.count_nonzero(out[:, -1]) == 6


def test_codegen_cli_and_bad_input(tmp_path, capsys):
    s = ROOT / "scenarios/hil_phases.toml"
    assert main(["codegen", str(s), "--out", str(tmp_path / "p"), "--no-build",
                 "--set", "hil.estimator=kalman"]) == 0
    assert (tmp_path / "p" / "src" / "hilmpc_model.c").is_file()
    assert (tmp_path / "p" / "README.md").read_text().count("hilmpc_step") >= 1
    # a build that fails is one line naming its first error; the output is kept in a log
    from hilmpc.errors import RunFailure

    params = tmp_path / "p" / "src" / "hilmpc_params.c"
    params.write_text(params.read_text() + "\nthis is not C;\n")
    with pytest.raises(RunFailure, match=r"failed: .*error.*build\.log") as failure:
        build(tmp_path / "p", cflags="-O0", target="libhilmpc.a")
    assert "\n" not in str(failure.value)
    assert "this is not C" in (tmp_path / "p" / "build.log").read_text()
    capsys.readouterr()
    code = main(["codegen", str(ROOT / "scenarios/stick_slip.toml"), "--out",
                 str(tmp_path / "r")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "hil" in err
    assert not (tmp_path / "r").exists()
    code = main(["codegen", str(s), "--out", str(tmp_path / "s"), "--no-build",
                 "--set", "hil.estimator=particle"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "hil.estimator" in err and not (tmp_path / "s").exists()
    # the FMU is a build
    code = main(["codegen", str(s), "--out", str(tmp_path / "t"), "--no-build", "--fmu"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "--fmu" in err
    assert not (tmp_path / "t").exists()


def test_bench_command_runs(capsys):
    assert main(["bench", str(ROOT / "scenarios/hil_phases.toml"), "--steps", "3000",
                 "--rt", "--set", "simulation.duration=1.0", "--set",
                 "simulation.analysis_start=0.5"]) == 0
    out = capsys.readouterr().out
    assert "p99" in out and "Python" not in out  # the step exists once: no Python step
    # the MHE's window QP (hil_phases' estimator) counted with its iterations and cap
    assert "MHE window QP (a bound active on the window) solved in" in out
    assert "(cap 2 n + 10)" in out
    # three passes of the 1000-period recording: the least time of each step over them
    assert "its least thread CPU over 3 passes of the recording" in out
    # --rt: the recording through the real-time loop, one record per period
    assert "real-time loop hilmpc_rt (1000 periods of 1000 us): wake-up latency p50" in out


def test_constrained_bench_reports_the_qp_and_the_parts(capsys):
    """With the drive limits scaled down (--tight) the MPC solves its QP in most
    steps; the bench says how many, and times the step's parts on the thread CPU clock."""
    import json

    assert main(["bench", str(ROOT / "scenarios/hil_phases.toml"), "--steps", "2000",
                 "--tight", "0.05", "--json", "--cflags=-O1", "--set",
                 "simulation.duration=1.0", "--set", "simulation.analysis_start=0.5"]) == 0
    r = json.loads(capsys.readouterr().out)
    c = r["c"]
    assert r["cflags"] == "-O1"  # the build's flags, said with the figures
    assert r["tight"] == 0.05 and c["qp_fraction"] >= 0.5
    assert 0 < c["cpu_p50_us"] <= c["cpu_p99_us"] <= c["cpu_max_us"]
    # two passes of the 1000-period recording: each step's least time over them
    assert c["passes"] == 2 and r["recorded_steps"] == 1000
    assert 0 < c["cpu_least_p99_us"] <= c["cpu_least_max_us"] <= c["cpu_max_us"]
    assert c["cpu_least_mean_us"] <= c["cpu_mean_us"]
    assert 0 < c["qp_cpu_p99_us"] <= c["cpu_max_us"]
    for part in ("estimation", "prediction", "o2"):
        assert 0 < c[f"{part}_cpu_p99_us"] <= c[f"{part}_cpu_max_us"] <= c["cpu_max_us"]


def test_bench_with_flags_the_compiler_refuses_fails_in_one_line(capsys):
    """A --cflags the compiler refuses: one line naming the compiler's first error, exit
    1 (a failed build, not bad input of ours), no traceback."""
    assert main(["bench", str(ROOT / "scenarios/hil_phases.toml"), "--steps", "10",
                 "--cflags=-fno-such-flag-hilmpc"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hilmpc: failed:")
    assert "no-such-flag-hilmpc" in err[0]


def test_the_real_time_loop_runs_the_step_on_the_clock(torsion, tmp_path):
    """Hilmpc_rt paces hilmpc_step by absolute clock_nanosleep, one record of
    the replay file per control period. Its setpoints are the replay's up to the first
    period it missed (an overrun: the drive held, the controller told by hilmpc_miss), all
    finite and within the drive's limit; the summary reports the wake-up latency
    quantiles, matching the histogram it writes. Run without privileges (as root: under
    setpriv as nobody), SCHED_FIFO is refused and said, in the summary and on stderr, and
    the loop runs anyway. Bad input: one line, exit 2."""
    from hilmpc.bench import rt_loop

    sc, project, rec = torsion
    replayed = _replay(project, rec)
    periods = 600
    work = Path(tempfile.mkdtemp(prefix="hilmpc_rt."))  # readable by an unprivileged user
    try:
        work.chmod(0o777)
        shutil.copy(project / "hilmpc_rt", work)
        rec.write_inputs(work / "recorded.txt")
        (work / "recorded.txt").chmod(0o644)
        loop = rt_loop(work, work / "recorded.txt", periods,
                       ("-o", str(work / "out.txt"), "-H", str(work / "hist.txt")))
        assert loop["periods"] == periods
        assert loop["period_us"] == pytest.approx(1e6 / sc.hil.controller_rate)
        assert loop["steps"] + loop["missed"] == periods and loop["lost"] == 0
        assert 0 <= loop["wake_p50_us"] <= loop["wake_p99_us"] <= loop["wake_p999_us"] \
            <= loop["wake_max_us"]
        hist = np.loadtxt(work / "hist.txt", ndmin=2)
        assert hist[:, 1].sum() == loop["steps"]
        woken = np.repeat(hist[:, 0] + 1, hist[:, 1].astype(int))  # upper bin edges [us]
        assert np.quantile(woken, 0.99, method="inverted_cdf") == loop["wake_p99_us"]
        out = np.loadtxt(work / "out.txt", ndmin=2)
        assert out.shape == (periods, 2)
        status = out[:, 1]
        first_miss = int(np.argmax(status < 0)) if (status < 0).any() else periods
        assert (status < 0).sum() == loop["missed"] and first_miss > 0
        np.testing.assert_allclose(out[:first_miss, 0], replayed[:first_miss, 0],
                                   rtol=1e-12, atol=1e-9)
        limit = sc.hil.stand.actuator.torque_limit
        assert np.all(np.isfinite(out[:, 0])) and np.all(np.abs(out[:, 0]) <= limit)
        for field in ("sched_fifo", "mlockall"):
            refused = loop[field] != "yes"
            assert loop[field] == "yes" or loop[field].startswith("no(")
            assert refused == any(field.replace("sched_fifo", "SCHED_FIFO") in line
                                  for line in loop["refused"])
        # without privileges
        unprivileged = (["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups",
                         "--inh-caps=-all"] if os.geteuid() == 0 else ["prlimit", "--rtprio=0"])
        proc = subprocess.run([*unprivileged, str(work / "hilmpc_rt"), "-n", "50",
                               str(work / "recorded.txt")], capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        assert " sched_fifo no(" in proc.stdout and "SCHED_FIFO priority 80 refused" in \
            proc.stderr and " periods 50 " in proc.stdout
        for bad in (["-n", "0"], ["-p", "200"], ["-c", "x"], [str(work / "none.txt")], []):
            proc = subprocess.run([str(work / "hilmpc_rt"), *bad, *(
                [str(work / "recorded.txt")] if bad and bad[0].startswith("-") else [])],
                                  capture_output=True, text=True)
            assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, bad
    finally:
        shutil.rmtree(work)


def _free_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rig(project: Path):
    port = _free_port()
    proc = subprocess.Popen([str(project / "hilmpc_rig"), str(port)], stdout=subprocess.PIPE,
                            text=True)
    assert proc.stdout.readline().startswith("ready")
    return proc, port


def _rig_counts(out: str) -> dict:
    """hilmpc_rig's exit line, ``name count ...``, as a dict."""
    words = out.split()
    return dict(zip(words[::2], map(int, words[1::2]), strict=True))


def _udp_run(sc, project, faults=None, timeout_s=0.5):
    """A HIL run over loopback against hilmpc_rig. The setpoint timeout is long against the
    round trip (tens of microseconds) so that a loaded CI machine loses nothing by itself;
    every lost datagram is an injected one."""
    from hilmpc.rig.udp import UdpLink

    proc, port = _rig(project)
    link = UdpLink(sc, ("127.0.0.1", port), faults, timeout_s=timeout_s)
    try:
        result = run_mode(sc, controller_factory=lambda *_: link)
    finally:
        link.close(bye=True)
    out, _ = proc.communicate(timeout=10)
    return result, link.counters, _rig_counts(out)


def test_udp_rig_link_gives_the_in_process_result(torsion):
    """The rig program over loopback UDP, nothing lost: the in-process C result."""
    sc, project, _ = torsion
    udp, counters, rig = _udp_run(sc, project)
    local = run_mode(sc, controller_factory=c_controller_factory(project))
    assert udp.stable and counters.missing_periods == 0 and rig["malformed"] == 0
    assert rig["received"] == 2000 and rig["gaps"] == 0
    for key in ("bit_speed", "interface_torque", "actuator_torque"):
        np.testing.assert_allclose(udp.signals[key], local.signals[key], rtol=0, atol=1e-9)


def test_udp_rig_link_with_lost_and_corrupted_datagrams(torsion):
    """5 % of measurements dropped, 1 % corrupted, 2 % re-sent out of order, 2 % of
    setpoints dropped: every fault counted on the side that sees it, the run stays stable
    and close to the lossless one."""
    from hilmpc.hil.fidelity import j_scores
    from hilmpc.rig.udp import LinkFaults

    sc, project, _ = torsion
    faults = LinkFaults(drop_measurement=0.05, corrupt_measurement=0.01,
                        resend_old_measurement=0.02, drop_setpoint=0.02, seed=7)
    lossy, c, rig = _udp_run(sc, project, faults, timeout_s=0.05)
    clean = run_mode(sc, controller_factory=c_controller_factory(project))
    assert lossy.stable and not lossy.info["safe_mode"]
    assert c.dropped_measurements > 50 and c.corrupted_measurements > 5
    assert rig["malformed"] == c.corrupted_measurements  # the CRC caught every one
    # a re-sent measurement is a duplicate at the rig, or, if it fills a gap, answered late
    assert rig["duplicates"] + c.late_or_duplicate_setpoints == c.resent_old_measurements
    assert rig["gaps"] + c.late_or_duplicate_setpoints == \
        c.dropped_measurements + c.corrupted_measurements
    assert c.missing_periods == c.dropped_measurements + c.corrupted_measurements + \
        c.dropped_setpoints
    assert j_scores(clean.signals["bit_speed"], lossy.signals["bit_speed"])["J2"] < 0.05


def test_watchdog_stops_the_actuator_when_the_rig_is_silent(torsion):
    """No rig at the address: the last setpoint is held for the watchdog time (20 ms),
    then every effort ramps to zero at the drive's rate limit and stays there."""
    from hilmpc.rig.udp import UdpLink

    sc, _, _ = torsion
    link = UdpLink(sc, ("127.0.0.1", _free_port()), timeout_s=0.002)
    cmds = [link.step(k * 1e-3, k * 1e-3, [0.0], [sc.operation.rig_speed])[0][0]
            for k in range(200)]
    link.close(bye=False)
    rate = sc.hil.stand.actuator.torque_rate_limit * 1e-3
    assert link.safe_mode and link.counters.watchdog_periods > 0
    assert np.all(np.isfinite(cmds)) and np.all(np.abs(np.diff(cmds)) <= rate + 1e-9)
    assert cmds[-1] == 0.0 and link.counters.missing_periods == 21


def test_moving_horizon_estimator_in_c(tmp_path):
    """The default estimator (MHE over 5 periods) in C: the same setpoints; an off-grid
    sample hands over to the Kalman filter (status bit), never a non-finite command."""
    sc = _scenario("hil_phases", **{"hil.estimator": "mhe"})
    project = tmp_path / "mhe"
    generate(sc, project)
    build(project, cflags=CHECK_CFLAGS, target="hilmpc_replay")
    _, rec = record(sc)
    c = _replay(project, rec)
    assert _relative_error(c, np.array(rec.outputs)) <= 1e-6 and np.all(c[:, -1] == 0)
    rows = np.array(rec.inputs)
    rows[1000, 1] += 0.4e-3  # one sample 0.4 ms off the grid
    (tmp_path / "off.txt").write_text(
        "\n".join(" ".join(f"{v:.17g}" for v in r) for r in rows) + "\n")
    subprocess.run([str(project / "hilmpc_replay"), str(tmp_path / "off.txt"),
                    str(tmp_path / "out.txt")], check=True)
    out = np.loadtxt(tmp_path / "out.txt")
    assert int(out[1000, -1]) & 32 and np.all(np.isfinite(out[:, 0]))


def test_equivalence_with_jitter_and_a_fractional_delay(tmp_path):
    """Samples off the grid (10.5 ms sensor delay plus 0-2 ms jitter): the full Riccati
    recursion and the interpolated measurement, replayed as in the loop."""
    sc = _scenario("hil_phases", **{"hil.stand.delays.sensor": 0.0105,
                                    "hil.stand.delays.jitter": 0.002})
    project = tmp_path / "jitter"
    generate(sc, project)
    build(project, cflags=CHECK_CFLAGS, target="hilmpc_replay")
    _, rec = record(sc)
    assert _relative_error(_replay(project, rec), np.array(rec.outputs)) <= 1e-6


def test_retuning_rewrites_only_the_parameters(torsion, tmp_path, capsys):
    """A new move weight changes the MPC matrices, not the generated functions: the
    project is retuned in place and replays the loop's retuned controller."""
    sc, project, _ = torsion
    tuned = tmp_path / "tuned"
    shutil.copytree(project, tuned)
    model = (tuned / "src/hilmpc_model.c").read_bytes()
    sc2 = sc.model_copy(deep=True)
    sc2.hil.mpc_move_weight = 3e-3
    generate(sc2, tuned, params_only=True)
    assert (tuned / "src/hilmpc_model.c").read_bytes() == model
    build(tuned, target="hilmpc_replay")
    _, rec = record(sc2)
    assert _relative_error(_replay(tuned, rec), np.array(rec.outputs)) <= 1e-6
    sc3 = sc.model_copy(deep=True)
    sc3.hil.mpc_horizon = 10  # a new problem size: refused
    with pytest.raises(Exception, match="without --params-only"):
        generate(sc3, tuned, params_only=True)


def test_parameters_of_another_model_are_refused(torsion, tmp_path):
    """A parameter set carries the hash of the model it was generated for; the
    parameters of another stand model with the same sizes (one controller substep instead
    of two) compile into the project but hilmpc_init refuses them, in one line."""
    sc, project, _ = torsion
    other = tmp_path / "other"
    sc2 = sc.model_copy(deep=True)
    sc2.hil.controller_substeps = 1
    generate(sc2, other)
    assert _parameter_sizes(other) == _parameter_sizes(project)  # the same hilmpc_params
    assert _parameter_sizes(other, hashed=True) != _parameter_sizes(project, hashed=True)
    mixed = tmp_path / "mixed"
    shutil.copytree(project, mixed)
    shutil.copy(other / "src/hilmpc_params.c", mixed / "src/hilmpc_params.c")
    # the copied parameters are newer than their object: make compiles them alone
    build(mixed, cflags="-O2 -Werror", target="hilmpc_replay")
    run = subprocess.run([str(mixed / "hilmpc_replay"), "/dev/null", str(tmp_path / "o.txt")],
                         capture_output=True, text=True)
    assert run.returncode == 2
    assert run.stderr.strip() == ("hilmpc_init: the parameters were generated for another "
                                  "model (their model_hash is not this project's "
                                  "HILMPC_MODEL_HASH)")


def _parameter_sizes(project: Path, hashed: bool = False) -> list[str]:
    """The sizes of hilmpc_config.h (not the generated functions' work arrays), and with
    ``hashed`` the model hash."""
    text = (project / "include/hilmpc_config.h").read_text()
    return [ln for ln in text.splitlines() if ln.startswith("#define HILMPC_")
            and not ln.startswith("#define HILMPC_SZ_")
            and (hashed or "HILMPC_MODEL_HASH" not in ln)]


def test_run_with_the_fmu_gives_the_metrics_of_the_step(tmp_path):
    """`hilmpc run --controller fmu`: the phases scenario's metrics as with the step
    through ctypes (the default, `--controller c`)."""
    import json

    args = ["--set", "hil.estimator=kalman", "--set", "hil.mpc_solver=qp-daqp",
            "--set", "simulation.duration=1.5", "--set", "simulation.analysis_start=0.75",
            "--quiet"]
    s = str(ROOT / "scenarios/hil_phases.toml")
    assert main(["run", s, "--out", str(tmp_path / "c"), *args]) == 0
    #: --controller fmu, the FMU of the same C through FMPy
    assert main(["run", s, "--controller", "fmu", "--out", str(tmp_path / "f"), *args]) == 0
    c = json.loads((tmp_path / "c" / "metrics.json").read_text())
    fmu = json.loads((tmp_path / "f" / "metrics.json").read_text())
    assert fmu["controller"] == "fmu"
    assert (tmp_path / "f" / "c_controller_4_predictive" / "hilmpc.fmu").is_file()
    for name, run in c["runs"].items():
        for key, value in run["global"].items():
            if key != "window_s":
                assert fmu["runs"][name]["global"][key]["J2"] == pytest.approx(
                    value["J2"], rel=1e-9, abs=1e-12), (name, key)
    assert c["controller"] == "c" and not (tmp_path / "c" / "c_controller_4_predictive").exists()
    # A HIL run writes its time series as .mat too, a struct per run
    import scipy.io

    mat = scipy.io.loadmat(tmp_path / "c" / "timeseries.mat")
    assert {f"phase_{name}" for name in c["runs"]} | {"reference"} <= set(mat)
    csv = np.loadtxt(tmp_path / "c" / "timeseries_4_predictive.csv", delimiter=",",
                     skiprows=1)
    np.testing.assert_allclose(mat["phase_4_predictive"]["bit_speed_rad_s"][0, 0].ravel(),
                               csv[:, 3], rtol=1e-8)
    # the Python step is gone: asking for it is refused in one line (exit 2)
    with pytest.raises(SystemExit) as exc:
        main(["run", s, "--controller", "python", "--out", str(tmp_path / "p"), *args])
    assert exc.value.code == 2


def _largest_difference(a, b) -> float:
    """Largest |a - b| / max(|a|, 1) over every signal of two HIL results."""
    worst = 0.0
    for key, value in a.signals.items():
        x, y = np.asarray(value, float), np.asarray(b.signals[key], float)
        assert x.shape == y.shape, key
        if x.size:
            worst = max(worst, float(np.nanmax(np.abs(x - y) / np.maximum(np.abs(x), 1.0))))
    return worst


@pytest.mark.parametrize("name", ["hil_phases", "hil_axial_phases"])
def test_the_fmu_in_the_loop_gives_the_sil_run(torsion, tmp_path, name):
    """The controller as an FMI 2.0 co-simulation FMU. FMPy's validation finds
    no problem in it; in the HIL loop (through FMPy) every signal equals the SIL run of
    the same C to 1e-9 (torsion with the rock identification, and two channels), the
    identified law too; only the fmi2 functions are exported. A parameter set before
    initialisation acts (a lower torque limit bounds every command), one set after is
    refused, and a step that is not the control period is an error."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    from fmpy.validation import validate_fmu

    from hilmpc.controller.fmu import build_fmu, fmu_controller_factory

    if name == "hil_phases":
        sc, project, _ = torsion
    else:
        sc, project = _scenario(name), tmp_path / "axial"
        generate(sc, project)
        build(project, cflags=CHECK_CFLAGS, target="libhilmpc.so")
    fmu = build_fmu(project, sc, cflags="-O2 -Werror")  # warning-free, -Wall -Wextra
    assert validate_fmu(str(fmu)) == []
    sil = run_mode(sc, controller_factory=c_controller_factory(project))
    box = {}

    def factory(*args):
        box["c"] = fmu_controller_factory(fmu)(*args)
        return box["c"]

    in_loop = run_mode(sc, controller_factory=factory)
    assert sil.stable and in_loop.stable and len(box["c"].status) == len(sil.t)
    assert _largest_difference(sil, in_loop) <= 1e-9
    exported = subprocess.run(["nm", "-D", "--defined-only", str(project / "fmu" / "hilmpc.so")],
                              capture_output=True, text=True, check=True).stdout.split()
    names = [w for w in exported if w.startswith(("fmi", "hilmpc", "hm_", "daqp", "update"))]
    assert names and all(w.startswith("fmi2") for w in names)
    if name != "hil_phases":
        return
    assert box["c"].identified_law() is not None
    # parameters: before initialisation they act, after it they are refused
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu), str(tmp_path / "x")),
                      modelIdentifier="hilmpc", instanceName="check")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    rec = record(sc)[1]
    inputs, free = np.asarray(rec.inputs)[:200], np.asarray(rec.outputs)[:200, 0]
    limit = 0.5 * np.max(np.abs(free))  # binds: the free run's commands go beyond it
    slave.setReal([vr["limit_torque"]], [limit])
    slave.exitInitializationMode()
    with pytest.raises(Exception, match="fmi2SetReal"):
        slave.setReal([vr["limit_torque"]], [2 * limit])
    period = 1.0 / sc.hil.controller_rate
    commands = []
    for k, row in enumerate(inputs):
        slave.setReal([vr["t_sample"], vr["measured_torque"], vr["measured_speed"],
                       vr["rock_torque_bit"], vr["rock_wob"]], list(row[1:6]))
        slave.doStep(currentCommunicationPoint=k * period, communicationStepSize=period)
        commands.append(slave.getReal([vr["command_torque"]])[0])
    assert np.all(np.isfinite(commands))
    assert limit * (1 - 1e-9) <= max(np.abs(commands)) <= limit * (1 + 1e-12)
    with pytest.raises(Exception, match="fmi2DoStep"):
        slave.doStep(currentCommunicationPoint=200 * period,
                     communicationStepSize=0.5 * period)
    slave.terminate()
    slave.freeInstance()


# cmake: the test extra's (the cmake wheel, beside this Python), else the system's
CMAKE = str(Path(sys.executable).with_name("cmake")) \
    if Path(sys.executable).with_name("cmake").is_file() else "cmake"


def test_cmake_build(torsion, tmp_path):
    _, project, _ = torsion
    src = tmp_path / "src"
    shutil.copytree(project, src, ignore=shutil.ignore_patterns("*.o", "libhilmpc.*",
                                                                "hilmpc_replay",
                                                                "hilmpc_bench", "hilmpc_rig",
                                                                "hilmpc_rt"))
    for cmd in ([CMAKE, "-S", str(src), "-B", str(tmp_path / "build"),
                 "-DCMAKE_C_FLAGS=-Werror"],
                [CMAKE, "--build", str(tmp_path / "build"), "-j", "2"]):
        proc = subprocess.run(cmd, capture_output=True, text=True)
        assert proc.returncode == 0, proc.stdout + proc.stderr
    assert (tmp_path / "build" / "hilmpc_rig").is_file()
    assert (tmp_path / "build" / "hilmpc_rt").is_file()
    assert (tmp_path / "build" / "libhilmpc.a").is_file()
    # Installed as a CMake package, a user's project finds and links it
    inst, user = tmp_path / "installed", tmp_path / "user"
    user.mkdir()
    (user / "CMakeLists.txt").write_text(
        "cmake_minimum_required(VERSION 3.13)\nproject(user C)\nfind_package(hilmpc REQUIRED)\n"
        "add_executable(user user.c)\ntarget_link_libraries(user hilmpc::hilmpc)\n")
    (user / "user.c").write_text(
        '#include <stdio.h>\n#include "hilmpc.h"\nstatic hilmpc_controller ctl;\n'
        'int main(void) { int code = hilmpc_init(&ctl, NULL);\n'
        '    puts(hilmpc_strerror(code)); return code; }\n')
    for cmd in ([CMAKE, "--install", str(tmp_path / "build"), "--prefix", str(inst)],
                [CMAKE, "-S", str(user), "-B", str(user / "b"), f"-DCMAKE_PREFIX_PATH={inst}"],
                [CMAKE, "--build", str(user / "b")]):
        proc = subprocess.run(cmd, capture_output=True, text=True)
        assert proc.returncode == 0, proc.stdout + proc.stderr
    run = subprocess.run([str(user / "b" / "user")], capture_output=True, text=True)
    assert run.returncode == 0 and run.stdout.strip() == "no error"


def test_udp_link_paced_to_the_wall_clock(torsion):
    """`realtime`: each period starts at t0 + k T_c; 0.3 s of stand take >= 0.3 s."""
    import time

    from hilmpc.rig.udp import UdpLink

    sc, project, _ = torsion
    proc, port = _rig(project)
    link = UdpLink(sc, ("127.0.0.1", port), realtime=True, timeout_s=0.5)
    t0 = time.monotonic()
    cmds = [link.step(k * 1e-3, k * 1e-3, [0.0], [sc.operation.rig_speed])[0]
            for k in range(300)]
    wall = time.monotonic() - t0
    link.close(bye=True)
    proc.communicate(timeout=10)
    assert wall >= 0.299 and np.all(np.isfinite(cmds))
    assert link.counters.received_setpoints == 300


def test_lateral_channel_equivalence_and_rig_link(tmp_path):
    """Five channels (torsion, lateral force and bending moment in two planes) and the
    rock load cell's two bit moments: the generated project builds warning-free and
    replays the loop's controller; the rig program, with the five channel slots and the
    loads in its datagrams, runs the same loop over UDP (over 0.2 s)."""
    sc = _scenario("hil_lateral_phases", **{"simulation.duration": 0.2,
                                            "simulation.analysis_start": 0.1})
    project = tmp_path / "lateral"
    summary = generate(sc, project)
    assert summary["channels"] == 5
    build(project, cflags=CHECK_CFLAGS, target="hilmpc_replay")
    build(project, cflags=CHECK_CFLAGS, target="hilmpc_rig")
    loop_run, rec = record(sc)
    inputs = np.array(rec.inputs)
    # the load cell: two bit moments, torque and weight on bit, recorded and replayed
    assert inputs.shape[1] == 2 + 2 * 5 + 4
    assert _relative_error(_replay(project, rec), np.array(rec.outputs)) <= 1e-6
    udp, counters, rig = _udp_run(sc, project)
    assert rig["received"] == 200 and rig["malformed"] == 0 and counters.missing_periods == 0
    for key in ("interface_lateral_force_y", "interface_moment_z", "actuator_lateral_force_z",
                "bit_speed"):
        assert _relative_error(udp.signals[key][:, None], loop_run.signals[key][:, None]) \
            <= 1e-6, key


def test_rock_identification_replays_under_sanitizers(tmp_path):
    """On a rock the controller was not told of (the issue's combined case:
    static friction +20 %, kinetic -20 %, decay x2), MHE estimator, over the first
    breakaway (2.5 s): the bit law's parameters are run-time inputs of the generated
    functions; the identification (hm_rock_update) finds the static friction (0.96) and
    the project's replay gives the loop's commands (<= 1e-6), also under ASan/UBSan."""
    sc = _scenario("hil_phases", **{
        "hil.estimator": "mhe", "simulation.duration": 2.5,
        "hil.rock_mismatch.static_friction": 0.2, "hil.rock_mismatch.kinetic_friction": -0.2,
        "hil.rock_mismatch.decay": 1.0})
    project = tmp_path / "rock"
    generate(sc, project)
    header = (project / "include" / "hilmpc_config.h").read_text()
    assert "#define HILMPC_ROCK_ID 1" in header and "#define HILMPC_NR 2" in header
    build(project, cflags="-O2 -Werror", target="hilmpc_replay")
    _, rec = record(sc)
    law, breakaways = rec.inner.identified_law()
    assert breakaways >= 1  # a breakaway was seen, the law moved off the prior
    assert law[0] == pytest.approx(0.96, rel=0.02)
    py = np.array(rec.outputs)
    c = _replay(project, rec)
    # nothing rejected, held or safe; the QP capped at its 50 iterations (status 2, the
    # clipped closed form) may happen where the rate limit binds at a breakaway (once
    # here, at 1.9 s): identically in both
    assert _relative_error(c, py) <= 1e-6 and np.all((c[:, -1].astype(int) & ~2) == 0)
    san = _sanitized_copy(project, tmp_path / "sanitized")
    assert _relative_error(_sanitized_replay(san, rec), py) <= 1e-6


def _hello(sock, port: int, token: int):
    from hilmpc.rig.udp import pack_hello, unpack_welcome

    sock.sendto(pack_hello(token), ("127.0.0.1", port))
    return unpack_welcome(sock.recvfrom(4096)[0])


def test_rig_survives_forged_and_jumping_sequences(torsion):
    """One valid measurement with seq 0xFFFFFFFF made the rig step 4.3e9
    missing periods (it stopped answering), and a future seq, once adopted, made every
    later measurement a duplicate. A jump beyond max_gap is now taken only when the next
    measurement follows it: a stray one is dropped and counted; a real jump (10^6
    periods) resynchronises at once, the controller judging its clock t_k (within the
    rate limit, in safe mode after an outage that long)."""
    import socket
    import time

    from hilmpc.rig.udp import pack_bye, pack_measurement, unpack_setpoint

    sc, project, _ = torsion
    proc, port = _rig(project)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(2.0)
    loads = [6680.0, sc.operation.weight_on_bit]
    w, tc = sc.operation.rig_speed, 1.0 / sc.hil.controller_rate
    rate = sc.hil.stand.actuator.torque_rate_limit * tc * (1 + 1e-9)
    token = 0x5EED
    try:
        assert _hello(sock, port, token) == (token, 0)
        answers = {}
        for seq in [0, 1, 2, 0xFFFFFFFF, 3, 4, 10**6, 10**6 + 1, 10**6 + 2]:
            t0 = time.monotonic()
            t_k = (seq if seq < 10**6 else seq - 10**6 + 5 + 0.5 / tc) * tc
            sock.sendto(pack_measurement(seq, t_k, t_k - 0.01, [0.0], [w], loads, token),
                        ("127.0.0.1", port))
            if seq in (0xFFFFFFFF, 10**6):  # a jump not (yet) followed: no answer
                sock.settimeout(0.2)
                with pytest.raises(TimeoutError):
                    sock.recvfrom(4096)
                sock.settimeout(2.0)
                continue
            got = unpack_setpoint(sock.recvfrom(4096)[0], 1, token)
            assert got is not None and got[0] == seq and time.monotonic() - t0 < 1.0
            answers[seq] = got
        assert abs(answers[3][2][0] - answers[2][2][0]) <= rate  # the stray one not taken
        assert not answers[4][1] & 8
        assert abs(answers[10**6 + 1][2][0] - answers[4][2][0]) <= rate
        assert answers[10**6 + 2][1] & 8  # blind for 0.5 s: safe mode, ramping down
        sock.sendto(pack_bye(token), ("127.0.0.1", port))
        out, _ = proc.communicate(timeout=10)
        counts = _rig_counts(out)
        assert counts["future"] == 2 and counts["received"] == 7 and counts["sessions"] == 1
    finally:
        sock.close()
        proc.kill()
        proc.communicate(timeout=10)


def test_rig_session_refuses_third_processes_and_takes_a_restarted_stand(torsion):
    """A bye from any third process ended the rig, and a second stand got
    nothing from a rig that was not told bye. Now the session's token and address are
    checked: a third process's bye and measurements are foreign (counted, dropped, the
    loop goes on); a second stand is refused while the first is live, and takes the
    session (the controller starting afresh) once the first has been silent beyond the
    watchdog (20 ms)."""
    import socket
    import time

    from hilmpc.rig.udp import pack_bye, pack_measurement, unpack_setpoint

    sc, project, _ = torsion
    proc, port = _rig(project)
    stand, other = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    for s in (stand, other):
        s.settimeout(2.0)
    loads = [6680.0, sc.operation.weight_on_bit]
    w, tc = sc.operation.rig_speed, 1.0 / sc.hil.controller_rate

    def measure(sock, seq, token):
        sock.sendto(pack_measurement(seq, seq * tc, seq * tc - 0.01, [0.0], [w], loads,
                                     token), ("127.0.0.1", port))

    try:
        assert _hello(stand, port, 11) == (11, 0)
        measure(stand, 0, 11)
        first = unpack_setpoint(stand.recvfrom(4096)[0], 1, 11)
        assert _hello(other, port, 22) == (22, 1)  # busy: the first stand is live
        other.sendto(pack_bye(22), ("127.0.0.1", port))  # a third process's bye
        other.sendto(pack_bye(11), ("127.0.0.1", port))  # even with the stolen token
        measure(other, 1, 11)
        measure(stand, 1, 11)
        assert unpack_setpoint(stand.recvfrom(4096)[0], 1, 11)[0] == 1  # still served
        time.sleep(0.1)  # the first stand falls silent: the restarted one takes over
        assert _hello(other, port, 22) == (22, 0)
        measure(other, 0, 22)
        again = unpack_setpoint(other.recvfrom(4096)[0], 1, 22)
        np.testing.assert_array_equal(again[2], first[2])  # the controller afresh
        measure(stand, 2, 11)  # the old session is over
        other.sendto(pack_bye(22), ("127.0.0.1", port))
        out, _ = proc.communicate(timeout=10)
        counts = _rig_counts(out)
        assert counts["foreign"] == 4 and counts["refused"] == 1
        assert counts["sessions"] == 2 and counts["received"] == 3
    finally:
        stand.close()
        other.close()
        proc.kill()
        proc.communicate(timeout=10)


def test_the_stand_takes_a_restarted_rig_back_at_the_next_period(torsion):
    """A restarted rig controller knows no session and dropped the stand's
    measurements as foreign until the stand's watchdog stopped the run. After a period
    without a setpoint the stand now says hello again with its token: the restarted rig
    takes the session (its controller afresh) and the loop is in lock-step at the next
    period; one missing period counted, the watchdog not tripped, every command finite
    and within the drive's limits. A hello to a live rig changes nothing (the period
    after a dropped setpoint, below)."""
    from hilmpc.rig.udp import LinkFaults, UdpLink

    sc, project, _ = torsion
    port = _free_port()

    def start():
        proc = subprocess.Popen([str(project / "hilmpc_rig"), str(port)],
                                stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline().startswith("ready")
        return proc

    tc, w = 1.0 / sc.hil.controller_rate, sc.operation.rig_speed
    loads = [6680.0, sc.operation.weight_on_bit]

    def run(link, restart_at=None):
        nonlocal proc
        answered, commands = [], []
        for k in range(60):
            if k == restart_at:
                proc.kill()
                proc.communicate(timeout=10)
                proc = start()
            before = link.counters.missing_periods
            cmd, _, _ = link.step(k * tc, k * tc - 0.01, [0.0], [w], loads)
            answered.append(link.counters.missing_periods == before)  # a setpoint taken
            commands.append(cmd.copy())
        return np.array(answered), np.array(commands)

    proc = start()
    link = UdpLink(sc, ("127.0.0.1", port), timeout_s=0.2)
    try:
        answered, commands = run(link, restart_at=30)
        assert answered[:30].all() and not answered[30] and answered[31:].all()
        c = link.counters
        assert (c.missing_periods, c.hellos_resent, c.welcomes) == (1, 1, 1)
        assert not link.stopped and c.rejected_setpoints == 0
        assert np.all(np.isfinite(commands)) and np.all(np.abs(commands) <= link.limit)
        link.close(bye=True)
        out, _ = proc.communicate(timeout=10)
        counts = _rig_counts(out)
        assert counts["sessions"] == 1 and counts["received"] == 29
        # a live rig: a dropped setpoint, then a hello of the same session, no restart
        proc = start()
        link = UdpLink(sc, ("127.0.0.1", port), LinkFaults(drop_setpoint=0.05, seed=3),
                       timeout_s=0.2)
        answered, _ = run(link)
        c = link.counters
        # a hello follows every period without a setpoint (but the last)
        assert c.dropped_setpoints >= 1 and c.missing_periods == c.dropped_setpoints
        assert c.hellos_resent == int(np.sum(~answered[:-1])) == c.welcomes
        link.close(bye=True)
        out, _ = proc.communicate(timeout=10)
        counts = _rig_counts(out)
        assert counts["sessions"] == 1 and counts["received"] == 60
    finally:
        link.sock.close()
        proc.kill()
        proc.communicate(timeout=10)


def test_codegen_no_build_needs_no_compiler(tmp_path, monkeypatch, capsys):
    """`codegen --no-build` (a project generated for another machine) ran the
    C compiler to find the unused parameters to mark; they are now found by reading the
    generated definitions, so it runs with nothing on the PATH (the projects every other
    test builds with -Wall -Wextra -Werror carry those marks). Building there fails in one
    line naming the build log."""
    empty = tmp_path / "bin"
    empty.mkdir()
    monkeypatch.setenv("PATH", str(empty))
    out = tmp_path / "project"
    assert main(["codegen", "hil_phases", "--out", str(out), "--no-build"]) == 0
    assert (out / "src" / "hilmpc_model.c").read_text().count("(void)") > 20
    capsys.readouterr()
    code = main(["codegen", "hil_phases", "--out", str(tmp_path / "built")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0 and len(err) == 1 and ("make" in err[0] or "build" in err[0]), err


def test_emulate_without_a_rig_fails_in_one_line(capsys):
    """With no rig listening `hilmpc emulate` exited 0; now one line, exit 1."""
    port = _free_port()
    code = main(["emulate", str(ROOT / "scenarios/hil_phases.toml"), "--udp",
                 f"127.0.0.1:{port}", "--timeout-ms", "2", "--set",
                 "simulation.duration=0.05", "--set", "simulation.analysis_start=0.02"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1 and "no rig controller answers" in err[0], err


def test_stand_rejects_setpoints_beyond_the_drive_limits():
    """A forged setpoint of 1e12 N*m was accepted (only finiteness checked):
    the stand now rejects and counts it, holding the last setpoint."""
    from hilmpc.rig.udp import UdpLink

    sc = _scenario("hil_phases")
    link = UdpLink(sc, ("127.0.0.1", _free_port()), timeout_s=0.001)
    link._receive = lambda k: (k, 0, np.array([1e12]), np.zeros(1), np.zeros(1))
    before = link.last.copy()
    cmd = link.step(0.0, -0.01, [0.0], [sc.operation.rig_speed])[0]
    link.close()
    assert link.counters.rejected_setpoints == 1 and np.array_equal(cmd, before)


TWO_CONTROLLERS = r"""
#include <stdio.h>
#include "ctla.h"
#include "ctlb.h"
/* one controller over a recording (the replay format), written once for both prefixes */
#define RUN(P, U)                                                                         \
    static int run_##P(P##_controller *c, const char *in_path, const char *out_path) {    \
        FILE *in = fopen(in_path, "r"), *out = fopen(out_path, "w");                      \
        double t_k, t_s, eff[U##_NC], spd[U##_NC], loads[U##_NL > 0 ? U##_NL : 1];        \
        double cmd[U##_NC], sh[U##_NC], des[U##_NC];                                      \
        if (!in || !out || P##_init(c, NULL) != 0) return 1;                              \
        while (fscanf(in, "%lf %lf", &t_k, &t_s) == 2) {                                  \
            for (int i = 0; i < U##_NC; ++i) if (fscanf(in, "%lf", &eff[i]) != 1) return 1; \
            for (int i = 0; i < U##_NC; ++i) if (fscanf(in, "%lf", &spd[i]) != 1) return 1; \
            for (int i = 0; i < U##_NL; ++i) if (fscanf(in, "%lf", &loads[i]) != 1) return 1; \
            if (U##_NL > 0) P##_set_loads(c, loads);                                      \
            int status = P##_step(c, t_k, t_s, eff, spd, cmd, sh, des);                    \
            for (int i = 0; i < U##_NC; ++i) fprintf(out, "%.17g ", cmd[i]);              \
            for (int i = 0; i < U##_NC; ++i) fprintf(out, "%.17g ", sh[i]);               \
            for (int i = 0; i < U##_NC; ++i) fprintf(out, "%.17g ", des[i]);              \
            fprintf(out, "%d\n", status);                                                 \
        }                                                                                 \
        fclose(in);                                                                       \
        return fclose(out) != 0;                                                          \
    }
RUN(ctla, CTLA)
RUN(ctlb, CTLB)
static ctla_controller a;
static ctlb_controller b;
int main(int argc, char **argv) {
    if (argc != 5) return 2;
    return run_ctla(&a, argv[1], argv[2]) || run_ctlb(&b, argv[3], argv[4]);
}
"""


def test_two_prefixed_controllers_link_into_one_program(tmp_path, capsys):
    """`hilmpc codegen --prefix`: the torsional and the two-channel controller,
    generated under the prefixes ctla and ctlb, link into one program (each library holds
    DAQP: the linker takes one copy) and each steps exactly as its own replay program;
    a bad prefix is refused in one line."""
    projects, recordings = {}, {}
    for prefix, name in (("ctla", "hil_phases"), ("ctlb", "hil_axial_phases")):
        sc = _scenario(name, **{"simulation.duration": 0.3, "simulation.analysis_start": 0.1})
        projects[prefix] = tmp_path / prefix
        generate(sc, projects[prefix], prefix=prefix)
        build(projects[prefix], cflags=CHECK_CFLAGS, target=f"lib{prefix}.a")
        build(projects[prefix], cflags=CHECK_CFLAGS, target=f"{prefix}_replay")
        _, rec = record(sc)
        recordings[prefix] = tmp_path / f"{prefix}_in.txt"
        rec.write_inputs(recordings[prefix])
        assert not any("hilmpc" in p.name for p in (projects[prefix] / "src").iterdir())
    main_c = tmp_path / "two.c"
    main_c.write_text(TWO_CONTROLLERS)
    subprocess.run(["cc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror",
                    f"-I{projects['ctla'] / 'include'}", f"-I{projects['ctlb'] / 'include'}",
                    str(main_c), str(projects["ctla"] / "libctla.a"),
                    str(projects["ctlb"] / "libctlb.a"), "-lm", "-o", str(tmp_path / "two")],
                   check=True)
    subprocess.run([str(tmp_path / "two"), str(recordings["ctla"]), str(tmp_path / "a.txt"),
                    str(recordings["ctlb"]), str(tmp_path / "b.txt")], check=True)
    for prefix, got in (("ctla", "a.txt"), ("ctlb", "b.txt")):
        own = tmp_path / f"{prefix}_own.txt"
        subprocess.run([str(projects[prefix] / f"{prefix}_replay"), str(recordings[prefix]),
                        str(own)], check=True)
        assert (tmp_path / got).read_text() == own.read_text() != ""
    assert main(["codegen", str(ROOT / "scenarios/hil_phases.toml"), "--out",
                 str(tmp_path / "bad"), "--prefix", "Bad_Prefix"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--prefix" in err and "\n" not in err and not (tmp_path / "bad").exists()


def test_the_c_scanner_blanks_what_is_not_code(tmp_path):
    """The scanner behind the unused-parameter marks: comments (one opened on a
    preprocessor line runs on to the next), string and character literals and continued
    macros are blanked to the same length with their line breaks kept; the brackets left
    pair up, and only the truly unused parameter is marked."""
    from hilmpc.controller.project import _code_only, silence_unused_parameters

    text = ('#define A 1 /* two\n   lines ( { */\n#define B(x) \\\n  { (x) \\\n }\n'
            'static int f(int a, int b) {\n  const char *s = "}{(\\"";\n  char c = \'{\';'
            '  /* ) */ // }\n  (void)s; (void)c;\n  return a;\n}\n')
    code = _code_only(text)
    assert len(code) == len(text) and code.count("\n") == text.count("\n")
    assert code.count("{") == code.count("}") == 1 and code.count("(") == code.count(")")
    assert "lines" not in code and "define" not in code and "\\" not in code
    c = tmp_path / "f.c"
    c.write_text(text)
    assert silence_unused_parameters(c) == 1
    assert "{\n  (void)b;\n" in c.read_text()

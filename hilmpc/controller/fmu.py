"""``hilmpc codegen --fmu``: the generated controller as an FMI 2.0 co-simulation FMU, and
the FMU in the loop of ``hilmpc run --controller fmu`` (through FMPy).

The FMU's variables are one table (:func:`fmu_variables`), from which both the
``modelDescription.xml`` and the C that maps a value reference to the instance's field
(``fmu/hilmpc_fmu_variables.h``) are written; the FMI functions around ``hilmpc_step``
are the template ``c/hilmpc_fmu.c``. The FMI 2.0 headers are taken from the installed
FMPy when the FMU is built (never copied into the package). Layout of ``DIR/P.fmu``
(``P`` the project's prefix, the FMU's model identifier):

    modelDescription.xml
    binaries/linux64/P.so       (darwin64/P.dylib on macOS; only the fmi2 functions
                                exported)

(no ``sources/``: DAQP comes as the casadi build's static library; the generated project
is the source, ``DIR/fmu/`` its wrapper, headers and model description).

One ``fmi2DoStep(t, h)`` is one control period, h the control period: the inputs set
before it are the measurements sampled at ``t_sample`` (a repeated ``t_sample`` is no new
sample), the outputs after it the setpoints computed at ``t_k = t`` (SIL's
:class:`hilmpc.controller.sil.CController` steps the same C with the same inputs).
"""

from __future__ import annotations

import platform
import re
import shutil
import subprocess
import sys
import tempfile
import weakref
import zipfile
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from hilmpc.config.schema import Scenario
from hilmpc.controller.prefix import DEFAULT, rename_text, renamed
from hilmpc.errors import RunFailure

TEMPLATES = Path(__file__).with_name("c")
# units of the variables (FMI: name and SI base units)
UNITS = {"s": {"s": 1}, "N.m": {"kg": 1, "m": 2, "s": -2}, "N": {"kg": 1, "m": 1, "s": -2},
         "rad/s": {"rad": 1, "s": -1}, "m/s": {"m": 1, "s": -1}}
_UNIT_OF = {"torque": "N.m", "force": "N", "lateral_force_y": "N", "lateral_force_z": "N",
            "moment_y": "N.m", "moment_z": "N.m", "speed": "rad/s", "axial_speed": "m/s",
            "lateral_speed_y": "m/s", "lateral_speed_z": "m/s", "tilt_rate_y": "rad/s",
            "tilt_rate_z": "rad/s", "torque_bit": "N.m", "wob": "N", "omega_bit": "rad/s",
            "moment_bit_y": "N.m", "moment_bit_z": "N.m"}


@dataclass(frozen=True)
class FmuVariable:
    """One FMU variable: FMI name, type (Real, Integer, Boolean), causality (input,
    output, parameter), the C lvalue of the instance ``f`` it is, start value, unit and
    description; ``vr`` its value reference (numbered per type)."""

    name: str
    type: str
    causality: str
    c: str
    start: float
    unit: str | None
    description: str
    vr: int = 0


def fmu_variables(scenario: Scenario, params: dict) -> list[FmuVariable]:
    """The FMU's variables for the controller of ``scenario`` (its predictive phase) with
    the default run-time parameters ``params`` (:func:`default_parameters`)."""
    from hilmpc.stand.channels import (
        CHANNEL_SIGNALS,
        EFFORT,
        LOAD_SIGNALS,
        held_loads,
        interface_dofs,
        rock_readings,
    )

    dofs = interface_dofs(scenario)
    loads = [LOAD_SIGNALS[h] for h in held_loads(scenario)] + list(rock_readings(scenario))
    rock_id = "law0" in params and "theta0" in params
    out: list[FmuVariable] = [FmuVariable(
        "t_sample", "Real", "input", "f->t_sample", 0.0, "s",
        "when the measurements were sampled on the stand (a repeated value: no new sample)")]
    efforts = [EFFORT[d] for d in dofs]
    speeds = [CHANNEL_SIGNALS[d][1].removeprefix("interface_") for d in dofs]

    def per_channel(prefix: str, names: list[str], causality: str, field: str,
                    description: str) -> list[FmuVariable]:
        return [FmuVariable(f"{prefix}_{n}", "Real", causality, f"f->{field}[{i}]", 0.0,
                            _UNIT_OF[n], description.format(n.replace("_", " ")))
                for i, n in enumerate(names)]

    out += per_channel("measured", efforts, "input", "efforts", "the coupling's {}")
    out += per_channel("measured", speeds, "input", "speeds", "the specimen top's {}")
    out += per_channel("rock", loads, "input", "loads", "the rock load cell's {}")
    out += per_channel("command", efforts, "output", "command", "the drive's {} setpoint")
    out += per_channel("predicted", speeds, "output", "speed_hat",
                       "the cut's {} predicted to the command's landing time (NaN without "
                       "an estimate)")
    out += per_channel("desired", efforts, "output", "effort_des",
                       "the interface {} the virtual string asks for")
    if rock_id:
        for i, name in enumerate(("static_friction", "kinetic_friction", "decay")):
            out.append(FmuVariable(f"identified_{name}", "Real", "output", f"f->law[{i}]",
                                   float(params["law0"][i]), None,
                                   f"the identified bit-rock law's {name.replace('_', ' ')}"))
    out += [FmuVariable("status", "Integer", "output", "f->status", 0, None,
                        "hilmpc_step's status bits of the last step (hilmpc.h; 0 nominal)"),
            FmuVariable("faults", "Integer", "output", "f->faults", 0, None,
                        "faults counted so far"),
            FmuVariable("qp_calls", "Integer", "output", "f->qp_calls", 0, None,
                        "MPC QPs solved so far (a limit active over the horizon)")]
    if rock_id:
        out.append(FmuVariable("breakaways", "Integer", "output", "f->breakaways", 0, None,
                               "bit breakaways the identification has seen"))
    out.append(FmuVariable("safe_mode", "Boolean", "output", "f->safe_mode", 0, None,
                           "latched safe mode: the commands ramp to zero"))
    for i, d in enumerate(dofs):
        e = EFFORT[d]
        out.append(FmuVariable(f"limit_{e}", "Real", "parameter", f"f->params.limit[{i}]",
                               float(params["limit"][i]), _UNIT_OF[e],
                               f"the drive's {e.replace('_', ' ')} amplitude limit"))
        out.append(FmuVariable(f"rate_{e}", "Real", "parameter", f"f->params.rate[{i}]",
                               float(params["rate"][i]), _UNIT_OF[e],
                               f"the drive's {e.replace('_', ' ')} change limit per "
                               "control period"))
    out += [FmuVariable("nis_limit", "Real", "parameter", "f->params.nis_limit",
                        float(params["nis_limit"]), None,
                        "the innovation monitor's limit (window mean of the NIS)"),
            FmuVariable("nis_gate", "Real", "parameter", "f->params.nis_gate",
                        float(params["nis_gate"]), None,
                        "a sample's NIS beyond it: an outlier, not used"),
            FmuVariable("blind_time", "Real", "parameter", "f->params.blind_time",
                        float(params["blind_time"]), "s",
                        "no good sample for longer: safe mode"),
            FmuVariable("max_gap", "Integer", "parameter", "f->max_gap",
                        int(params["max_gap"]), None,
                        "a sample gap longer [control periods]: safe mode"),
            FmuVariable("constrained", "Boolean", "parameter", "f->params.constrained",
                        int(params["constrained"]), None,
                        "the drive limits as MPC constraints (else the commands clipped)")]
    counters: dict[str, int] = {}
    numbered = []
    for v in out:
        numbered.append(FmuVariable(**{**v.__dict__, "vr": counters.get(v.type, 0)}))
        counters[v.type] = counters.get(v.type, 0) + 1
    return numbered


def variables_header(variables: list[FmuVariable], guid: str) -> str:
    """``hilmpc_fmu_variables.h``: per FMI type, the instance field of a value reference
    and whether it may be set now (inputs always, parameters before initialisation)."""
    settable = {"input": "1", "parameter": "!f->initialized", "output": "0"}
    ctype = {"Real": "double", "Integer": "fmi2Integer", "Boolean": "fmi2Boolean"}
    lines = ["/* Written by `hilmpc codegen --fmu` with modelDescription.xml: the FMU's",
             " * variables by value reference. */", f"#define HILMPC_FMU_GUID \"{guid}\"", ""]
    for kind, fn in (("Real", "real_ref"), ("Integer", "integer_ref"),
                     ("Boolean", "boolean_ref")):
        lines += [f"static {ctype[kind]} *{fn}(hilmpc_fmu *f, fmi2ValueReference vr, "
                  "int *settable) {", "    switch (vr) {"]
        for v in (v for v in variables if v.type == kind):
            lines.append(f"    case {v.vr}: if (settable) *settable = "
                         f"{settable[v.causality]}; return &{v.c}; /* {v.name} */")
        lines += ["    default: break;", "    }", "    (void)f;", "    return NULL;", "}", ""]
    return "\n".join(lines)


def model_description(variables: list[FmuVariable], guid: str, identifier: str,
                      scenario_name: str, period: float, version: str) -> str:
    """The FMI 2.0 ``modelDescription.xml`` of the FMU."""
    def start(v: FmuVariable) -> str:
        if v.type == "Boolean":
            return "true" if v.start else "false"
        return repr(int(v.start)) if v.type == "Integer" else repr(float(v.start))

    rows = []
    for v in variables:
        variability = "fixed" if v.causality == "parameter" else "discrete"
        initial = ' initial="exact"' if v.causality != "input" else ""
        unit = f' unit="{v.unit}"' if v.unit else ""
        rows.append(f'    <ScalarVariable name="{v.name}" valueReference="{v.vr}" '
                    f'causality="{v.causality}" variability="{variability}"{initial} '
                    f'description={quoteattr(v.description)}>\n'
                    f'      <{v.type} start="{start(v)}"{unit}/>\n    </ScalarVariable>')
    outputs = [f'      <Unknown index="{i + 1}"/>' for i, v in enumerate(variables)
               if v.causality == "output"]
    units = []
    for name, base in UNITS.items():
        attrs = " ".join(f'{k}="{e}"' for k, e in base.items())
        units.append(f'    <Unit name="{name}"><BaseUnit {attrs}/></Unit>')
    return "\n".join([
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="2.0" modelName={quoteattr(scenario_name)} '
        f'guid="{guid}" description="hilmpc predictive HIL controller (O3, O1, O2)" '
        f'generationTool="hilmpc {version}" variableNamingConvention="structured" '
        'numberOfEventIndicators="0">',
        f'  <CoSimulation modelIdentifier="{identifier}" '
        'canHandleVariableCommunicationStepSize="false" canGetAndSetFMUstate="true" '
        'canSerializeFMUstate="false" providesDirectionalDerivative="false"/>',
        "  <UnitDefinitions>", *units, "  </UnitDefinitions>",
        f'  <DefaultExperiment startTime="0" stepSize="{period!r}"/>',
        "  <ModelVariables>", *rows, "  </ModelVariables>",
        "  <ModelStructure>", "    <Outputs>", *outputs, "    </Outputs>",
        "  </ModelStructure>", "</fmiModelDescription>", ""])


def _fmi_headers() -> Path:
    try:
        import fmpy
    except ImportError:
        raise RunFailure("codegen --fmu needs FMPy for the FMI 2.0 headers: "
                         "pip install 'hilmpc[fmu]'") from None
    return Path(fmpy.__file__).with_name("c-code")


def _platform() -> tuple[str, str]:
    """(FMI binaries folder, shared library suffix) of this machine."""
    if sys.platform.startswith("linux") and platform.architecture()[0] == "64bit":
        return "linux64", ".so"
    if sys.platform == "darwin":
        return "darwin64", ".dylib"
    raise RunFailure(f"codegen --fmu builds on Linux and macOS (64-bit), not {sys.platform}")


def build_fmu(project: Path, scenario: Scenario, prefix: str = DEFAULT,
              cc: str = "cc", cflags: str = "-O2") -> Path:
    """Build ``project/P.fmu`` from the generated project (``generate(scenario,
    project, prefix=P)``); returns its path. Written atomically (a temporary file renamed
    when complete)."""
    from hilmpc.controller.functions import default_parameters
    from hilmpc.controller.project import build_controller, controller_scenario
    from hilmpc.version import __version__

    headers = _fmi_headers()
    binaries, suffix = _platform()
    scenario = controller_scenario(scenario)
    project = Path(project)
    config = (project / "include" / renamed("hilmpc_config.h", prefix)).read_text()
    found = re.search(r"MODEL_HASH\s+UINT64_C\((0x[0-9a-fA-F]+)\)", config)
    if not found:
        raise RunFailure(f"{project}: not a generated hilmpc project (no model hash)")
    guid = found.group(1)
    params = default_parameters(build_controller(scenario), scenario)
    variables = fmu_variables(scenario, params)
    fmu_dir = project / "fmu"
    if fmu_dir.exists():
        shutil.rmtree(fmu_dir)
    fmu_dir.mkdir()
    for name in ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"):
        shutil.copy(headers / name, fmu_dir / name)
    wrapper = (TEMPLATES / "hilmpc_fmu.c").read_text()
    vars_h = variables_header(variables, guid)
    if prefix != DEFAULT:
        wrapper, vars_h = rename_text(wrapper, prefix), rename_text(vars_h, prefix)
    (fmu_dir / renamed("hilmpc_fmu.c", prefix)).write_text(wrapper)
    (fmu_dir / renamed("hilmpc_fmu_variables.h", prefix)).write_text(vars_h)
    xml = model_description(variables, guid, prefix, scenario.name,
                            1.0 / scenario.hil.controller_rate, __version__)
    (fmu_dir / "modelDescription.xml").write_text(xml)
    library = fmu_dir / f"{prefix}{suffix}"
    sources = sorted((project / "src").glob("*.c")) + [fmu_dir / renamed("hilmpc_fmu.c",
                                                                          prefix)]
    cmd = [*cc.split(), "-std=c99", "-Wall", "-Wextra", *cflags.split(), "-fPIC", "-shared",
           "-fvisibility=hidden", f"-I{project / 'include'}", f"-I{project / 'src'}",
           f"-I{fmu_dir}", *map(str, sources), str(project / "external/daqp/libdaqpstat.a"),
           *(["-Wl,--exclude-libs,ALL"] if suffix == ".so" else []), "-lm",
           "-o", str(library)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True)
    except FileNotFoundError:
        raise RunFailure(f"codegen --fmu needs a C compiler ({cc}) on the PATH") from None
    if proc.returncode != 0:
        (project / "build.log").write_text(proc.stdout + proc.stderr)
        first = next((ln for ln in proc.stderr.splitlines() if "error" in ln),
                     proc.stderr.strip().splitlines()[0] if proc.stderr.strip() else "")
        raise RunFailure(f"the FMU's C build failed ({project / 'build.log'}): {first}")
    target = project / f"{prefix}.fmu"
    fd, tmp_name = tempfile.mkstemp(prefix=f".{prefix}.fmu.", dir=project)
    tmp = Path(tmp_name)
    try:
        with open(fd, "wb") as fh, zipfile.ZipFile(fh, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("modelDescription.xml", xml)
            z.write(library, f"binaries/{binaries}/{prefix}{suffix}")
        tmp.replace(target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return target


class FmuController:
    """The controller FMU in the loop, through FMPy's FMU 2.0 slave: a
    :class:`hilmpc.stand.interface.StandController` like
    :class:`hilmpc.controller.sil.CController` (each step sets the inputs, one ``doStep``
    of one control period at t_k, and reads the outputs)."""

    def __init__(self, fmu: Path, nc: int, held: tuple[str, ...] = (),
                 rock_signals: tuple[str, ...] = ()):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        md = read_model_description(str(fmu))
        self._dir = extract(str(fmu))
        self._slave = FMU2Slave(guid=md.guid, unzipDirectory=self._dir,
                                modelIdentifier=md.coSimulation.modelIdentifier,
                                instanceName="hilmpc")
        self._slave.instantiate()
        self._slave.setupExperiment(startTime=0.0)
        self._slave.enterInitializationMode()
        self._slave.exitInitializationMode()
        weakref.finalize(self, _close, self._slave, self._dir)
        self.period = float(md.defaultExperiment.stepSize)
        self.nc, self.held, self.rock_signals = nc, held, rock_signals
        by = {v.name: v for v in md.modelVariables}
        io = [v for v in md.modelVariables if v.type == "Real"]

        def refs(causality: str, prefix: str) -> list[int]:
            return [v.valueReference for v in io
                    if v.causality == causality and v.name.startswith(prefix)]

        self._t_sample = [by["t_sample"].valueReference]
        self._inputs = refs("input", "measured_")
        self._loads = refs("input", "rock_")
        self._outputs = refs("output", "command_") + refs("output", "predicted_") + \
            refs("output", "desired_")
        self._law = refs("output", "identified_")
        self._counters = [by[n].valueReference for n in ("faults",)]
        self._breakaways = [by["breakaways"].valueReference] if "breakaways" in by else []
        self._safe = [by["safe_mode"].valueReference]
        self.status: list[int] = []
        self._status = [by["status"].valueReference]

    def step(self, t_k: float, t_sample: float, efforts, speeds, loads=None):
        s = self._slave
        s.setReal(self._t_sample, [float(t_sample)])
        s.setReal(self._inputs, [*map(float, np.atleast_1d(efforts)),
                                 *map(float, np.atleast_1d(speeds))])
        if self._loads and loads is not None:
            s.setReal(self._loads, [float(v) for v in np.atleast_1d(loads)])
        s.doStep(currentCommunicationPoint=float(t_k), communicationStepSize=self.period)
        out = np.array(s.getReal(self._outputs))
        self.status.append(int(s.getInteger(self._status)[0]))
        n = self.nc
        return out[:n].copy(), out[n:2 * n].copy(), out[2 * n:].copy()

    @property
    def faults(self) -> int:
        return int(self._slave.getInteger(self._counters)[0])

    @property
    def safe_mode(self) -> bool:
        return bool(self._slave.getBoolean(self._safe)[0])

    def identified_law(self) -> tuple[np.ndarray, int] | None:
        if not self._law:
            return None
        return (np.array(self._slave.getReal(self._law)),
                int(self._slave.getInteger(self._breakaways)[0]))


def _close(slave, directory: str) -> None:
    try:
        slave.terminate()
        slave.freeInstance()
    finally:
        shutil.rmtree(directory, ignore_errors=True)


def fmu_controller_factory(fmu: Path):
    """A ``run_hil`` controller factory that runs the controller FMU."""
    def factory(scenario, software_step, emulator):
        from hilmpc.stand.channels import held_loads, interface_dofs, rock_readings

        return FmuController(fmu, len(interface_dofs(scenario)), held_loads(scenario),
                             rock_readings(scenario))
    return factory

"""``hilmpc codegen``: render the predictive controller of a scenario as a self-contained
C99 project (the acados pattern: a problem description rendered to a C project with its
own build files).

DIR/
  include/hilmpc.h           the C API (init with a parameter struct, step, reset, status)
  src/hilmpc_controller.c    the step logic (hand-written, shipped with the package)
  src/hilmpc_model.c/.h      the CasADi-generated functions (hilmpc.controller.functions)
  include/hilmpc_config.h    sizes, fixed at generation (public: hilmpc.h needs only include/)
  include/daqp/, external/daqp/  DAQP (the O2 QP's solver): headers, static library and
                             licence, from the installed casadi (hilmpc.controller.daqp)
  src/hilmpc_qp.c/.h         the O2 QP's blocks solved by DAQP, its workspace in the struct
  src/hilmpc_params.c        the default run-time parameters (tuning, initial state)
  programs/                  hilmpc_replay (recorded measurements in, setpoints out),
                             hilmpc_bench (timing), hilmpc_rig (the UDP rig link),
                             hilmpc_rt (the real-time loop; its I/O in hilmpc_rt_io.h,
                             shipped as a replay of recorded measurements)
  Makefile, CMakeLists.txt, README.md, scenario.resolved.toml
"""

from __future__ import annotations

import hashlib
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

from hilmpc.config.schema import Scenario
from hilmpc.control.estimation import mhe_iterations
from hilmpc.control.rock_identification import MEMORY
from hilmpc.control.stand_mpc import daqp_iterations
from hilmpc.controller.daqp import copy_daqp
from hilmpc.controller.design import HELD_LIMIT, MAX_TICKS
from hilmpc.controller.functions import (
    BIG,
    controller_functions,
    default_parameters,
    work_sizes,
)
from hilmpc.controller.observer import NIS_WINDOW
from hilmpc.controller.params import params_source
from hilmpc.controller.prefix import DEFAULT, apply_prefix, check_prefix, renamed
from hilmpc.errors import InputError

TEMPLATES = Path(__file__).with_name("c")


def controller_scenario(scenario: Scenario) -> Scenario:
    """The scenario of the controller to generate: itself if ``hil.mode = "predictive"``,
    else its first predictive phase."""
    from hilmpc.config.phases import hil_phases

    if scenario.kind != "hil" or scenario.hil is None or scenario.hil.stand is None:
        raise InputError(None, "kind", "codegen needs a hil scenario with a stand")
    for _, sc in hil_phases(scenario):
        if sc.hil.mode == "predictive":
            return sc
    raise InputError(None, "hil.mode", "codegen needs a predictive controller "
                     "(hil.mode or a hil.phases entry = \"predictive\")")


def build_controller(scenario: Scenario):
    """The design of the scenario's predictive controller
    (:class:`hilmpc.controller.design.ControllerDesign`), from which the project is generated."""
    from hilmpc.controller.design import ControllerDesign
    from hilmpc.stand.emulator import emulator, software_string

    sw, _ = software_string(scenario)
    return ControllerDesign(scenario, sw, emulator)


def _config_header(ctl, sizes: dict, model_source: bytes) -> tuple[str, int]:
    """(hilmpc_config.h, model hash): the sizes fixed at generation, and a 64-bit hash of
    the generated functions and those sizes, which a parameter set must carry
    (``model_hash``) for ``hilmpc_init`` to take it."""
    hist = ctl.n_a + ctl.sampling_periods + ctl.max_gap + 8  # what a gap up to max_gap needs
    o3 = ctl.o3
    blocks = ctl.o2.blocks
    block_of = np.zeros(ctl.nc, int)
    for b, channels in enumerate(blocks):
        block_of[channels] = b
    sizes_b = [len(ch) * ctl.horizon for ch in blocks]
    nze = o3.mhe.H.shape[0] if o3.mhe is not None else 1  # the MHE's window QP
    rows = [("NC", ctl.nc), ("NY", 2 * ctl.nc), ("NX", o3.x.size), ("NXA", o3.xa.size),
            ("NSW", ctl.x_sw.size), ("NL", len(ctl.held) + len(ctl.rock_signals)),
            ("NH", len(ctl.held)), ("NR", len(ctl.rock_signals)),
            ("ROCK_ID", int(o3.identifier is not None)), ("NMEM", o3.identifier.mem0.size
                                                       if o3.identifier is not None
                                                       else len(MEMORY)),
            ("MEAS_TORQUE", int(o3.measured_torque)),
            ("TQ_HIST", o3.n_hist), ("HORIZON", ctl.horizon),
            ("NZ", ctl.nc * ctl.horizon),
            ("QPB", len(blocks)), ("QPN", max(sizes_b + [nze])),
            ("QPM", max([2 * n for n in sizes_b] + [nze])),
            ("MHE_ITER_CAP", mhe_iterations(nze)),
            ("QP_BLOCK_OF", "{" + ", ".join(map(str, block_of)) + "}"),
            ("QP_ITER_CAP", "{" + ", ".join(str(daqp_iterations(n)) for n in sizes_b) + "}"),
            ("HIST", hist), ("NIS_WINDOW", NIS_WINDOW), ("HELD_LIMIT", HELD_LIMIT),
            ("MAX_TICKS", repr(float(MAX_TICKS))), ("QP_INF", repr(BIG)),
            ("MHE", int(o3.mhe is not None)),
            ("MHE_N", o3.mhe.N if o3.mhe is not None else 1),
            ("NZE", nze),
            ("SZ_ARG", sizes["arg"]),
            ("SZ_RES", sizes["res"]), ("SZ_IW", max(sizes["iw"], 1)),
            ("SZ_W", max(sizes["w"], 1))]
    body = "\n".join(f"#define HILMPC_{k} {v}" for k, v in rows)
    model_hash = int(hashlib.sha256(model_source + body.encode()).hexdigest()[:16], 16)
    body += f"\n#define HILMPC_MODEL_HASH UINT64_C(0x{model_hash:016x})"
    return ("/* Sizes of the generated controller (fixed at generation). */\n"
            "#ifndef HILMPC_CONFIG_H\n#define HILMPC_CONFIG_H\n#include <stdint.h>\n" + body +
            "\n#endif\n", model_hash)


_NOT_CODE = re.compile(r"""
    ^[ \t]*\#(?:\\\n|/\*.*?(?:\*/|\Z)|[^\n])*  # a preprocessor line (continued with a
                                  # backslash or by a block comment)
  | /\*.*?(?:\*/|\Z)              # a block comment (to the end if unclosed)
  | //[^\n]*                      # a line comment
  | "(?:\\.|[^"\\])*(?:"|\Z)      # a string literal
  | '(?:\\.|[^'\\])*(?:'|\Z)      # a character literal
""", re.MULTILINE | re.DOTALL | re.VERBOSE)


def _code_only(text: str) -> str:
    """``text`` with its comments, string and character literals and preprocessor lines
    blanked (same length, line breaks kept: positions stay), for finding braces and
    names in C."""
    return _NOT_CODE.sub(lambda m: re.sub(r"[^\n]", " ", m.group()), text)


def _unconditional(code: str, text: str) -> str:
    """``code`` (:func:`_code_only` of ``text``) with the lines inside preprocessor
    conditionals (``#if`` ... ``#endif``) blanked too: what is certainly compiled."""
    out, depth = [], 0
    for line, original in zip(code.split("\n"), text.split("\n"), strict=True):
        directive = original.lstrip()
        if directive.startswith("#"):
            word = directive[1:].lstrip().split(maxsplit=1)[:1]
            depth += {"if": 1, "ifdef": 1, "ifndef": 1, "endif": -1}.get(
                word[0] if word else "", 0)
        out.append(" " * len(line) if depth > 0 else line)
    return "\n".join(out)


def _pairs(code: str, open_: str, close: str) -> dict[int, int]:
    """The index of the matching bracket for every bracket of one kind in ``code``
    (both ways: an opening one maps to its closing one and back)."""
    pairs: dict[int, int] = {}
    stack: list[int] = []
    for m in re.finditer(f"[{re.escape(open_ + close)}]", code):
        if m.group() == open_:
            stack.append(m.start())
        elif not stack:
            raise ValueError("unbalanced brackets in the generated C")
        else:
            j = stack.pop()
            pairs[j], pairs[m.start()] = m.start(), j
    if stack:
        raise ValueError("unbalanced brackets in the generated C")
    return pairs


def silence_unused_parameters(path: Path) -> int:
    """Mark the unused parameters of the generated C functions and the CasADi runtime
    templates (print hooks, the ``mem`` and work arguments) with ``(void)name;`` after the
    opening brace, so that the file is warning-free under -Wall -Wextra without switching
    warnings off. Found without a compiler (``codegen --no-build`` needs none): every
    function definition at file scope, ``name(parameters) {``, whose body does not name a
    parameter outside a preprocessor conditional (a parameter used only in a branch that
    may be compiled out is marked too: the mark is harmless where it is used). Returns the
    number of marks."""
    text = path.read_text()
    code = _code_only(text)
    certain = _unconditional(code, text)
    braces, parentheses = _pairs(code, "{", "}"), _pairs(code, "(", ")")
    marks: list[tuple[int, list[str]]] = []
    i = 0
    while (i := code.find("{", i)) >= 0:
        close = i - 1  # the last character before the brace
        while close >= 0 and code[close].isspace():
            close -= 1
        if code[max(0, close - 5):close + 1] == "extern":  # extern "C" { ... }: its
            i += 1  # functions are at file scope
            continue
        end = braces[i]
        if code[close] == ")":  # a function's body (not an initialiser or a struct)
            open_ = parentheses[close]
            if re.search(r"[A-Za-z_]\w*\s*$", code[max(0, open_ - 200):open_]):
                body = certain[i + 1:end]
                unused = []
                for param in code[open_ + 1:close].split(","):
                    names = re.findall(r"[A-Za-z_]\w*", param.split("[")[0])
                    if not names or param.strip() == "void":
                        continue
                    if not re.search(rf"\b{names[-1]}\b", body):
                        unused.append(names[-1])
                if unused:
                    marks.append((i + 1, unused))
        i = end + 1
    for pos, names in reversed(marks):
        text = text[:pos] + "\n  " + " ".join(f"(void){n};" for n in names) + text[pos:]
    path.write_text(text)
    return sum(len(names) for _, names in marks)


def generate(scenario: Scenario, out: Path, params_only: bool = False,
             prefix: str = DEFAULT, controller=None) -> dict:
    """Write the C project of ``scenario``'s predictive controller into ``out`` (created
    atomically: a temporary sibling renamed when complete). Returns a summary.

    ``params_only``: retune an existing project: only ``src/hilmpc_params.c`` (and the
    resolved scenario and README) change, after checking that the generated functions and
    sizes are those already in ``out`` (same stand, string, horizon and delays).
    ``prefix``: the C names, files, libraries and programs under another prefix
    (:mod:`hilmpc.controller.prefix`), so that two controllers link into one program.
    ``controller``: the design of the scenario's predictive phase, when the caller has
    built it already (:func:`build_controller`); the summary's ``model_hash`` is the one
    the parameters must carry."""
    from hilmpc.config.loader import resolved_document
    from hilmpc.results import (
        check_output_directory,
        is_hilmpc_result,
        replace_directory,
        write_toml,
    )
    from hilmpc.version import __version__

    check_prefix(prefix)
    sc = controller_scenario(scenario)
    ctl = controller if controller is not None else build_controller(sc)
    functions = controller_functions(ctl)
    sizes = work_sizes(functions)
    out = Path(out)
    if not params_only:
        check_output_directory(out)
    elif not is_hilmpc_result(out):
        raise InputError(str(out), "--out", "is not a generated hilmpc project "
                         "(--params-only retunes one)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        for sub in ("include", "src", "programs"):
            (tmp / sub).mkdir()
        gen = ca.CodeGenerator("hilmpc_model.c", {"with_header": True})
        for f in functions:
            gen.add(f)
        gen.generate(str(tmp / "src") + "/")
        marked = silence_unused_parameters(tmp / "src" / "hilmpc_model.c")
        config, model_hash = _config_header(
            ctl, sizes, (tmp / "src" / "hilmpc_model.c").read_bytes())
        (tmp / "include" / "hilmpc_config.h").write_text(config)
        (tmp / "src" / "hilmpc_params.c").write_text(
            params_source({**default_parameters(ctl, sc), "model_hash": model_hash}))
        shutil.copy(TEMPLATES / "hilmpc.h", tmp / "include" / "hilmpc.h")
        for name in ("hilmpc_controller.c", "hilmpc_qp.c", "hilmpc_qp.h"):
            shutil.copy(TEMPLATES / name, tmp / "src")
        copy_daqp(tmp)
        for prog in ("hilmpc_replay.c", "hilmpc_bench.c", "hilmpc_rig.c", "hilmpc_rt.c",
                     "hilmpc_rt_io.h", "hilmpc_rt_replay.c"):
            shutil.copy(TEMPLATES / prog, tmp / "programs")
        for name in ("Makefile", "CMakeLists.txt"):
            shutil.copy(TEMPLATES / name, tmp / name)
        summary = {"scenario": sc.name, "channels": ctl.nc,
                   "qp_blocks": len(ctl.o2.blocks),
                   "observer_states": ctl.o3.x.size,
                   "virtual_string_states": ctl.x_sw.size, "horizon": ctl.horizon,
                   "qp_variables": ctl.nc * ctl.horizon,
                   "qp_constraints": 2 * ctl.nc * ctl.horizon,
                   "control_period_s": ctl.Tc, "actuator_delay_periods": ctl.n_a,
                   "mpc_solver": sc.hil.mpc_solver, "unused_parameters_marked": marked,
                   "estimator": "moving-horizon" if sc.hil.estimator == "mhe" else "Kalman",
                   "hilmpc_version": __version__, "model_hash": model_hash}
        apply_prefix(tmp, prefix)
        (tmp / "README.md").write_text(_readme(summary) + _prefix_note(prefix))
        write_toml(tmp / "scenario.resolved.toml", resolved_document(sc, __version__))
        if params_only:
            for rel in (renamed("src/hilmpc_model.c", prefix),
                        renamed("include/hilmpc_config.h", prefix)):
                if not (out / rel).is_file() or \
                        (out / rel).read_bytes() != (tmp / rel).read_bytes():
                    raise InputError(str(out), rel, "the generated functions or sizes "
                                     "differ (stand, string, horizon or delays changed): "
                                     "generate the project again without --params-only")
            for rel in (renamed("src/hilmpc_params.c", prefix), "README.md",
                        "scenario.resolved.toml"):
                shutil.copy(tmp / rel, out / rel)
            shutil.rmtree(tmp)
            return summary
        replace_directory(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return summary


def build(project: Path, cflags: str = "-O2", cc: str = "cc", target: str = "all",
          extra_env: dict | None = None) -> subprocess.CompletedProcess:
    """``make`` in a generated project. On failure the compiler's output goes to
    ``build.log`` in the project and :class:`hilmpc.errors.RunFailure` names its first
    error (the CLI prints that one line)."""
    import os

    from hilmpc.errors import RunFailure

    env = {**os.environ, "CC": cc, "CFLAGS": cflags, **(extra_env or {})}
    try:
        proc = subprocess.run(["make", "-s", "-C", str(project), target], env=env,
                              capture_output=True, text=True)
    except FileNotFoundError:
        raise RunFailure("the C build needs make on the PATH") from None
    if proc.returncode != 0:
        log = Path(project) / "build.log"
        output = f"{proc.stdout}\n{proc.stderr}"
        log.write_text(output)
        first = next((ln.strip() for ln in output.splitlines() if "error" in ln.lower()),
                     f"make exited with {proc.returncode}")
        raise RunFailure(f"the C build of {project} ({target}) failed: {first} (the "
                         f"compiler's output is in {log})")
    return proc


def _prefix_note(prefix: str) -> str:
    if prefix == DEFAULT:
        return ""
    p, P = prefix, prefix.upper()
    return (f"\n## Prefix `{p}`\n\nGenerated with `--prefix {p}`: every name above reads "
            f"with `{p}` for `hilmpc` and `{P}` for `HILMPC` (`{p}.h`, `{p}_init`, "
            f"`{P}_NC`, `lib{p}.a`, `{p}_replay`, CMake `{p}::{p}`); the generated "
            f"functions are `{p}_hm_*`. DAQP's symbols are shared by every controller "
            "in a program (one library).\n")


def _readme(s: dict) -> str:
    """DIR/README.md for the rig engineer, from ``c/README.template.md``."""
    text = (TEMPLATES / "README.template.md").read_text()
    return text.format(**s, period_ms=1e3 * s["control_period_s"])

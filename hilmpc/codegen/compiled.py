"""The compiled controller of a scenario, built once per model and kept in a cache.

The generated project of a scenario's predictive controller splits into what a compiler
must see (the generated functions, the sizes, the step, DAQP) and the run-time parameters
(``src/hilmpc_params.c``: tuning, limits, the initial state). The cache key is a hash of
the first part and of the compiler and its flags; the library built for a key serves every
scenario with that model, its parameters written into the struct from Python
(:class:`hilmpc.codegen.sil.CController`). Retuning weights, noise, limits or the rock's
prior therefore runs the C step without compiling it again; a change of stand, string,
horizon or delays is another model, another key, one build.

The cache lives in ``$HILMPC_CACHE`` (default ``$XDG_CACHE_HOME/hilmpc`` or
``~/.cache/hilmpc``), one directory per key under ``controllers/``. An entry is built in a
temporary directory beside it and renamed into place when complete, so that concurrent
builders (a sweep's workers) never see half of one; an entry is never changed after.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

from hilmpc.codegen.functions import default_parameters
from hilmpc.codegen.project import build, build_controller, generate
from hilmpc.codegen.sil import CController
from hilmpc.config.schema import Scenario

# the project's files that do not reach the compiled library's code: the parameters (set
# at run time), the documentation, the resolved scenario, the marker
_NOT_COMPILED = ("src/hilmpc_params.c", "README.md", "scenario.resolved.toml")


def cache_root() -> Path:
    """The cache directory: ``$HILMPC_CACHE``, else ``$XDG_CACHE_HOME/hilmpc``, else
    ``~/.cache/hilmpc``."""
    if os.environ.get("HILMPC_CACHE"):
        return Path(os.environ["HILMPC_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "hilmpc"


def compiler_identity(cc: str) -> str:
    """The first line of ``cc --version`` (another compiler is another build)."""
    try:
        proc = subprocess.run([cc, "--version"], capture_output=True, text=True)
    except FileNotFoundError:
        from hilmpc.errors import RunFailure

        raise RunFailure(f"the C controller needs a C compiler: {cc!r} is not on the "
                         "PATH") from None
    return (proc.stdout.splitlines() or [""])[0]


def project_key(project: Path, cflags: str, cc: str) -> str:
    """A hash of what the compiled library depends on: every file of the generated
    ``project`` but the run-time parameters and the documentation, the compiler and its
    flags."""
    h = hashlib.sha256()
    for path in sorted(p for p in Path(project).rglob("*") if p.is_file()):
        rel = path.relative_to(project).as_posix()
        if rel in _NOT_COMPILED or path.name.startswith("."):
            continue
        h.update(rel.encode() + b"\0" + path.read_bytes() + b"\0")
    h.update(f"{cflags}\0{cc}\0{compiler_identity(cc)}".encode())
    return h.hexdigest()[:24]


def cached_library(project: Path, cflags: str = "-O2", cc: str = "cc",
                   move: bool = False) -> Path:
    """The cache entry of a generated ``project``'s model: its directory, whose
    ``libhilmpc.so`` is built with ``cflags`` by ``cc``; built from a copy of the project
    (``move``: from the project itself, moved into the cache) if the cache has none."""
    root = cache_root() / "controllers"
    root.mkdir(parents=True, exist_ok=True)
    entry = root / project_key(project, cflags, cc)
    if (entry / "libhilmpc.so").is_file():
        return entry
    work = Path(tempfile.mkdtemp(prefix=".build-", dir=root))
    try:
        staged = work / "project"
        if move:
            shutil.move(str(project), staged)
        else:
            shutil.copytree(project, staged)
        build(staged, cflags=cflags, cc=cc, target="libhilmpc.so")
        for obj in staged.glob("src/*.o"):
            obj.unlink()
        try:
            staged.rename(entry)
        except OSError:  # another process put the same entry in place first
            if not (entry / "libhilmpc.so").is_file():
                raise
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return entry


def compiled_controller(scenario: Scenario, cflags: str = "-O2", cc: str = "cc",
                        controller=None, project: Path | None = None) -> CController:
    """The C controller of ``scenario`` (a predictive HIL scenario, or phase): its
    library from the cache (built on the first use of its model), its parameters this
    scenario's. ``controller``: the scenario's Python controller, if already built (its
    design: linearisation, gains, covariances); ``project``: the scenario's generated
    project, if already written (with that controller)."""
    from hilmpc.hil.channels import held_loads, interface_dofs, rock_readings

    ctl = controller if controller is not None else build_controller(scenario)
    if project is not None:
        entry = cached_library(project, cflags, cc)
    else:
        root = cache_root() / "controllers"
        root.mkdir(parents=True, exist_ok=True)
        work = Path(tempfile.mkdtemp(prefix=".generate-", dir=root))
        try:
            project = work / "project"
            generate(scenario, project, controller=ctl)
            entry = cached_library(project, cflags, cc, move=True)
        finally:
            shutil.rmtree(work, ignore_errors=True)
    params = {**default_parameters(ctl, scenario),
              "model_hash": model_hash(entry)}
    return CController(entry, len(interface_dofs(scenario)), held_loads(scenario),
                       rock_readings(scenario), params=params)


def model_hash(project: Path) -> int:
    """The model hash of a generated project (``HILMPC_MODEL_HASH`` of its
    ``hilmpc_config.h``), which its parameters must carry."""
    text = (Path(project) / "include" / "hilmpc_config.h").read_text()
    return int(re.search(r"HILMPC_MODEL_HASH UINT64_C\(0x([0-9a-f]+)\)", text).group(1), 16)


def compiled_controller_factory(cflags: str = "-O2", cc: str = "cc"):
    """A :func:`hilmpc.hil.cosim.run_hil` controller factory: the compiled controller of
    each scenario it is given (:func:`compiled_controller`)."""
    def factory(scenario, software_step, emulator):
        return compiled_controller(scenario, cflags=cflags, cc=cc)
    return factory

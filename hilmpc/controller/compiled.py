"""The compiled controller of a scenario, built once per model and kept in a cache.

The generated project of a scenario's predictive controller splits into what a compiler
must see (the generated functions, the sizes, the step, DAQP) and the run-time parameters
(``src/hilmpc_params.c``: tuning, limits, the initial state). The cache key is a hash of
the first part and of the compiler and its flags; the library built for a key serves every
scenario with that model, its parameters written into the struct from Python
(:class:`hilmpc.controller.sil.CController`; the loop's controller,
:class:`hilmpc.controller.predictive.PredictiveController`, is one). Retuning the move weights,
the observer's noise, the drive limits or the monitor's limits therefore runs the C step
without compiling it again; a change of stand, string, horizon, delays, blind time or the
rock's prior (the linearisation's point) is another model, another key, one build.

The cache lives in ``$HILMPC_CACHE`` (default ``$XDG_CACHE_HOME/hilmpc`` or
``~/.cache/hilmpc``), one directory per key under ``controllers/``. An entry is built in a
temporary directory beside it and renamed into place when complete, one process at a
time (a lock file), so that a sweep's workers never see half of one nor build one twice;
an entry is never changed after. Deleting the directory is safe between runs.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from hilmpc.config.schema import Scenario
from hilmpc.controller.functions import default_parameters
from hilmpc.controller.project import build, generate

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


def controllers_dir() -> Path:
    """``controllers/`` of the cache, created if missing; a cache that cannot be created
    or written is a one-line error naming the variable that chose it."""
    from hilmpc.errors import InputError

    root = cache_root() / "controllers"
    try:
        root.mkdir(parents=True, exist_ok=True)
        if not os.access(root, os.W_OK):
            raise PermissionError("not writable")
    except OSError as exc:
        key = "HILMPC_CACHE" if os.environ.get("HILMPC_CACHE") else "the cache directory"
        raise InputError(str(root), key, f"the compiled controllers' cache cannot be "
                         f"written ({exc.strerror or exc}); set HILMPC_CACHE to a writable "
                         "directory") from None
    return root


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


def cached_library(project: Path, cflags: str = "-O2", cc: str = "cc") -> Path:
    """The cache entry of a generated ``project``'s model: its directory, whose
    ``libhilmpc.so`` is built with ``cflags`` by ``cc``; if the cache has none, the project
    itself is moved into the cache and built there. One process builds an entry while the
    others that need it wait (a lock file beside it)."""
    import fcntl

    root = controllers_dir()
    key = project_key(project, cflags, cc)
    entry = root / key
    if (entry / "libhilmpc.so").is_file():
        return entry
    with open(root / f".{key}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if (entry / "libhilmpc.so").is_file():  # built while this process waited
            return entry
        work = Path(tempfile.mkdtemp(prefix=".build-", dir=root))
        try:
            staged = work / "project"
            shutil.move(str(project), staged)
            build(staged, cflags=cflags, cc=cc, target="libhilmpc.so")
            for obj in staged.glob("src/*.o"):
                obj.unlink()
            if entry.exists():  # an entry without its library (emptied by hand): replaced
                entry.rename(work / "stale")
            staged.rename(entry)
        finally:
            shutil.rmtree(work, ignore_errors=True)
    return entry


def controller_library(scenario: Scenario, design, cflags: str = "-O2",
                       cc: str = "cc") -> tuple[Path, dict]:
    """(the compiled library's cache entry, the run-time parameters) of the predictive
    controller of ``scenario`` (a predictive HIL scenario, or phase) with its ``design``
    (:class:`hilmpc.controller.design.ControllerDesign`): the library built on the first use of
    its model, the parameters this scenario's, with the model hash its generated project
    carries."""
    work = Path(tempfile.mkdtemp(prefix=".generate-", dir=controllers_dir()))
    try:
        summary = generate(scenario, work / "project", controller=design)
        entry = cached_library(work / "project", cflags, cc)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return entry, {**default_parameters(design, scenario), "model_hash": summary["model_hash"]}

"""The example descriptions that ship with the package (``hilmpc/examples``: ``scenarios/``
and ``models/`` with ``stands/``, ``formations/``, ``wells/``), found by name from any
directory and copied for a user to edit (``hilmpc examples DIR``).

A command's file argument is taken as it is when it is a file; otherwise (a directory of
the same name, a result say, does not count), as a path inside
the examples (``scenarios/hil_phases.toml``, ``models/wells/j_well.csv``) or as the name of
a shipped scenario (``stick_slip`` or ``stick_slip.toml``). The checkout's ``scenarios``
and ``models`` are links to the same files, so the README's commands run in it unchanged.
"""

from __future__ import annotations

import shutil
import tempfile
from importlib.resources import files
from pathlib import Path

from hilmpc.errors import InputError

KINDS = ("scenarios", "models")


def examples_root() -> Path:
    """The directory of the shipped examples."""
    return Path(str(files("hilmpc") / "examples"))


def scenario_names() -> list[str]:
    """The names of the shipped scenarios (their file stems)."""
    return sorted(p.stem for p in (examples_root() / "scenarios").glob("*.toml"))


def resolve(argument: str) -> str:
    """A command's file argument (module docstring): an existing path as it is, else the
    shipped file it names, else as it is (the loader then reports it missing)."""
    path = Path(argument)
    if path.is_file() or path.is_absolute():
        return argument
    root = examples_root()
    name = path.name if path.suffix else path.name + ".toml"
    for candidate in (root / path, root / "scenarios" / name):
        if candidate.is_file():
            return str(candidate)
    return argument


def copy_examples(destination: str | Path) -> list[Path]:
    """Copy ``scenarios/`` and ``models/`` into ``destination`` (created if need be) and
    return the files written. Nothing is overwritten: if either directory exists there
    the copy is refused before anything is written (InputError)."""
    dest = Path(destination)
    if dest.exists() and not dest.is_dir():
        raise InputError(str(dest), None, "exists and is not a directory")
    taken = [k for k in KINDS if (dest / k).exists()]
    if taken:
        raise InputError(str(dest / taken[0]), None, "exists: hilmpc examples never "
                         "overwrites files (choose another directory, or move it away)")
    root = examples_root()
    dest.mkdir(parents=True, exist_ok=True)
    # copied beside the destination first and then moved into place: an interrupted copy
    # leaves a hidden directory, never a scenarios/ or models/ that looks complete
    staging = Path(tempfile.mkdtemp(prefix=".hilmpc-examples-", dir=dest))
    try:
        for kind in KINDS:
            shutil.copytree(root / kind, staging / kind)
        for kind in KINDS:
            (staging / kind).rename(dest / kind)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return sorted(p for kind in KINDS for p in (dest / kind).rglob("*") if p.is_file())

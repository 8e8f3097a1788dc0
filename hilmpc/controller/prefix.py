"""``hilmpc codegen --prefix P``: the generated project under another name, so that two
generated controllers link into one program.

Every C identifier and macro of the project (``hilmpc_*``, ``HILMPC_*``, the generated
functions ``hm_*``), its file names (``hilmpc.h`` -> ``P.h``, ``hilmpc_model.c`` ->
``P_model.c``), libraries (``libP.a``, ``libP.so``), programs (``P_replay``, ...) and
CMake names (``P::P``) take the prefix; DAQP's symbols stay (the same library in both:
the linker takes one copy). The Python tooling (``hilmpc run --controller c``,
``hilmpc bench``) generates its own projects under the default prefix.
"""

from __future__ import annotations

import re
from pathlib import Path

from hilmpc.errors import InputError

DEFAULT = "hilmpc"
_VALID = re.compile(r"^[a-z][a-z0-9]{0,23}$")
# "hilmpc" as a C or build-file name: not a Python module path (hilmpc.hil...) or the CLI
_NAME = re.compile(r"\bhilmpc(?!\.(?!h\b)[a-z])(?! (?:codegen|run|bench|emulate|sweep)\b)")
_RENAMED_SUFFIXES = (".c", ".h")
_BUILD_FILES = ("Makefile", "CMakeLists.txt")


def check_prefix(prefix: str) -> str:
    """``prefix`` if it is a valid one (a lower-case C identifier without underscores,
    at most 24 characters), else the one-line error of the CLI."""
    if not _VALID.match(prefix):
        raise InputError(None, "--prefix", f"{prefix!r} is not a lower-case identifier of "
                         "letters and digits (at most 24, starting with a letter)")
    return prefix


def renamed(rel: str, prefix: str) -> str:
    """The path of the project file ``rel`` under ``prefix``."""
    path = Path(rel)
    if prefix == DEFAULT or not path.name.startswith(DEFAULT):
        return rel
    return str(path.with_name(prefix + path.name[len(DEFAULT):]))


def rename_text(text: str, prefix: str) -> str:
    """The C or build-file text under ``prefix``."""
    text = re.sub(r"\bhm_", f"{prefix}_hm_", text)
    text = text.replace("libhilmpc", f"lib{prefix}")
    text = _NAME.sub(prefix, text)
    return re.sub(r"\bHILMPC", prefix.upper(), text)


def apply_prefix(project: Path, prefix: str) -> None:
    """Rename the project's C sources, headers, programs and build files in place (DAQP's
    headers under include/daqp/ are not the project's)."""
    if prefix == DEFAULT:
        return
    files = [p for sub in ("src", "include", "programs")
             for p in (project / sub).glob("*") if p.suffix in _RENAMED_SUFFIXES]
    files += [project / name for name in _BUILD_FILES]
    for path in files:
        path.write_text(rename_text(path.read_text(), prefix))
        if path.name.startswith(DEFAULT):
            path.rename(project / renamed(str(path.relative_to(project)), prefix))

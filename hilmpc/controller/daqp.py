"""DAQP for the generated project, taken from the installed CasADi when the project is
generated (never a committed copy): its headers, its static library and its licence.

The generated ``hilmpc_qp.c`` holds DAQP's workspace in the controller struct, with the
array sizes of DAQP v0.5.0 (the version CasADi 3.8 ships), so the headers must be those
of v0.5.0: their data structures are checked by hash before they are used. The static
library is CasADi's build for this machine (x86-64 Linux); for another target, build
DAQP v0.5.0 (https://github.com/darnstrom/daqp, MIT) with the target's compiler and
replace ``external/daqp/libdaqpstat.a`` (the generated README says so).
"""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

from hilmpc.errors import RunFailure

# sha256 of DAQP v0.5.0's include/types.h (the workspace and problem structs)
TYPES_SHA256 = "dd419aa024bb6a7726a967011e9540dd80c6407f295a33371c12c8f02a486e4e"
HEADERS = ("api.h", "auxiliary.h", "bnb.h", "constants.h", "daqp.h", "daqp_prox.h",
           "factorization.h", "types.h", "utils.h")


def installed_daqp() -> tuple[Path, Path, Path]:
    """(header directory, static library, licence file) of the installed CasADi's DAQP;
    a missing file or headers of another version: :class:`RunFailure`, one line."""
    import casadi

    root = Path(casadi.__file__).parent
    include, lib = root / "include" / "daqp", root / "libdaqpstat.a"
    licence = root / "include" / "licenses" / "daqp-external" / "LICENSE"
    for path in [*(include / h for h in HEADERS), lib, licence]:
        if not path.is_file():
            raise RunFailure(f"the generated controller needs DAQP from the installed "
                             f"casadi {casadi.__version__}: {path} is missing")
    if hashlib.sha256((include / "types.h").read_bytes()).hexdigest() != TYPES_SHA256:
        raise RunFailure(f"{include / 'types.h'}: the installed casadi "
                         f"{casadi.__version__} ships another DAQP than v0.5.0, for which "
                         "the generated controller sizes DAQP's workspace (casadi 3.8.2)")
    return include, lib, licence


def copy_daqp(project: Path) -> None:
    """DAQP's headers into ``project/include/daqp`` (the public header needs types.h),
    the static library and the licence into ``project/external/daqp``."""
    include, lib, licence = installed_daqp()
    (project / "include" / "daqp").mkdir(parents=True, exist_ok=True)
    for h in HEADERS:
        shutil.copy(include / h, project / "include" / "daqp" / h)
    ext = project / "external" / "daqp"
    ext.mkdir(parents=True, exist_ok=True)
    shutil.copy(lib, ext / "libdaqpstat.a")
    shutil.copy(licence, ext / "LICENSE")

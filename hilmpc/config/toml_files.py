"""Reading a TOML file: malformed TOML, a missing or unreadable file and a file that is not
UTF-8 text each become one :class:`hilmpc.errors.InputError` naming the file."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from hilmpc.errors import InputError


def read_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file; malformed TOML or a missing file is an InputError."""
    p = Path(path)
    if not p.is_file():
        raise InputError(str(path), None, "file not found")
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(str(path), None, f"malformed TOML: {exc}") from None
    except UnicodeDecodeError:
        raise InputError(str(path), None, "not a UTF-8 text file") from None
    except RecursionError:
        raise InputError(str(path), None, "malformed TOML: arrays or tables nested too "
                         "deep") from None
    except OSError as exc:
        raise InputError(str(path), None, f"cannot read: {exc.strerror or exc}") from None

"""Writing a result directory atomically: it appears under its name only when complete."""

from __future__ import annotations

import contextlib
import csv
import json
import math
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import tomli_w

from hilmpc.errors import InputError

MARKER = ".hilmpc-result"  # in every directory hilmpc writes: the list of what it wrote
_HEADER = ("# written by hilmpc: the files below are its output. The next run with the same\n"
           "# --out replaces them; it refuses to run while anything else is in here.\n")
KEEP = "user"  # a generated project's folder for the user's own files, carried over


def is_hilmpc_result(path: Path) -> bool:
    """True for a directory that hilmpc wrote: it holds the marker file, or (results of
    versions before the marker) a ``scenario.resolved.toml`` or ``sweep.json`` that
    names the hilmpc version."""
    path = Path(path)
    if not path.is_dir() or path.is_symlink():
        return False
    if (path / MARKER).is_file():
        return True
    for name in ("scenario.resolved.toml", "sweep.json"):
        f = path / name
        try:
            if f.is_file() and "hilmpc_version" in f.read_text(errors="replace")[:4096]:
                return True
        except OSError:
            pass
    return False


def _entries(directory: Path) -> list[str]:
    """Every file, link and folder under ``directory`` (relative, POSIX), the marker and
    the user's folder (:data:`KEEP`) left out."""
    out = []
    for p in sorted(directory.rglob("*")):
        rel = p.relative_to(directory).as_posix()
        if rel in (MARKER, KEEP) or rel.startswith(KEEP + "/"):
            continue
        out.append(rel + ("/" if p.is_dir() and not p.is_symlink() else ""))
    return out


def written_files(directory: Path) -> set[str] | None:
    """What hilmpc wrote into ``directory``, from its marker; None when it kept no list
    (a result of an older version)."""
    try:
        text = (Path(directory) / MARKER).read_text()
    except (OSError, UnicodeDecodeError):
        return None
    if not text.startswith(_HEADER):
        return None
    return {ln for ln in text[len(_HEADER):].splitlines() if ln}


def foreign_entries(directory: Path) -> list[str]:
    """The entries of a hilmpc result that hilmpc did not write (all of them when it kept
    no list)."""
    present = _entries(directory)
    listed = written_files(directory)
    if listed is None:
        return present
    return [e for e in present if e not in listed]


def check_output_directory(final: Path) -> None:
    """Refuse (one-line :class:`InputError`) an output path that hilmpc may not replace.

    Replaced are only a missing path, an empty directory and a previous hilmpc result
    that holds nothing but what hilmpc wrote into it (its marker lists it; a generated
    project's ``user/`` folder is the user's and is carried over). A file, a symbolic
    link, a directory holding anything else, or a file put into a result afterwards is
    the user's and is never deleted nor renamed. The parent must be a directory (or not
    exist yet, and then nothing on its way may be a file)."""
    final = Path(final)
    for parent in final.parents:
        if parent.exists() and not parent.is_dir():
            raise InputError(str(final), "--out", f"{parent} is a file, not a directory")
    if final.is_symlink() or (final.exists() and not final.is_dir()):
        raise InputError(str(final), "--out", "is a file, not a hilmpc result directory: "
                         "refusing to replace it (choose another --out)")
    if not final.is_dir() or not any(final.iterdir()):
        return
    if not is_hilmpc_result(final):
        raise InputError(str(final), "--out", "holds files that are not a hilmpc result: "
                         "refusing to replace them (choose another --out)")
    if written_files(final) is None:
        raise InputError(str(final), "--out", "is the result of an older hilmpc, which kept "
                         "no list of its files: move it away or choose another --out")
    foreign = foreign_entries(final)
    if foreign:
        raise InputError(str(final / foreign[0].rstrip("/")), "--out",
                         f"is not a hilmpc output ({len(foreign)} such in {final}); move it "
                         "or choose another --out")


def replace_directory(tmp: Path, final: Path) -> None:
    """Rename the complete ``tmp`` to ``final``, replacing a previous hilmpc result.

    ``tmp``'s marker lists every entry in it. ``final`` is checked again
    (:func:`check_output_directory`) just before it is replaced, so that files put there
    while the run went on are never deleted; a generated project's ``user/`` folder is
    moved into the new one."""
    (tmp / MARKER).write_text(_HEADER + "".join(e + "\n" for e in _entries(tmp)))
    check_output_directory(final)
    if final.exists():
        if (final / KEEP).exists() and not (tmp / KEEP).exists():
            (final / KEEP).rename(tmp / KEEP)
        old = final.with_name(f".{final.name}.old-{tmp.name[-8:]}")
        final.rename(old)
        tmp.rename(final)
        shutil.rmtree(old, ignore_errors=True)
    else:
        tmp.rename(final)


def _parent_directory(final: Path) -> None:
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(str(final), "--out", f"cannot create {final.parent}: "
                         f"{exc.strerror or exc}") from None


_ON_ABORT: list = []  # clean-ups of the work under way, newest last (see on_abort)


@contextlib.contextmanager
def on_abort(cleanup) -> Iterator[None]:
    """While the block runs, ``cleanup()`` is what :func:`abort` does for it."""
    _ON_ABORT.append(cleanup)
    try:
        yield
    finally:
        _ON_ABORT.remove(cleanup)


def abort() -> None:
    """Run the clean-ups of the work under way, newest first (a SIGTERM handler's job:
    it ends the process without unwinding, which would pass through compiled code)."""
    while _ON_ABORT:
        cleanup = _ON_ABORT.pop()
        with contextlib.suppress(Exception):
            cleanup()


@contextlib.contextmanager
def atomic_directory(final: Path) -> Iterator[Path]:
    """Yield a temporary sibling directory; rename it to ``final`` on success.

    ``final`` is checked first (:func:`check_output_directory`: only a previous hilmpc
    result is ever replaced). On any failure the temporary directory is removed and
    ``final`` is left untouched.
    """
    final = Path(final)
    check_output_directory(final)
    _parent_directory(final)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.partial-", dir=final.parent))
    except OSError as exc:
        raise InputError(str(final), "--out", f"cannot write in {final.parent}: "
                         f"{exc.strerror or exc}") from None
    try:
        with on_abort(lambda: shutil.rmtree(tmp, ignore_errors=True)):
            yield tmp
            replace_directory(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _clean(value):
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items() if not str(k).startswith("_")}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def write_json(path: Path, data: dict) -> None:
    path.write_text(json.dumps(_clean(data), indent=2) + "\n")


def write_toml(path: Path, data: dict) -> None:
    path.write_text(tomli_w.dumps(_clean(data)))


def write_csv(path: Path, columns: dict[str, np.ndarray], fmt: str = "%.9g") -> None:
    names = list(columns)
    data = np.column_stack([np.asarray(columns[k], dtype=float) for k in names])
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt=fmt)


def write_table(path: Path, rows: list[dict]) -> None:
    keys: list[str] = []
    for row in rows:
        for k in row:
            if k not in keys:
                keys.append(k)
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for row in rows:
            w.writerow({k: _clean(row.get(k)) for k in keys})

"""Survey files: measured depth, inclination and azimuth per station, read into a
:class:`hilmpc.well.path.WellPath`.

Two formats:

* CSV with a header naming each column and its unit, e.g.
  ``md [m], inclination [deg], azimuth [deg]`` (``inc``/``azi`` also accepted; any length
  and angle unit of :mod:`hilmpc.units`);
* TOML with one ``[[station]]`` table per station, values with their units
  (``md = "500 m"``, ``inclination = "3 deg"``, ``azimuth = "45 deg"``; a plain number
  is SI, radians for the angles).

A bad survey is refused with the one-line error of the project (:class:`hilmpc.errors.
InputError`: file, key, problem): fewer than two stations, a measured depth that does not
increase, an inclination outside 0-180 deg, a non-finite value, or a dogleg severity
beyond ``max_dls`` (default 30 deg/30 m: beyond what a drill string can pass).
"""

from __future__ import annotations

import csv
import functools
import math
import re
from pathlib import Path

import numpy as np

from hilmpc.config.toml_files import read_toml
from hilmpc.errors import InputError
from hilmpc.units import parse_quantity
from hilmpc.well.path import WellPath

MAX_DLS = 30.0  # [deg/30 m] default limit of the dogleg severity
COLUMNS = {"md": ("md", "length"), "inclination": ("inclination", "angle"),
           "inc": ("inclination", "angle"), "azimuth": ("azimuth", "angle"),
           "azi": ("azimuth", "angle")}
_HEADER = re.compile(r"^\s*(\w+)\s*\[\s*([^\]]+?)\s*\]\s*$")


def read_survey(path: str | Path, max_dls: float = MAX_DLS) -> WellPath:
    """The well path of the survey file ``path`` (CSV or TOML, module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(str(path), None, "survey file not found")
    try:
        if path.suffix.lower() == ".toml":
            md, inc, azi = _read_toml(path)
        else:
            md, inc, azi = _read_csv(path)
    except UnicodeDecodeError:
        raise InputError(str(path), None, "not a UTF-8 text file (a survey is CSV or TOML "
                         "text)") from None
    except OSError as exc:
        raise InputError(str(path), None, f"cannot read: {exc.strerror or exc}") from None
    return checked_survey(str(path), md, inc, azi, max_dls)


MAX_MD = 20e3  # [m]: no well is deeper (the deepest drilled, 12.3 km)


@functools.lru_cache(maxsize=32)
def cached_survey(path: str) -> WellPath:
    """:func:`read_survey` of ``path``, read once per process (a model's survey is
    wanted by every assembly of it)."""
    return read_survey(path)


def checked_survey(file: str | None, md, inclination, azimuth,
                   max_dls: float = MAX_DLS) -> WellPath:
    """A :class:`WellPath` from station arrays (SI: m, rad), checked (module docstring);
    the azimuth wrapped to [0, 2 pi)."""
    md, inc, azi = (np.asarray(v, float) for v in (md, inclination, azimuth))
    if md.size < 2:
        raise InputError(file, "station", f"a survey needs at least two stations, got {md.size}")
    for name, values in (("md", md), ("inclination", inc), ("azimuth", azi)):
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise InputError(file, f"station[{bad[0]}].{name}", "is not finite")
    out_of_range = np.flatnonzero((md < 0) | (md > MAX_MD))
    if out_of_range.size:
        i = int(out_of_range[0])
        raise InputError(file, f"station[{i}].md", f"{md[i]:g} m is outside 0-{MAX_MD:g} m "
                         "(a measured depth from the rig floor)")
    step = np.flatnonzero(np.diff(md) <= 0)
    if step.size:
        i = int(step[0]) + 1
        raise InputError(file, f"station[{i}].md", f"{md[i]:g} m must be greater than the "
                         f"previous station's {md[i - 1]:g} m (measured depth increases)")
    out = np.flatnonzero((inc < 0) | (inc > math.pi + 1e-12))
    if out.size:
        i = int(out[0])
        raise InputError(file, f"station[{i}].inclination", f"{math.degrees(inc[i]):g} deg "
                         "is outside 0-180 deg")
    well = WellPath(md, np.clip(inc, 0.0, math.pi), np.mod(azi, 2 * math.pi))
    dls = well.dogleg_severity
    sharp = np.flatnonzero(dls > max_dls)
    if sharp.size:
        i = int(sharp[0]) + 1
        raise InputError(file, f"station[{i}]", f"dogleg severity {dls[i - 1]:.3g} deg/30 m "
                         f"from the previous station exceeds {max_dls:g} deg/30 m (more than "
                         "a drill string can pass)")
    return well


def _read_csv(path: Path) -> tuple[list[float], list[float], list[float]]:
    with path.open(newline="") as fh:
        rows = [r for r in csv.reader(fh) if r and not r[0].lstrip().startswith("#")]
    if not rows:
        raise InputError(str(path), None, "empty survey file")
    columns: dict[str, tuple[int, str, str]] = {}
    for j, head in enumerate(rows[0]):
        m = _HEADER.match(head)
        name = (m.group(1) if m else head.strip()).lower()
        if name not in COLUMNS:
            continue
        key, dim = COLUMNS[name]
        if not m:
            raise InputError(str(path), key, f"the column {head.strip()!r} needs its unit, "
                             f"e.g. '{key} [{'m' if dim == 'length' else 'deg'}]'")
        columns[key] = (j, m.group(2), dim)
    for key in ("md", "inclination", "azimuth"):
        if key not in columns:
            raise InputError(str(path), key, "missing column (the header names md, "
                             "inclination and azimuth with their units)")
    out: dict[str, list[float]] = {k: [] for k in columns}
    for i, row in enumerate(rows[1:]):
        for key, (j, unit, dim) in columns.items():
            try:
                out[key].append(parse_quantity(f"{row[j].strip()} {unit}", dim))
            except (ValueError, IndexError) as exc:
                raise InputError(str(path), f"station[{i}].{key}",
                                 str(exc) if isinstance(exc, ValueError) else "missing value"
                                 ) from None
    return out["md"], out["inclination"], out["azimuth"]


def _read_toml(path: Path) -> tuple[list[float], list[float], list[float]]:
    doc = read_toml(path)
    stations = doc.get("station")
    if not isinstance(stations, list):
        raise InputError(str(path), "station", "expected [[station]] tables (md, "
                         "inclination, azimuth)")
    out: dict[str, list[float]] = {"md": [], "inclination": [], "azimuth": []}
    for i, st in enumerate(stations):
        for key, dim in (("md", "length"), ("inclination", "angle"), ("azimuth", "angle")):
            if key not in st:
                raise InputError(str(path), f"station[{i}].{key}", "required value is missing")
            try:
                out[key].append(parse_quantity(st[key], dim))
            except ValueError as exc:
                raise InputError(str(path), f"station[{i}].{key}", str(exc)) from None
    return out["md"], out["inclination"], out["azimuth"]

"""Read TOML description and scenario files into validated schema objects.

Every problem becomes an :class:`hilmpc.errors.InputError` naming the file, the key
and what is wrong, so that the CLI can print one line and exit with code 2.
"""

from __future__ import annotations

import copy
import difflib
import re
import tomllib
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from hilmpc.config.schema import ModelDescription, Scenario, TestStand
from hilmpc.config.survey import cached_survey
from hilmpc.config.toml_files import read_toml
from hilmpc.errors import InputError

_UNION_TAGS = {"drill_pipe", "heavy_weight_pipe", "collar", "shaft", "pipe", "spring"}
_KEY_IN_MESSAGE = re.compile(r"^([A-Za-z_][\w\[\]\.]*): (.+)$")




def _loc_to_key(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in _UNION_TAGS or str(part).startswith("function-"):
            continue
        else:
            out += ("." if out else "") + str(part)
    return out


def _fields_at(schema: type[BaseModel], loc: tuple) -> list[str]:
    """Field names of the schema object that contains the last element of ``loc``."""
    current: Any = schema
    for part in loc[:-1]:
        if isinstance(part, int) or part in _UNION_TAGS:
            if part in _UNION_TAGS:
                from hilmpc.config.schema import PipeSection, SpringSection

                current = SpringSection if part == "spring" else PipeSection
            continue
        fields = getattr(current, "model_fields", {})
        if part not in fields:
            return []
        ann = fields[part].annotation
        current = _model_in_annotation(ann)
        if current is None:
            return []
    return list(getattr(current, "model_fields", {}))


def _model_in_annotation(ann: Any) -> type[BaseModel] | None:
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return ann
    for arg in getattr(ann, "__args__", ()) or ():
        found = _model_in_annotation(arg)
        if found is not None:
            return found
    return None


def _describe(error: dict, schema: type[BaseModel]) -> tuple[str, str]:
    loc = tuple(error["loc"])
    key = _loc_to_key(loc)
    kind = error["type"]
    msg = str(error["msg"])
    if kind == "extra_forbidden":
        allowed = _fields_at(schema, loc)
        close = difflib.get_close_matches(str(loc[-1]), allowed, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        return key, f"unknown key{hint}"
    if kind == "missing":
        return key, "required value is missing"
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        limit = next(iter(error.get("ctx", {}).values()), "")
        word = {"greater_than": "> ", "greater_than_equal": ">= ",
                "less_than": "< ", "less_than_equal": "<= "}[kind]
        return key, f"must be {word}{limit} (got {error.get('input')!r})"
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    if msg.startswith("Assertion failed, "):
        msg = msg[len("Assertion failed, "):]
    m = _KEY_IN_MESSAGE.match(msg)
    if m:
        inner = m.group(1)
        key = f"{key}.{inner}" if key else inner
        msg = m.group(2)
    if kind.endswith("_type") or kind.endswith("_parsing") or kind == "literal_error":
        msg = f"{msg} (got {error.get('input')!r})"
    return key, msg


def validation_to_input_error(
    exc: ValidationError, schema: type[BaseModel], file: str,
    origins: dict[str, str] | str | None = None,
) -> InputError:
    """First validation error as a one-line InputError.

    ``origins`` maps a key prefix (``model``, ``hil.stand``) to the file it was read from,
    so that an error inside an included file names that file and the key within it.
    """
    errors = exc.errors()
    # a misspelt key shows up as "unknown" and as "missing": name the misspelling
    err = next((e for e in errors if e["type"] == "extra_forbidden"), errors[0])
    key, problem = _describe(err, schema)
    if isinstance(origins, str):
        origins = {"model": origins}
    for prefix, origin in sorted((origins or {}).items(), key=lambda kv: -len(kv[0])):
        if key == prefix or key.startswith(prefix + ".") or key.startswith(prefix + "["):
            inner = key[len(prefix):].lstrip(".")
            return InputError(origin, inner or None, problem)
    return InputError(file, key or None, problem)


# ------------------------------------------------------------------------------ overrides

_PATH_PART = re.compile(r"([^.\[\]]+)|\[(\d+)\]")


def split_key_path(path: str) -> list[str | int]:
    parts: list[str | int] = []
    for name, index in _PATH_PART.findall(path):
        if index:
            parts.append(int(index))
        elif name.isdigit():
            parts.append(int(name))
        else:
            parts.append(name)
    return parts


def parse_set_value(text: str) -> Any:
    """A ``--set`` value: any TOML value (``2.5``, ``"80 rpm"``, ``[1, 2]``) or a bare word."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(doc: dict, overrides: dict[str, Any], file: str) -> dict:
    """Return a copy of ``doc`` with dotted-path keys set (``a.b[0].c`` or ``a.b.0.c``)."""
    out = copy.deepcopy(doc)
    for path, value in overrides.items():
        parts = split_key_path(path)
        if not parts:
            raise InputError(file, path, "empty key in --set")
        node: Any = out
        for i, part in enumerate(parts[:-1]):
            nxt = parts[i + 1]
            if isinstance(part, int):
                if not isinstance(node, list) or part >= len(node):
                    raise InputError(file, path, f"index {part} does not exist")
                node = node[part]
            else:
                if not isinstance(node, dict):
                    raise InputError(file, path, f"{part!r} is not a table")
                if part not in node:
                    node[part] = [] if isinstance(nxt, int) else {}
                node = node[part]
        last = parts[-1]
        if isinstance(last, int):
            if not isinstance(node, list) or last >= len(node):
                raise InputError(file, path, f"index {last} does not exist")
            node[last] = value
        else:
            if not isinstance(node, dict):
                raise InputError(file, path, "parent is not a table")
            node[last] = value
    return out


# --------------------------------------------------------------------------- entry points


def load_model(path: str | Path, overrides: dict[str, Any] | None = None) -> ModelDescription:
    """Load and validate a model description file."""
    doc = read_toml(path)
    if overrides:
        doc = apply_overrides(doc, overrides, str(path))
    _resolve_survey(doc, Path(path), str(path), "well.survey")
    try:
        model = ModelDescription.model_validate(doc)
    except ValidationError as exc:
        raise validation_to_input_error(exc, ModelDescription, str(path)) from None
    check_survey_reach(model, str(path), "well.survey")
    return model


def check_survey_reach(model: ModelDescription, file: str, key: str) -> None:
    """A surveyed well must reach the bit: the string's length (the sum of its sections)
    may not pass the survey's last station (its measured depth), which the survey file
    gives; an InputError naming ``file`` and ``key`` otherwise."""
    if model.well.survey is None:
        return
    last = float(cached_survey(model.well.survey).md[-1])
    total = model.total_length
    if total > last + 1e-6:
        raise InputError(file, key, f"the string reaches {total:g} m, below the last station "
                         f"of {model.well.survey} at {last:g} m MD")


def _include(doc: dict, path: list[str], scenario_path: Path, required: bool
             ) -> tuple[dict, str | None]:
    """Replace a file reference at ``path`` (e.g. ``model = "file.toml"``) by its content."""
    node = doc
    for part in path[:-1]:
        node = node.get(part) if isinstance(node, dict) else None
        if not isinstance(node, dict):
            return doc, None
    key = ".".join(path)
    ref = node.get(path[-1])
    if ref is None:
        if required:
            raise InputError(str(scenario_path), key, "required value is missing")
        return doc, None
    if isinstance(ref, dict) and "file" in ref:
        # a file with changes: {file = "x.toml", key = value, ...}: the table's keys
        # replace the file's (see _merge)
        changes = dict(ref)
        node[path[-1]] = changes.pop("file")
        doc, origin = _include(doc, path, scenario_path, required)
        node[path[-1]] = _merge(node[path[-1]], changes)
        return doc, origin
    if isinstance(ref, dict):
        return doc, None
    if not isinstance(ref, str):
        raise InputError(str(scenario_path), key, "must be a path to a file or an inline table")
    ref_path = (scenario_path.parent / ref).resolve()
    if not ref_path.is_file():
        what = "model" if path == ["model"] else "file"
        raise InputError(str(scenario_path), key, f"{what} file not found: {ref}")
    node[path[-1]] = read_toml(ref_path)
    return doc, str(ref_path)


def _merge(base, changes):
    """``changes`` over ``base``: tables key by key, lists of tables of the same length
    element by element, anything else replaced."""
    if isinstance(base, dict) and isinstance(changes, dict):
        out = dict(base)
        for k, v in changes.items():
            out[k] = _merge(out[k], v) if k in out else v
        return out
    if (isinstance(base, list) and isinstance(changes, list) and len(base) == len(changes)
            and all(isinstance(x, dict) for x in base + changes)):
        return [_merge(b, c) for b, c in zip(base, changes, strict=True)]
    return changes


def _resolve_survey(model_doc: dict, relative_to: Path, file: str, key: str) -> None:
    """Make a model document's ``well.survey`` an absolute path (relative to the
    directory of ``relative_to``); refuse a survey file that is not there."""
    well = model_doc.get("well")
    survey = well.get("survey") if isinstance(well, dict) else None
    if not isinstance(survey, str):
        return
    path = (relative_to.parent / survey).resolve()
    if not path.is_file():
        raise InputError(file, key, f"survey file not found: {survey}")
    well["survey"] = str(path)


def load_stand(path: str | Path) -> TestStand:
    """Load and validate a test-stand description file."""
    doc = read_toml(path)
    try:
        return TestStand.model_validate(doc)
    except ValidationError as exc:
        raise validation_to_input_error(exc, TestStand, str(path)) from None


def resolve_model_reference(doc: dict, scenario_path: Path) -> tuple[dict, dict[str, str]]:
    """Inline the files a scenario references: ``model``, ``hil.stand`` and
    ``formation`` (each a path, or ``{file = path, key = value, ...}``: the file with the
    table's keys replacing its own: tables key by key, lists of as many tables element
    by element, anything else as a whole)."""
    doc = copy.deepcopy(doc)
    origins: dict[str, str] = {}
    doc, model_file = _include(doc, ["model"], scenario_path, required=True)
    if model_file:
        origins["model"] = model_file
    if isinstance(doc.get("model"), dict):  # relative to the model file, or the scenario
        _resolve_survey(doc["model"], Path(model_file or scenario_path),
                        model_file or str(scenario_path),
                        "well.survey" if model_file else "model.well.survey")
    doc, stand_file = _include(doc, ["hil", "stand"], scenario_path, required=False)
    if stand_file:
        origins["hil.stand"] = stand_file
    doc, formation_file = _include(doc, ["formation"], scenario_path, required=False)
    if formation_file:
        origins["formation"] = formation_file
    state = (doc.get("simulation") or {}).get("initial_state")
    if isinstance(state, str) and state.endswith(".npz"):  # a state file: its path
        path = (scenario_path.parent / state).resolve()
        if not path.is_file():
            raise InputError(str(scenario_path), "simulation.initial_state",
                             f"state file not found: {state}")
        doc["simulation"]["initial_state"] = str(path)
    survey = (doc.get("torque_drag") or {}).get("survey")
    if isinstance(survey, str):  # a survey file, relative to the scenario
        path = (scenario_path.parent / survey).resolve()
        if not path.is_file():
            raise InputError(str(scenario_path), "torque_drag.survey",
                             f"survey file not found: {survey}")
        doc["torque_drag"]["survey"] = str(path)
    return doc, origins


def load_scenario_document(
    path: str | Path, overrides: dict[str, Any] | None = None
) -> tuple[dict, dict[str, str]]:
    """The raw scenario document with included files inlined and overrides applied."""
    p = Path(path)
    doc, origins = resolve_model_reference(read_toml(p), p)
    for key, value in (overrides or {}).items():
        # one at a time, including again: an override may name a file (hil.stand=...)
        # that a later override reaches into (hil.stand.delays.actuator=...)
        doc, more = resolve_model_reference(apply_overrides(doc, {key: value}, str(p)), p)
        origins.update(more)
    return doc, origins


def validate_scenario(doc: dict, file: str, origins: dict[str, str] | None = None) -> Scenario:
    try:
        scenario = Scenario.model_validate(doc)
    except ValidationError as exc:
        raise validation_to_input_error(exc, Scenario, file, origins) from None
    model_file = (origins or {}).get("model")
    check_survey_reach(scenario.model, model_file or file,
                       "well.survey" if model_file else "model.well.survey")
    return scenario


def load_scenario(path: str | Path, overrides: dict[str, Any] | None = None) -> Scenario:
    """Load and validate a scenario file (with its model) and apply ``--set`` overrides."""
    doc, origins = load_scenario_document(path, overrides)
    return validate_scenario(doc, str(path), origins)


def _strip_none(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _strip_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, (list, tuple)):
        return [_strip_none(v) for v in value if v is not None]
    return value


def resolved_document(scenario: Scenario, version: str) -> dict:
    """The fully resolved scenario (SI values, defaults filled, model inline)."""
    doc = _strip_none(scenario.model_dump(mode="json"))
    return {"hilmpc_version": version, **doc}

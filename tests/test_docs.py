"""The product speaks of itself: a short README, no history or outside references in the
tracked files, and a files' reference generated from the schema that misses no key."""

from __future__ import annotations

import re
import subprocess

from pydantic import BaseModel

from hilmpc.config import schema
from hilmpc.config.quantities import Unit
from hilmpc.config.reference import reference_page
from tests.conftest import ROOT


def tracked_text_files() -> list:
    names = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True,
                           check=True).stdout.split()
    out = []
    for name in names:
        path = ROOT / name
        if path.is_file() and not path.is_symlink():
            try:
                out.append((name, path.read_text()))
            except UnicodeDecodeError:
                continue
    return out


def test_the_readme_is_a_user_s_page():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 200
    for needed in ("make setup", "make test", "import hilmpc", "hilmpc run"):
        assert needed in readme


def test_no_history_and_nothing_outside_the_repository():
    history = re.compile(r"\bsession \d+|issue \[[A-Z]\d?\]|\.\./shared|DESIGN\.md", re.I)
    hits = [f"{name}:{text.count(chr(10), 0, m.start()) + 1}: {m.group(0)}"
            for name, text in tracked_text_files() if name != "tests/test_docs.py"
            for m in history.finditer(text)]
    assert not hits, hits[:10]


def test_the_reference_has_every_key_with_its_unit():
    page = reference_page()
    classes = [c for c in vars(schema).values() if isinstance(c, type)
               and issubclass(c, BaseModel) and c.__module__ == schema.__name__
               and c is not schema.Strict]
    for cls in (schema.ModelDescription, schema.Scenario, schema.TestStand, schema.Bit):
        assert f"### {cls.__name__}" in page
    rows = {line.split("|")[1].strip().strip("`") for line in page.splitlines()
            if line.startswith("| `")}
    for cls in classes:
        if f"### {cls.__name__}" not in page:
            continue  # not reachable from a file (an internal model)
        for name, field in cls.model_fields.items():
            assert name in rows, (cls.__name__, name)
            assert field.description, f"{cls.__name__}.{name} has no description"
            unit = next((m.symbol for m in field.metadata if isinstance(m, Unit)), None)
            if unit:
                assert re.search(rf"\| `{name}` \|[^|]*\| {re.escape(unit)} \|", page), name
    # a described key carries its description
    assert "the rig's rotary speed" in page and "| `rig_speed` | number | rad/s |" in page

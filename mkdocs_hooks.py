"""MkDocs hooks of the docs build: the pages that are generated, never edited by hand.

- ``reference.md``: every key of the description and scenario files, with its SI unit,
  default and description, from the schema (:mod:`hilmpc.config.reference`);
- ``changelog.md``: the repository's ``CHANGELOG.md``.
"""

from __future__ import annotations

from pathlib import Path

from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parent


def on_files(files, config):
    from hilmpc.config.reference import reference_page

    for name, content in (("reference.md", reference_page()),
                          ("changelog.md", (ROOT / "CHANGELOG.md").read_text())):
        files.append(File.generated(config, name, content=content))
    return files

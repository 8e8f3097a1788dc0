site_name: hilmpc
site_description: Model-predictive hardware-in-the-loop control of drilling test stands
repo_name: hilmpc
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  font: false  # system fonts: the docs read offline too
  features:
    - navigation.sections
    - content.code.copy
  palette:
    primary: blue grey
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
hooks:
  - mkdocs_hooks.py
plugins:
  - search
  - mkdocs-jupyter:
      execute: true
      include: ["notebooks/*.ipynb"]
      allow_errors: false
      include_source: true
nav:
  - Home: index.md
  - Quick start: quickstart.md
  - User guide: guide.md
  - Description files: reference.md
  - Physics: physics.md
  - HIL and controller: hil.md
  - Rig deployment: rig.md
  - Validation: validation.md
  - Results: results.md
  - Notebooks:
      - Stick-slip explorer: notebooks/stick_slip_explorer.ipynb
      - Tuning the HIL controller: notebooks/hil_tuning.ipynb
  - Changelog: changelog.md

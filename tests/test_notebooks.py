"""Every notebook in notebooks/ executes top to bottom (so that none rots)."""

import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

from tests.conftest import ROOT

NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
# what the test gives a notebook's cell tagged "parameters" (papermill's convention: a cell
# of the test's values is inserted after it, tagged "injected-parameters"): every cell
# runs as a user's would, on shorter runs (the tuning notebook's 13 HIL runs 1.5 s long
# instead of 4 s)
PARAMETERS = {"hil_tuning.ipynb": "DURATION = 1.5\nANALYSIS_START = 0.75"}


def _inject_parameters(nb, source: str) -> None:
    """Insert ``source`` as a cell after the notebook's "parameters" cell."""
    tagged = [i for i, c in enumerate(nb.cells) if "parameters" in c.metadata.get("tags", [])]
    assert len(tagged) == 1, "one cell tagged 'parameters'"
    cell = nbformat.v4.new_code_cell(source, metadata={"tags": ["injected-parameters"]})
    nb.cells.insert(tagged[0] + 1, cell)


@pytest.mark.notebook
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_executes(path: Path):
    nb = nbformat.read(path, as_version=4)
    if path.name in PARAMETERS:
        _inject_parameters(nb, PARAMETERS[path.name])
    # the kernel is a process of its own: one BLAS thread, as the test workers run
    NotebookClient(nb, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(ROOT)}}).execute(
        env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
    # the figures appear in the notebook (inline PNG outputs), one per plotting cell
    plotting = [c for c in nb.cells if c.cell_type == "code" and "plt.show()" in c.source]
    assert plotting
    for cell in plotting:
        assert any("image/png" in out.get("data", {}) for out in cell.outputs), cell.source[:60]


def test_the_library_leaves_the_backend_alone(tmp_path):
    """Importing hilmpc and drawing its figures neither changes matplotlib's backend (a
    library that chose Agg at import made every notebook figure vanish) nor leaves
    figures open in pyplot."""
    import subprocess
    import sys

    code = (
        "import matplotlib; matplotlib.use('svg')\n"
        "import matplotlib.pyplot as plt, numpy as np\n"
        "import hilmpc.cli, hilmpc.hil.runner, hilmpc.analysis.animation\n"
        "from hilmpc.analysis.plots import sweep_lines\n"
        "assert matplotlib.get_backend() == 'svg', matplotlib.get_backend()\n"
        "table = [{'operation.rig_speed': 6.0, 'severity': 1.0},\n"
        "         {'operation.rig_speed': 9.0, 'severity': 0.5}]\n"
        f"sweep_lines(table, 'operation.rig_speed', ['severity'], r'{tmp_path / 'p.png'}')\n"
        "assert plt.get_fignums() == [], plt.get_fignums()\n")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
    assert (tmp_path / "p.png").stat().st_size > 1000


def test_there_is_a_notebook():
    assert NOTEBOOKS

"""The quick start runs as written: every Python block of ``docs/quickstart.md``, in order,
in a fresh virtual environment outside the checkout, with hilmpc installed there by pip
from a wheel of the checkout (not editable: the shipped scenarios, models and C sources
must come with the package). The dependencies are the test environment's own, reached
through a ``.pth`` file, so that the test downloads nothing; hilmpc itself must be the
new environment's (checked)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import sysconfig
import venv

import pytest

from tests.conftest import ROOT

pytestmark = [pytest.mark.slow, pytest.mark.compiler]


def python_blocks(page: str) -> list[str]:
    """The fenced ``python`` blocks of a Markdown page, in order."""
    return re.findall(r"```python\n(.*?)```", page, re.S)


def test_every_python_block_of_the_quick_start_runs_outside_the_checkout(tmp_path):
    blocks = python_blocks((ROOT / "docs" / "quickstart.md").read_text())
    assert len(blocks) >= 5, "the quick start lost its Python blocks"
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w",
                    str(wheels), str(ROOT)], check=True, cwd=tmp_path)
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=True)
    python = env_dir / "bin" / "python"
    site = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig."
                           "get_paths()['purelib'])"], capture_output=True, text=True,
                          check=True).stdout.strip()
    (tmp_path / "venv" / site.split(str(env_dir) + "/", 1)[1] / "deps.pth").write_text(
        sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run([str(python), "-m", "pip", "install", "--quiet", "--no-deps",
                    "--no-index", *map(str, wheels.glob("hilmpc-*.whl"))], check=True)
    work = tmp_path / "user"
    work.mkdir()
    script = work / "quickstart.py"
    script.write_text("import hilmpc, sys\nassert hilmpc.__file__.startswith(sys.prefix), "
                      "hilmpc.__file__\n" + "\n".join(blocks))
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    env.update(HOME=str(work), HILMPC_CACHE=str(tmp_path / "cache"), MPLBACKEND="Agg")
    run = subprocess.run([str(python), str(script)], cwd=work, env=env,
                         capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    lines = run.stdout.splitlines()
    # what the page's blocks print: the stick-slip metrics, the J2 of the predictive phase
    assert lines[0].startswith("period ") and "severity" in lines[0]
    assert (work / "results" / "stick_slip_8s" / "metrics.json").is_file()
    assert (work / "stick_slip.png").stat().st_size > 10_000
    j2 = float(lines[4].split()[1])
    assert lines[4].startswith("True") and j2 < 0.03, lines[4]
    assert (work / "ctl" / "include" / "hilmpc.h").is_file()
    assert (work / "ctl" / "libhilmpc.a").is_file()

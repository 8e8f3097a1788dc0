"""Shared helpers: small description and scenario files written into a temp directory."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# the builds whose point is not the optimised code (equivalence, links, the FMU's SIL
# library): -O0 compiles the generated functions 2-3x faster than -O1 and 3-6x faster than
# -O2 (measured on hilmpc_model.c, torsion / two / five channels: 1.6 / 4.1 / 8.0 s at -O0,
# 5.6 / 13.0 / 14.8 s at -O1, 11.7 / 18.6 / 27.9 s at -O2) and gives the same IEEE results
# (C99, no fast-math, no contraction). The shipped -O2 is built warning-free for every
# channel set (the torsion fixture, test_equivalence_with_the_limits_binding, the rock
# identification with the MHE, the FMUs)
CHECK_CFLAGS = "-O0 -Werror"

PIPE_MODEL = """
name = "uniform-pipe"
[[sections]]
kind = "drill_pipe"
length = "1000 m"
outer_diameter = "127.0 mm"
inner_diameter = "108.6 mm"
{extra_section}
[bit]
diameter = "215.9 mm"
mass = "{bit_mass}"
inertia = "{bit_inertia}"
[bit.friction]
static_friction = 0.8
kinetic_friction = 0.5
[mesh]
element_length = "{h}"
{extra}
"""


def pytest_configure(config):
    """Each test process (every xdist worker runs this) with one BLAS thread, as the CLI
    and the sweep workers run (:mod:`hilmpc.threads`: two workers on two cores with
    OpenBLAS's default threads took 55 % longer), and the compiled controllers' cache in
    the checkout."""
    from hilmpc.threads import single_blas_thread

    single_blas_thread()
    # the loop's compiled controllers (hilmpc.controller.compiled): cached in the checkout,
    # shared by the workers, not the user's; built at -O0 (see CHECK_CFLAGS)
    os.environ.setdefault("HILMPC_CACHE", str(ROOT / ".pytest_cache" / "hilmpc"))
    os.environ.setdefault("HILMPC_CFLAGS", "-O0")


def pytest_collection_modifyitems(config, items):
    """The tests that share a module-scoped fixture (a generated and built project, a
    reference run) run on one xdist worker (``--dist loadgroup``), which builds it once
    instead of once per worker."""
    for item in items:
        defs = getattr(item, "_fixtureinfo", None)
        for name in item.fixturenames:
            fixture = defs.name2fixturedefs.get(name) if defs else None
            if fixture and fixture[-1].scope == "module":
                item.add_marker(pytest.mark.xdist_group(f"{item.module.__name__}.{name}"))
                break


def model_text(bit_mass: str = "0 kg", bit_inertia: str = "0 kg*m^2", h: str = "5 m",
               extra_section: str = "", extra: str = "") -> str:
    return PIPE_MODEL.format(bit_mass=bit_mass, bit_inertia=bit_inertia, h=h,
                             extra_section=extra_section, extra=extra)


@pytest.fixture
def write(tmp_path):
    """write(name, text) -> path of a file in the test's temporary directory."""

    def _write(name: str, text: str) -> Path:
        p = tmp_path / name
        p.write_text(text)
        return p

    return _write


def run_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hilmpc.cli", *args], capture_output=True,
                          text=True, cwd=cwd or ROOT, timeout=600)

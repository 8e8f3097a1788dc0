"""The loop's controller is the compiled step, its parameters set from
Python at run time, its library built once per model and kept in a cache
(:mod:`hilmpc.controller.compiled`)."""

import re

import numpy as np
import pytest

from hilmpc.config.loader import load_scenario
from hilmpc.controller.compiled import controller_library
from hilmpc.controller.params import FIELDS
from hilmpc.controller.project import (
    TEMPLATES,
    build,
    build_controller,
    controller_scenario,
    generate,
)
from hilmpc.controller.sil import c_controller_factory
from hilmpc.hil.runner import run_mode
from tests.conftest import CHECK_CFLAGS, ROOT

# the generated C step is built (the loop's controller, a project, a harness)
pytestmark = pytest.mark.compiler

SHORT = {"hil.estimator": "kalman", "simulation.duration": 1.0,
         "simulation.analysis_start": 0.5}


def _scenario(**extra):
    return controller_scenario(load_scenario(ROOT / "scenarios/hil_phases.toml",
                                             {**SHORT, **extra}))


def test_the_parameter_list_is_the_struct():
    """The one list of fields (hilmpc.controller.params.FIELDS) names the fields of
    hilmpc_params in hilmpc.h, in their order: the defaults and the run-time table are
    written from it."""
    header = (TEMPLATES / "hilmpc.h").read_text()
    body = re.search(r"typedef struct \{(.*?)\} hilmpc_params;", header, re.S).group(1)
    body = re.sub(r"/\*.*?\*/", "", body, flags=re.S)
    body = re.sub(r"^\s*#.*$", "", body, flags=re.M)
    names = [n for decl in body.split(";") if decl.strip()
             for n in re.findall(r"([A-Za-z_]\w*)\s*(?:\[[^\]]*\])?\s*(?:,|$)",
                                 decl.strip())]
    assert names == [name for name, _, _ in FIELDS]


def _entries(cache) -> list:
    """The cache's entries (not its lock files nor a build under way)."""
    return [p for p in (cache / "controllers").iterdir() if not p.name.startswith(".")]


def _runs(tmp_path, monkeypatch, *scenarios):
    monkeypatch.setenv("HILMPC_CACHE", str(tmp_path))
    return [run_mode(sc) for sc in scenarios]


def test_a_retuned_scenario_runs_the_cached_library(tmp_path, monkeypatch):
    """A move weight three times the file's: the same model, so the library built for
    the first scenario runs the second with its own parameters, written at run time: the
    run differs from the first and equals the run of a project generated for the second
    (its parameters compiled in)."""
    first, retuned = _scenario(), _scenario(**{"hil.mpc_move_weight": 3e-2})
    a, b = _runs(tmp_path / "cache", monkeypatch, first, retuned)
    assert len(_entries(tmp_path / "cache")) == 1  # one build
    project = tmp_path / "retuned"
    generate(retuned, project)
    build(project, cflags=CHECK_CFLAGS, target="libhilmpc.so")
    own = run_mode(retuned, controller_factory=c_controller_factory(project))
    torque = own.signals["actuator_torque"]
    assert np.array_equal(b.signals["actuator_torque"], torque)
    assert np.max(np.abs(a.signals["actuator_torque"] - torque)) > 1e-3 * np.abs(torque).max()
    # another model (a longer blind time sizes the command history): another build
    _runs(tmp_path / "cache", monkeypatch, _scenario(**{"hil.blind_time": 0.2}))
    assert len(_entries(tmp_path / "cache")) == 2


def test_parameters_of_another_model_are_refused(tmp_path, monkeypatch):
    from hilmpc.controller.sil import CController

    monkeypatch.setenv("HILMPC_CACHE", str(tmp_path))
    sc = _scenario()
    library, params = controller_library(sc, build_controller(sc), CHECK_CFLAGS)
    good = CController(library, 1, params=params)
    assert good.model_hash == params["model_hash"]
    with pytest.raises(RuntimeError, match="another model"):
        CController(library, 1, params={**params, "model_hash": 12345})
    wrong = {**params, "limit": np.ones(2)}  # two channels' limits for a one-channel one
    with pytest.raises(ValueError, match="'limit': 2 values"):
        CController(library, 1, params=wrong)
    del wrong["limit"]
    with pytest.raises(ValueError, match="missing.*limit"):
        CController(library, 1, params=wrong)


def _library_in_a_process(args):
    """A process of its own building (or finding) the scenario's library."""
    import os

    cache, cflags = args
    os.environ["HILMPC_CACHE"] = cache
    sc = _scenario()
    library, _ = controller_library(sc, build_controller(sc), cflags)
    return str(library)


def test_concurrent_builders_make_one_entry_and_a_broken_one_is_rebuilt(tmp_path):
    """Two processes that need the same model at once (a sweep's workers): one builds
    while the other waits on the lock, both get the same complete library and the cache
    one entry. An entry whose library was deleted is built again in its place."""
    from concurrent.futures import ProcessPoolExecutor

    cache = tmp_path / "cache"
    with ProcessPoolExecutor(2) as pool:
        libraries = list(pool.map(_library_in_a_process, [(str(cache), CHECK_CFLAGS)] * 2))
    assert libraries[0] == libraries[1]
    entries = _entries(cache)
    assert len(entries) == 1 and (entries[0] / "libhilmpc.so").is_file()
    (entries[0] / "libhilmpc.so").unlink()
    assert _library_in_a_process((str(cache), CHECK_CFLAGS)) == libraries[0]
    assert (entries[0] / "libhilmpc.so").is_file() and len(_entries(cache)) == 1


def test_an_unwritable_cache_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys):
    """HILMPC_CACHE naming a file: the run says so in one line (exit 2), writes no
    result and leaves the file alone."""
    from hilmpc.cli import main

    blocker = tmp_path / "not_a_directory"
    blocker.write_text("a user's file\n")
    monkeypatch.setenv("HILMPC_CACHE", str(blocker))
    out = tmp_path / "result"
    code = main(["run", str(ROOT / "scenarios/hil_phases.toml"), "--out", str(out),
                 "--quiet", "--set", "simulation.duration=0.2",
                 "--set", "simulation.analysis_start=0.1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "HILMPC_CACHE" in err[0], err
    assert not out.exists() and blocker.read_text() == "a user's file\n"

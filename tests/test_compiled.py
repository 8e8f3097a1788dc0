"""Issue [F] 4: the compiled controller's parameters set from Python at run time, its
library built once per model and kept in a cache (:mod:`hilmpc.codegen.compiled`)."""

import re

import numpy as np
import pytest

from hilmpc.codegen.compiled import compiled_controller, compiled_controller_factory
from hilmpc.codegen.params import FIELDS
from hilmpc.codegen.project import TEMPLATES, build_controller, controller_scenario
from hilmpc.codegen.sil import record
from hilmpc.config.loader import load_scenario
from hilmpc.hil.cosim import run_hil
from tests.conftest import CHECK_CFLAGS, ROOT

SHORT = {"hil.estimator": "kalman", "simulation.duration": 1.0,
         "simulation.analysis_start": 0.5}


def _scenario(**extra):
    return controller_scenario(load_scenario(ROOT / "scenarios/hil_phases.toml",
                                             {**SHORT, **extra}))


def test_the_parameter_list_is_the_struct():
    """The one list of fields (hilmpc.codegen.params.FIELDS) names the fields of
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


def test_a_retuned_scenario_runs_the_cached_library(tmp_path, monkeypatch):
    """A move weight three times the file's: the same model, so the library built for
    the first scenario runs the second with its own parameters (the run differs from the
    first and equals the Python controller's of the second)."""
    monkeypatch.setenv("HILMPC_CACHE", str(tmp_path))
    first, retuned = _scenario(), _scenario(**{"hil.mpc_move_weight": 3e-2})
    factory = compiled_controller_factory(CHECK_CFLAGS)
    a = run_hil(first, controller_factory=factory)
    b = run_hil(retuned, controller_factory=factory)
    assert len(list((tmp_path / "controllers").iterdir())) == 1  # one build, no leftovers
    py, _ = record(retuned)
    torque = py.signals["actuator_torque"]
    scale = np.abs(torque).max()
    assert np.max(np.abs(b.signals["actuator_torque"] - torque)) <= 1e-6 * scale
    assert np.max(np.abs(a.signals["actuator_torque"] - torque)) > 1e-3 * scale
    # another model (a longer blind time sizes the command history): another build
    run_hil(_scenario(**{"hil.blind_time": 0.2}), controller_factory=factory)
    assert len(list((tmp_path / "controllers").iterdir())) == 2


def test_parameters_of_another_model_are_refused(tmp_path, monkeypatch):
    from hilmpc.codegen.functions import default_parameters
    from hilmpc.codegen.sil import CController

    monkeypatch.setenv("HILMPC_CACHE", str(tmp_path))
    sc = _scenario()
    ctl = build_controller(sc)
    good = compiled_controller(sc, cflags=CHECK_CFLAGS, controller=ctl)
    params = {**default_parameters(ctl, sc), "model_hash": 12345}
    with pytest.raises(RuntimeError, match="another model"):
        CController(good.library, 1, params=params)
    params["model_hash"] = good.model_hash
    params["limit"] = np.ones(2)  # two channels' limits for a one-channel controller
    with pytest.raises(ValueError, match="'limit': 2 values"):
        CController(good.library, 1, params=params)
    del params["limit"]
    with pytest.raises(ValueError, match="missing.*limit"):
        CController(good.library, 1, params=params)

"""The sweep's execution: workers compute and the client writes; a point that fails is
retried, then reported, and the others go on."""

from __future__ import annotations

import json

import pytest

from hilmpc import parameter_sweep as sweep_module
from hilmpc.errors import NumericalFailure, RunFailure
from hilmpc.parameter_sweep import input_files, run_sweep
from tests.conftest import ROOT

SHORT = {"simulation.model": "m1", "simulation.duration": 2.0,
         "simulation.analysis_start": 1.0, "outputs.plots": False}


def test_the_files_a_point_names_travel_with_it(tmp_path):
    survey = tmp_path / "well.csv"
    survey.write_text("md [m],inclination [deg],azimuth [deg]\n0,0,0\n100,1,0\n")
    doc = {"model": {"well": {"survey": str(survey)}, "name": "/not/a/file"},
           "list": [str(survey)], "relative": "well.csv"}
    assert input_files(doc) == {str(survey): survey.read_bytes()}


def test_a_failed_point_is_retried_then_one_line_and_the_others_go_on(tmp_path, monkeypatch,
                                                                    capsys):
    real = sweep_module.compute_point
    calls = []

    def flaky(doc, *args):
        calls.append(doc["operation"]["weight_on_bit"])
        if doc["operation"]["weight_on_bit"] == 90000.0:
            raise NumericalFailure("the run diverged at t = 1.2 s (bit speed)")
        return real(doc, *args)

    monkeypatch.setattr(sweep_module, "compute_point", flaky)
    out = tmp_path / "s"
    with pytest.raises(RunFailure, match="1 of 3 sweep points failed"):
        run_sweep(ROOT / "scenarios" / "stick_slip.toml", out,
                  ["operation.weight_on_bit=60000:120000:3"], SHORT, progress=False,
                  retries=2)
    assert calls.count(90000.0) == 3  # the first run and two retries
    err = capsys.readouterr().err
    assert "sweep point 001 failed: NumericalFailure: the run diverged" in err
    work = tmp_path / ".s.partial"
    table = (work / "table.csv").read_text().splitlines()
    assert table[0].endswith(",failed") or "failed" in table[0].split(",")
    assert "the run diverged" in table[2] and "the run diverged" not in table[1] + table[3]
    assert (work / "points" / "000" / "metrics.json").is_file()
    assert not (work / "points" / "001").exists() and not out.exists()
    # --resume runs the failed point only, and then the sweep is complete
    monkeypatch.setattr(sweep_module, "compute_point", real)
    summary = run_sweep(ROOT / "scenarios" / "stick_slip.toml", out,
                        ["operation.weight_on_bit=60000:120000:3"], SHORT, progress=False,
                        resume=True)
    assert summary["resumed_points"] == 2 and summary["retried_points"] == 0
    assert len(json.loads((out / "sweep.json").read_text())["table"]) == 3

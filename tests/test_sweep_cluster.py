"""Sweeps on a Dask cluster whose workers share nothing with the client but the scheduler's
address: a ``dask scheduler`` and two ``dask worker`` processes, each worker in a working
directory, HOME and TMPDIR of its own. Workers compute, the client writes."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import ROOT

distributed = pytest.importorskip("distributed")
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("dask_cluster")]

POINTS = ["--set", "simulation.model=m1", "--set", "simulation.duration=3",
          "--set", "simulation.analysis_start=1.5", "--set", "outputs.plots=false",
          "--param", "operation.weight_on_bit=60000:120000:4", "--quiet"]
DASK = str(Path(sys.executable).with_name("dask"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _isolated(base: Path, name: str) -> tuple[Path, dict]:
    """A directory of its own, and an environment whose HOME and TMPDIR are in it."""
    home = base / name
    (home / "tmp").mkdir(parents=True)
    env = {k: v for k, v in os.environ.items() if k not in ("HOME", "TMPDIR", "PWD")}
    env.update(HOME=str(home), TMPDIR=str(home / "tmp"), OPENBLAS_NUM_THREADS="1")
    return home, env


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """(address, {name: worker process}, start_worker): the scheduler and two workers."""
    base = tmp_path_factory.mktemp("cluster")
    address = f"tcp://127.0.0.1:{_free_port()}"
    home, env = _isolated(base, "scheduler")
    procs = [subprocess.Popen([DASK, "scheduler", "--host", "127.0.0.1", "--port",
                               address.rsplit(":", 1)[1], "--no-dashboard"], cwd=home,
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    workers: dict[str, subprocess.Popen] = {}

    def start_worker(name: str) -> subprocess.Popen:
        whome, wenv = _isolated(base, name)
        workers[name] = subprocess.Popen(
            [DASK, "worker", address, "--nworkers", "1", "--nthreads", "1",
             "--no-dashboard", "--name", name], cwd=whome, env=wenv,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        procs.append(workers[name])
        return workers[name]

    start_worker("w1")
    start_worker("w2")
    with distributed.Client(address, timeout=60) as client:
        client.wait_for_workers(2, timeout=120)
    yield address, workers, start_worker
    for p in procs:
        p.terminate()
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()


def _sweep(args: list[str], cwd: Path, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hilmpc.cli", "sweep", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=600, **kwargs)


TIMING = ("real_time_factor", "wall_time_s")  # the machine's speed, not the result


def _table(out: Path) -> list[list[str]]:
    """table.csv without its wall-clock columns, cell by cell as written."""
    rows = [line.split(",") for line in (out / "table.csv").read_text().splitlines()]
    keep = [i for i, name in enumerate(rows[0]) if name not in TIMING]
    return [[row[i] for i in keep] for row in rows]


def test_a_user_s_scenario_with_relative_and_absolute_out(cluster, tmp_path):
    address, _, _ = cluster
    user = tmp_path / "user"
    (user / "models").mkdir(parents=True)
    shutil.copy(ROOT / "models" / "reference_string.toml", user / "models" / "mine.toml")
    text = (ROOT / "scenarios" / "stick_slip.toml").read_text()
    (user / "mine.toml").write_text(text.replace("../models/reference_string.toml",
                                                 "models/mine.toml"))
    local = _sweep(["mine.toml", "--out", "local", "--jobs", "2", *POINTS], user)
    assert local.returncode == 0, local.stderr
    relative = _sweep(["mine.toml", "--out", "on_dask", "--scheduler", address, *POINTS], user)
    assert relative.returncode == 0, relative.stderr
    absolute = _sweep(["mine.toml", "--out", str(tmp_path / "abs"), "--scheduler", address,
                       *POINTS], user)
    assert absolute.returncode == 0, absolute.stderr
    # the same table, bit for bit, whoever computed the points
    assert _table(user / "on_dask") == _table(user / "local") == _table(tmp_path / "abs")
    assert (user / "on_dask" / "points" / "003" / "timeseries.csv").is_file()
    resolved = (user / "on_dask" / "points" / "000" / "scenario.resolved.toml").read_text()
    assert "hilmpc-point-" not in resolved  # no worker's path in the results
    summary = json.loads((user / "on_dask" / "sweep.json").read_text())
    assert summary["executor"] == f"dask:{address}" and summary["points"] == 4


def test_a_survey_travels_with_its_point(cluster, tmp_path):
    """A point naming a survey file: the file goes with the task, the workers have none."""
    address, _, _ = cluster
    user = tmp_path / "user"
    user.mkdir()
    for name in ("j_well_stick_slip.toml",):
        text = (ROOT / "scenarios" / name).read_text()
        (user / name).write_text(text.replace("../models/", f"{ROOT / 'models'}/"))
    args = ["j_well_stick_slip.toml", "--set", "simulation.duration=1", "--set",
            "simulation.analysis_start=0.5", "--set", "outputs.plots=false", "--param",
            "operation.weight_on_bit=80000,100000", "--quiet", "--out"]
    on_dask = _sweep([*args, "d", "--scheduler", address], user)
    assert on_dask.returncode == 0, on_dask.stderr
    local = _sweep([*args, "p", "--jobs", "2"], user)
    assert local.returncode == 0, local.stderr
    assert _table(user / "d") == _table(user / "p")


def _started(args: list[str], cwd: Path, out: str) -> tuple[subprocess.Popen, Path]:
    """A sweep started in the background, once its first point is written: (the client
    process, the points' directory)."""
    sweep = subprocess.Popen([sys.executable, "-m", "hilmpc.cli", "sweep", *args], cwd=cwd,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    points = cwd / f".{out}.partial" / "points"
    deadline = time.monotonic() + 300
    while not any(points.glob("[0-9]*")) and time.monotonic() < deadline:
        time.sleep(0.2)
    return sweep, points


def test_a_worker_killed_mid_sweep_and_the_client_killed_and_resumed(cluster, tmp_path):
    address, workers, start_worker = cluster
    slow = ["stick_slip", "--set", "simulation.model=m1", "--set", "simulation.duration=20",
            "--set", "simulation.analysis_start=10", "--set", "outputs.plots=false",
            "--param", "operation.weight_on_bit=60000:120000:6", "--quiet", "--out", "s",
            "--scheduler", address]
    sweep, points = _started(slow, tmp_path, "s")
    assert sweep.poll() is None, "the sweep ended before a worker could be killed"
    workers["w1"].kill()  # a worker dies with a point in hand
    workers["w1"].wait()
    out, err = sweep.communicate(timeout=600)
    assert sweep.returncode == 0, err
    summary = json.loads((tmp_path / "s" / "sweep.json").read_text())
    assert summary["points"] == 6 and len(_table(tmp_path / "s")) == 7
    print("retried after the kill:", summary["retried_points"])
    start_worker("w1b")
    # the client killed: its completed points are kept, --resume runs the others
    slow[slow.index("s")] = "r"
    sweep, points = _started(slow, tmp_path, "r")
    assert sweep.poll() is None, "the sweep ended before it could be killed"
    sweep.send_signal(signal.SIGKILL)
    sweep.wait()
    kept = sorted(p.name for p in points.glob("[0-9]*"))
    assert kept and len(kept) < 6
    resumed = _sweep([*slow, "--resume"], tmp_path)
    assert resumed.returncode == 0, resumed.stderr
    summary = json.loads((tmp_path / "r" / "sweep.json").read_text())
    assert summary["resumed_points"] >= len(kept)
    assert _table(tmp_path / "r") == _table(tmp_path / "s")

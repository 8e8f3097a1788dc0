"""Issue [G], the well path: minimum curvature against closed forms (a constant build is a
circular arc) and an independent integration of the path's tangent; the surveys shipped;
bad surveys refused with one line."""

import json
import math

import numpy as np
import pytest

from hilmpc.cli import main
from hilmpc.well.path import WellPath, tangent
from hilmpc.well.survey import checked_survey, read_survey
from tests.conftest import ROOT
from tests.test_bad_input import check_error


def test_a_constant_build_is_the_circular_arc():
    """3 deg/30 m from vertical to horizontal, stations every 30 m: TVD = R sin I and the
    departure R (1 - cos I), R = 30 m / 3 deg, at the stations and between them."""
    rate = math.radians(3.0) / 30.0
    md = np.arange(0.0, 901.0, 30.0)
    well = WellPath(md, rate * md, np.full(md.size, math.radians(30.0)))
    R = 1.0 / rate
    s = np.linspace(0.0, 900.0, 377)  # between the stations too
    pos, t = well.at(s)
    inc = rate * s
    np.testing.assert_allclose(pos[:, 2], R * np.sin(inc), atol=1e-9)
    np.testing.assert_allclose(np.hypot(pos[:, 0], pos[:, 1]), R * (1 - np.cos(inc)),
                               atol=1e-9)
    np.testing.assert_allclose(t, tangent(inc, np.full(s.size, math.radians(30.0))),
                               atol=1e-12)
    np.testing.assert_allclose(well.dogleg_severity, 3.0, rtol=1e-12)
    np.testing.assert_allclose(well.curvature, 1.0 / R, rtol=1e-12)


def _integrated(well: WellPath, md: np.ndarray, n: int = 400) -> np.ndarray:
    """Positions by composite Simpson quadrature of the arc's tangent, interpolated by
    angle between the stations' tangents (the definition of the minimum-curvature
    path), from the first station: an integration independent of the closed form."""
    t = tangent(well.inclination, well.azimuth)
    out, p = [], np.zeros(3)
    for i in range(md.size - 1):
        a, b = t[i], t[i + 1]
        beta = math.acos(min(1.0, float(a @ b)))
        u = np.linspace(0.0, 1.0, 2 * n + 1)[:, None]
        if beta < 1e-12:
            tt = np.repeat(a[None], u.size, axis=0)
        else:
            tt = (np.sin((1 - u) * beta) * a + np.sin(u * beta) * b) / math.sin(beta)
        w = np.ones(2 * n + 1)
        w[1:-1:2], w[2:-1:2] = 4.0, 2.0
        out.append(p.copy())
        p = p + (md[i + 1] - md[i]) / (6 * n) * (w[:, None] * tt).sum(axis=0)
    out.append(p)
    return np.array(out)


def test_minimum_curvature_against_an_independent_integration():
    """A seeded 3-D survey (build, turn, drop, a horizontal stretch): every station within
    1e-6 m of the quadrature of its tangent (issue [G]'s figure)."""
    rng = np.random.default_rng(11)
    md = np.concatenate([[0.0], np.cumsum(rng.uniform(10.0, 95.0, 40))])
    inc = np.clip(np.cumsum(rng.normal(0.0, math.radians(2.0), md.size)), 0.0, math.pi / 2)
    azi = np.mod(np.cumsum(rng.normal(0.0, math.radians(4.0), md.size)), 2 * math.pi)
    well = checked_survey(None, md, inc, azi)
    ref = _integrated(well, md)
    err = np.abs(well.stations - ref).max()
    assert err <= 1e-6, err
    pos, _ = well.at(md)
    np.testing.assert_allclose(pos, well.stations, atol=1e-9)  # continuous at stations


def test_shipped_surveys(tmp_path, capsys):
    """The J-well: vertical to 600 m, 3 deg/30 m to 45 deg, held to 2500 m MD: TVD
    600 + R sin 45 + 1450 cos 45 and the displacement R (1 - cos 45) + 1450 sin 45."""
    R = 30.0 / math.radians(3.0)
    assert main(["well", str(ROOT / "models/wells/j_well.csv"), "--out",
                 str(tmp_path / "j"), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["tvd_m"] == pytest.approx(600 + R * math.sin(math.pi / 4) + 1450 / math.sqrt(2),
                                       abs=1e-6)
    assert s["horizontal_displacement_m"] == pytest.approx(
        R * (1 - 1 / math.sqrt(2)) + 1450 / math.sqrt(2), abs=1e-6)
    assert s["max_dls_deg_30m"] == pytest.approx(3.0, rel=1e-9)
    assert (tmp_path / "j" / "well.png").stat().st_size > 10_000
    rows = np.loadtxt(tmp_path / "j" / "well_path.csv", delimiter=",", skiprows=1)
    assert rows[-1, 0] == 2500.0 and rows[-1, 5] == pytest.approx(s["tvd_m"], abs=1e-6)
    s_well = read_survey(ROOT / "models/wells/s_well.toml")
    assert s_well.inclination[-1] == 0.0 and s_well.dogleg_severity.max() == pytest.approx(2.5)


CSV = "md [m],inclination [deg],azimuth [deg]\n0,0,0\n100,2,45\n200,4,45\n"


@pytest.mark.parametrize("text,key,problem", [
    (CSV.replace("200,4", "90,4"), "station[2].md", "must be greater than the previous"),
    (CSV.replace("200,4", "200,190"), "station[2].inclination", "outside 0-180 deg"),
    (CSV.replace("200,4", "110,20"), "station[2]", "dogleg severity"),
    (CSV.replace("inclination [deg]", "inclination"), "inclination", "needs its unit"),
    (CSV.replace("azimuth [deg]", "bearing [deg]"), "azimuth", "missing column"),
    (CSV.replace("200,4", "200,four"), "station[2].inclination", "cannot read"),
    ("md [m],inclination [deg],azimuth [deg]\n0,0,0\n", "station", "at least two stations"),
])
def test_bad_survey(tmp_path, capsys, text, key, problem):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    check_error(capsys, ["well", str(path), "--out", str(tmp_path / "o")], "bad.csv", key,
                problem)
    assert not (tmp_path / "o").exists()


def test_bad_toml_survey(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text('[[station]]\nmd = "0 m"\ninclination = "0 deg"\nazimuth = "0 deg"\n'
                    '[[station]]\nmd = "100 m"\ninclination = "5 m"\nazimuth = "0 deg"\n')
    check_error(capsys, ["well", str(path)], "bad.toml", "station[1].inclination",
                "expected a angle")

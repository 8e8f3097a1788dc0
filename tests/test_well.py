"""Minimum curvature against closed forms (a constant build is a
circular arc) and an independent integration of the path's tangent; the surveys shipped;
bad surveys refused with one line."""

import json
import math

import numpy as np
import pytest

from hilmpc.cli import main
from hilmpc.config.survey import checked_survey, read_survey
from hilmpc.well.path import WellPath, tangent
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
    1e-6 m of the quadrature of its tangent."""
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


# --- soft-string torque and drag


def _string(length: float, weight: float = 300.0, radius: float = 0.0635):
    from hilmpc.drag.torque_drag import StringLoads

    return StringLoads(np.array([length]), np.array([weight]), np.array([radius]))


@pytest.mark.parametrize("operation,sign", [("trip_out", 1), ("trip_in", -1),
                                            ("rotate_off_bottom", 0)])
def test_straight_inclined_hole_closed_form(operation, sign):
    """F = w L (cos I + sign mu sin I); rotating, T = mu w sin I r L."""
    from hilmpc.drag.torque_drag import torque_drag

    inc, L, mu, w, r = math.radians(35.0), 1500.0, 0.28, 310.0, 0.0635
    well = checked_survey(None, [0.0, L], [inc, inc], [0.4, 0.4])
    p = torque_drag(well, _string(L, w, r), L, operation, mu_cased=mu, mu_open=mu)
    assert p.hook_load == pytest.approx(w * L * (math.cos(inc) + sign * mu * math.sin(inc)),
                                        rel=1e-9)
    assert p.surface_torque == pytest.approx(0.0 if sign else mu * w * math.sin(inc) * r * L,
                                             rel=1e-9, abs=1e-9)


def test_vertical_hole_and_weight_on_bit():
    """Vertical: no wall contact, any friction; on bottom F = w L - WOB, T = TOB."""
    from hilmpc.drag.torque_drag import torque_drag

    well = checked_survey(None, [0.0, 2000.0], [0.0, 0.0], [0.0, 0.0])
    p = torque_drag(well, _string(2000.0), 2000.0, "rotate_on_bottom", wob=1e5,
                    torque_on_bit=4e3)
    assert p.hook_load == pytest.approx(300.0 * 2000.0 - 1e5, rel=1e-12)
    assert p.surface_torque == pytest.approx(4e3, rel=1e-12)
    assert np.abs(p.normal).max() < 1e-6


@pytest.mark.parametrize("operation,sign", [("trip_out", 1), ("trip_in", -1)])
def test_weightless_arc_is_the_capstan(operation, sign):
    """A weightless string pulled through a 90 deg build: F = F_bit exp(sign mu pi / 2)."""
    from hilmpc.drag.torque_drag import torque_drag

    md = [0.0, 100.0] + [100.0 + 30.0 * k for k in range(1, 11)] + [500.0]
    inc = [0.0, 0.0] + [math.radians(9.0 * k) for k in range(1, 11)] + [math.pi / 2]
    well = checked_survey(None, md, inc, np.zeros(len(md)))
    p = torque_drag(well, _string(500.0, weight=0.0), 500.0, operation, mu_cased=0.25,
                    mu_open=0.25, bit_force=1e5)
    assert p.hook_load == pytest.approx(1e5 * math.exp(sign * 0.25 * math.pi / 2), rel=1e-6)


def test_soft_string_against_an_independent_integration():
    """A seeded 3-D well (build and turn, never vertical), two string sections, a shoe:
    the hook load and torque against scipy's adaptive integration of Johancsik's scalar
    form, N = sqrt((F sin I dA/ds)^2 + (w sin I - F dI/ds)^2), with dI/ds and dA/ds by
    central differences of the path's inclination and azimuth: within 1e-6."""
    from scipy.integrate import solve_ivp

    from hilmpc.drag.torque_drag import StringLoads, torque_drag

    rng = np.random.default_rng(5)
    md = np.concatenate([[0.0], np.cumsum(rng.uniform(30.0, 90.0, 30))])
    inc = math.radians(10.0) + np.cumsum(rng.uniform(0.0, math.radians(1.8), md.size))
    azi = math.radians(40.0) + np.cumsum(rng.normal(0.0, math.radians(2.0), md.size))
    well = checked_survey(None, md, inc, azi)
    depth, shoe = float(md[-1]), 800.0
    string = StringLoads(np.array([200.0, 1e9]), np.array([1500.0, 280.0]),
                         np.array([0.0825, 0.0635]))
    for operation, sigma, rho in (("trip_out", 1, 0), ("trip_in", -1, 0),
                                  ("rotate_on_bottom", 0, 1)):
        p = torque_drag(well, string, depth, operation, mu_cased=0.18, mu_open=0.32,
                        shoe=shoe, wob=8e4 if rho else 0.0,
                        torque_on_bit=5e3 if rho else 0.0)

        def rhs(s, y, lo, hi, sigma=sigma, rho=rho):
            h = 1e-4
            s = min(max(s, lo + 2 * h), hi - 2 * h)  # the differences inside the interval
            (i0, i1), (a0, a1) = well.inclination_azimuth_at([s - h, s + h])
            i_mid = 0.5 * (i0 + i1)
            di, da = (i1 - i0) / (2 * h), (np.angle(np.exp(1j * (a1 - a0)))) / (2 * h)
            below = depth - s
            w, r = (1500.0, 0.0825) if below < 200.0 else (280.0, 0.0635)
            n = math.hypot(y[0] * math.sin(i_mid) * da, w * math.sin(i_mid) - y[0] * di)
            mu = 0.18 if s < shoe else 0.32
            return [-(w * math.cos(i_mid) + sigma * mu * n), -rho * mu * n * r]

        y = [-8e4 if rho else 0.0, 5e3 if rho else 0.0]
        knots = sorted({*md, depth - 200.0, shoe})[::-1]
        for a, b in zip(knots[:-1], knots[1:], strict=True):
            sol = solve_ivp(rhs, (a, b), y, rtol=1e-11, atol=1e-6, method="DOP853",
                            args=(b, a))
            y = sol.y[:, -1]
        assert p.hook_load == pytest.approx(y[0], rel=1e-6), operation
        assert p.surface_torque == pytest.approx(y[1], rel=1e-6, abs=1e-6), operation


def test_drag_command_and_the_rotating_hook_load(tmp_path, capsys):
    """``hilmpc drag``: rotating off bottom all friction is circumferential, so the hook
    load is the buoyed weight of each section times its true vertical height (any mu);
    the plots are written."""
    from hilmpc.config.loader import load_model
    from hilmpc.drag.torque_drag import StringLoads

    survey, model = ROOT / "models/wells/j_well.csv", ROOT / "models/reference_string.toml"
    assert main(["drag", str(survey), str(model), "--shoe", "1000", "--wob", "100",
                 "--json", "--out", str(tmp_path / "d")]) == 0
    s = json.loads(capsys.readouterr().out)
    well, string = read_survey(survey), StringLoads.from_model(load_model(model))
    ends = np.concatenate([[2500.0], 2500.0 - np.cumsum(string.lengths[:-1]), [0.0]])
    tvd = well.at(ends)[0][:, 2]
    expected = float(np.sum(string.weight * (tvd[:-1] - tvd[1:])))
    assert s["hook_load_kN"]["rotate_off_bottom"] == pytest.approx(expected * 1e-3, rel=1e-9)
    assert s["hook_load_kN"]["rotate_on_bottom"] == pytest.approx(expected * 1e-3 - 100,
                                                                  rel=1e-9)
    hl = s["hook_load_kN"]
    assert hl["trip_out"] > hl["rotate_off_bottom"] > hl["trip_in"] > hl["slide"]
    assert s["surface_torque_kNm"]["rotate_off_bottom"] > 0
    for name in ("profiles.png", "broomstick.png", "drag.json"):
        assert (tmp_path / "d" / name).is_file()


def test_drag_bad_input(tmp_path, capsys):
    survey, model = ROOT / "models/wells/j_well.csv", ROOT / "models/reference_string.toml"
    check_error(capsys, ["drag", str(survey), str(model), "--mu-open", "-0.1"], "",
                "--mu-open", "must be a finite number >= 0")
    check_error(capsys, ["drag", str(tmp_path / "none.csv"), str(model)], "none.csv", None,
                "survey file not found")


@pytest.mark.parametrize("name", ["j_well_torque_drag", "s_well_torque_drag",
                                  "horizontal_torque_drag"])
@pytest.mark.slow
def test_torque_drag_scenarios(tmp_path, capsys, name):
    """The shipped ``kind = "torque_drag"`` scenarios from the CLI, by name: figures,
    broomstick table and metrics. Closed forms: without friction (the broomstick's
    mu = 0 rows) and rotating (all friction circumferential) the hook load is the buoyed
    weight of each section times its true vertical height (less the WOB on bottom); the
    torque on bit is the bit law's at the rig speed, WOB R mu(W), worked out here from
    the model file's numbers."""
    import csv

    from hilmpc.config.loader import load_scenario
    from hilmpc.drag.torque_drag import OPERATIONS, StringLoads

    out = tmp_path / name
    assert main(["run", name, "--out", str(out), "--quiet"]) == 0
    assert "hook load tripping out" in capsys.readouterr().out
    for f in ("profiles.png", "broomstick.png", "broomstick.csv", "metrics.json"):
        assert (out / f).is_file(), f
    m = json.loads((out / "metrics.json").read_text())
    sc = load_scenario(ROOT / f"scenarios/{name}.toml")
    well, string = read_survey(sc.torque_drag.survey), StringLoads.from_model(sc.model)

    def tvd_weight(depth: float) -> float:
        ends = np.clip(np.concatenate([[depth], depth - np.cumsum(string.lengths[:-1]),
                                       [0.0]]), 0.0, depth)
        tvd = well.at(ends)[0][:, 2]
        return float(np.sum(string.weight * (tvd[:-1] - tvd[1:])))

    rows = list(csv.DictReader((out / "broomstick.csv").open()))
    assert len(rows) == 12
    for row in rows:
        d = float(row["bit_depth_m"])
        for op in ("trip_out", "trip_in", "rotate_off_bottom"):
            assert float(row[f"{op}_mu_0_kN"]) == pytest.approx(1e-3 * tvd_weight(d),
                                                                 rel=1e-9)
        # friction adds to the hook load tripping out, takes from it tripping in
        assert float(row["trip_out_mu_0.4_kN"]) >= float(row["trip_out_mu_0_kN"]) >= \
            float(row["trip_in_mu_0.4_kN"])
    depth = float(well.md[-1])
    hook = m["hook_load_kN"]
    wob_kn = sc.operation.weight_on_bit * 1e-3
    assert m["bit_depth_m"] == depth
    assert hook["rotate_off_bottom"] == pytest.approx(1e-3 * tvd_weight(depth), rel=1e-9)
    assert hook["rotate_on_bottom"] == pytest.approx(hook["rotate_off_bottom"] - wob_kn,
                                                     rel=1e-9)
    assert hook["trip_out"] > hook["rotate_off_bottom"] > hook["trip_in"] > hook["slide"]
    # reference_string: bit 215.9 mm; law 0.8 / 0.5, decay 0.9, reference speed 3 rad/s
    mu = 0.5 + 0.3 * math.exp(-0.9 * (60 * 2 * math.pi / 60) / 3.0)
    assert m["torque_on_bit_kNm"] == pytest.approx(wob_kn * 0.10795 * mu, rel=1e-12)
    assert m["surface_torque_kNm"]["rotate_on_bottom"] > m["torque_on_bit_kNm"]
    # the stiff string beside it (tests/test_stiff_string.py): within 2 % in hook load
    # (measured at most 1.4 %: sliding in the horizontal well, its pipe compressed by
    # 166 kN) and 3 % in torque of the soft string on these wells; rotating, the same
    # hook load (to the midpoint rule of the weight along the arcs, 6e-7 measured)
    stiff = m["stiff_string"]
    for op in OPERATIONS:
        assert abs(stiff[op]["hook_load_relative_to_soft"]) < 0.02, op
    for op in ("rotate_off_bottom", "rotate_on_bottom"):
        assert abs(stiff[op]["hook_load_relative_to_soft"]) < 1e-5
        assert abs(stiff[op]["surface_torque_relative_to_soft"]) < 0.03


def test_torque_drag_scenario_bad_input(tmp_path, capsys):
    """A missing survey, a [torque_drag] table in another kind of scenario, a bit below
    the survey: one line each, exit 2."""
    text = (ROOT / "scenarios/j_well_torque_drag.toml").read_text().replace(
        "../models/", f"{ROOT / 'models'}/")
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("j_well.csv", "none.csv"))
    check_error(capsys, ["run", str(bad), "--out", str(tmp_path / "o")], "bad.toml",
                "torque_drag.survey", "survey file not found: ")
    bad.write_text(text.replace('kind = "torque_drag"', 'kind = "simulation"'))
    check_error(capsys, ["run", str(bad), "--out", str(tmp_path / "o")], "bad.toml",
                "torque_drag", 'goes with kind = "torque_drag"')
    bad.write_text(text.replace('shoe = "1000 m"', 'shoe = "1000 m"\nbit_depth = "3000 m"'))
    check_error(capsys, ["run", str(bad), "--out", str(tmp_path / "o")], "",
                "torque_drag.bit_depth", "beyond the survey's last station")
    assert not (tmp_path / "o").exists()


def test_a_torque_drag_scenario_is_not_swept(tmp_path, capsys):
    """A sweep runs simulation and hil scenarios; it once ran a torque_drag scenario's
    points as stick-slip simulations."""
    check_error(capsys, ["sweep", "j_well_torque_drag", "--param",
                         "torque_drag.friction_open=0.2,0.3", "--out", str(tmp_path / "s")],
                "j_well_torque_drag.toml", "kind", "torque_drag scenario cannot be swept")
    assert not (tmp_path / "s").exists()

"""Formations: bit-face geometry against hand-computed values and an independent
quadrature of the face, the torque and bending-moment laws, and a short drilling run
across an interface."""

import math

import numpy as np
import pytest

from hilmpc.config.schema import Bit, FallingFriction, Formation, Operation, RockLayer
from hilmpc.physics.bitrock import BitRockLaw
from hilmpc.physics.formation import (
    face_load,
    segment_area,
    segment_centroid,
    transition_length,
)

R = 0.10795  # 8.5 in bit
SOFT = FallingFriction(static_friction=0.4, kinetic_friction=0.4)
HARD = FallingFriction(static_friction=0.8, kinetic_friction=0.5, decay=0.9,
                       reference_speed=3.0)


def two_rocks(alpha_deg: float, azimuth_deg: float = 0.0, k_soft=2e8, k_hard=1e9,
              weighting="area") -> Formation:
    return Formation(torque_weighting=weighting, layers=[
        RockLayer(friction=SOFT, contact_stiffness=k_soft, strength=20e6),
        RockLayer(top=0.15, interface_angle=math.radians(alpha_deg),
                  azimuth=math.radians(azimuth_deg), friction=HARD,
                  contact_stiffness=k_hard, strength=150e6)])


def test_segment_area_and_centroid_by_hand():
    assert float(segment_area(0.0, R)) == pytest.approx(math.pi * R * R / 2, rel=1e-14)
    # chord at R/2: R^2 acos(1/2) - (R/2)(sqrt(3) R / 2) = R^2 (pi/3 - sqrt(3)/4)
    assert float(segment_area(R / 2, R)) == pytest.approx(
        R * R * (math.pi / 3 - math.sqrt(3) / 4), rel=1e-14)
    assert float(segment_area(-R, R)) == pytest.approx(math.pi * R * R, rel=1e-14)
    assert float(segment_centroid(0.0, R)) == pytest.approx(4 * R / (3 * math.pi), rel=1e-14)


def test_transition_length():
    assert transition_length(math.radians(45), 2 * R) == pytest.approx(2 * R)
    assert transition_length(math.radians(89), 2 * R) == pytest.approx(
        2 * R / math.tan(math.radians(89)))
    assert transition_length(math.pi / 2, 2 * R) == 0.0
    f = two_rocks(45)
    L = transition_length(math.radians(45), 2 * R)
    before, after = face_load(f, 0.15 - L / 2, R), face_load(f, 0.15 + L / 2, R)
    assert float(before.fractions[1]) == pytest.approx(0.0, abs=1e-12)
    assert float(after.fractions[1]) == pytest.approx(1.0, abs=1e-12)
    assert float(before.offset[0]) == pytest.approx(0.0, abs=1e-12)


def test_half_face_by_hand():
    """At the interface's axis crossing each rock has half the face; the shares are
    k_i / (k_s + k_h) and the resultant sits at (k_s - k_h)/(k_s + k_h) 4R/(3 pi) along
    the azimuth (the centroids of the halves are at +-4R/(3 pi))."""
    k_s, k_h = 2e8, 1e9
    face = face_load(two_rocks(45, 0.0, k_s, k_h), 0.15, R)
    assert [float(a) for a in face.fractions] == pytest.approx([0.5, 0.5], abs=1e-14)
    assert [float(w) for w in face.shares] == pytest.approx([k_s / (k_s + k_h),
                                                             k_h / (k_s + k_h)], rel=1e-12)
    c = 4 * R / (3 * math.pi)
    assert float(face.offset[0]) == pytest.approx((k_s - k_h) / (k_s + k_h) * c, rel=1e-12)
    assert float(face.offset[1]) == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize("alpha,azimuth,depth", [(45, 30, 0.11), (45, -120, 0.19),
                                                 (60, 200, 0.16), (89, 0, 0.1513)])
def test_face_against_quadrature(alpha, azimuth, depth):
    """Area fraction and pressure-resultant offset against a direct midpoint quadrature
    of the face: a point (y, z) is in the hard rock if its depth is below the plane,
    depth > top + s / tan(alpha) with s its offset along the azimuth."""
    f = two_rocks(alpha, azimuth)
    n = 1200
    g = (np.arange(n) + 0.5) / n * 2 * R - R
    y, z = np.meshgrid(g, g)
    inside = y**2 + z**2 <= R * R
    a = math.radians(azimuth)
    s = y * math.cos(a) + z * math.sin(a)
    hard = inside & (depth > 0.15 + s / math.tan(math.radians(alpha)))
    frac = hard.sum() / inside.sum()
    k = np.where(hard, 1e9, 2e8) * inside
    e_y, e_z = (k * y).sum() / k.sum(), (k * z).sum() / k.sum()
    face = face_load(f, depth, R)
    assert float(face.fractions[1]) == pytest.approx(frac, abs=2e-3)
    assert float(face.offset[0]) == pytest.approx(e_y, abs=2e-4)  # of R = 0.108 m
    assert float(face.offset[1]) == pytest.approx(e_z, abs=2e-4)


@pytest.mark.parametrize("weighting", ["area", "load"])
def test_torque_and_moment_laws(weighting):
    op = Operation(rig_speed=2 * math.pi, weight_on_bit=1e5, rate_of_penetration=10 / 3600)
    bit = Bit(diameter=2 * R, friction=HARD)
    f = two_rocks(45, 0.0, weighting=weighting)
    law = BitRockLaw(bit, op, f)
    wob, w = 1e5, 2.0
    face = face_load(f, 0.15, R)
    mu = [0.4, 0.5 + 0.3 * math.exp(-0.9 * w / 3.0)]
    c = face.fractions if weighting == "area" else face.shares
    delta = 10 / 3600  # m per revolution at 1 rev/s
    cutting = 0.5 * R * R * delta * (0.5 * 20e6 + 0.5 * 150e6)
    expected = wob * R * sum(float(ci) * m for ci, m in zip(c, mu, strict=True)) + cutting
    assert float(law.torque_magnitude(w, wob, 0.15)) == pytest.approx(expected, rel=1e-12)
    m_y, m_z = law.bending_moment(wob, 0.15)
    assert float(m_y) == pytest.approx(wob * float(face.offset[0]), rel=1e-12)
    # azimuth 0: the interface dips towards +y, the bit meets the hard rock on the -y
    # side, and the stiffer rock pulls the resultant there
    assert float(m_y) < 0
    # a single rock: the bit's own law, no moment
    plain = BitRockLaw(bit, op)
    assert float(plain.torque_magnitude(w, wob)) == pytest.approx(wob * R * mu[1])
    assert plain.bending_moment(wob) == (0.0, 0.0)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["formation_45", "formation_89"])
def test_formation_scenarios_run_from_the_cli(tmp_path, capsys, name):
    """Both inclination scenarios, shortened and with the interface moved to 1 s: plots
    and the drilling metrics are written."""
    import json

    from hilmpc.cli import main
    from tests.conftest import ROOT

    out = tmp_path / name
    assert main(["run", str(ROOT / f"scenarios/{name}.toml"), "--out", str(out), "--quiet",
                 "--model", "m1", "--set", "simulation.duration=3",
                 "--set", "simulation.analysis_start=1.5",
                 "--set", "formation.start_depth=0.3822" if name == "formation_45" else
                 "formation.start_depth=0.2769"]) == 0
    m = json.loads((out / "metrics.json").read_text())["drilling"]
    assert {p["phase"] for p in m["phases"]} >= {"transition 1"}
    assert m["bending_moment"]["peak_Nm"] > 0
    assert m["lateral_cut"]["amplitude_peak_m"] > 0
    for f in ("drilling.png", "lateral_spectrum.png", "timeseries.csv"):
        assert (out / f).is_file()
    capsys.readouterr()


def test_m1_follows_m0_through_the_89_deg_shock():
    """The lateral response at the cut to the shock of the 89 deg interface (met at
    0.5 s): M1 at its default lateral cut-off and contact spacing against M0, RMS
    amplitude and RMS above 5 Hz within 10 %."""
    from hilmpc.analysis.drilling import drilling_metrics
    from hilmpc.runner import load
    from hilmpc.sim.simulate import simulate
    from tests.conftest import ROOT

    out = {}
    for which in ("m0", "m1"):
        sc, _ = load(ROOT / "scenarios/formation_89.toml",
                     {"simulation.model": which, "simulation.duration": 6.0,
                      "simulation.analysis_start": 3.0, "formation.start_depth": 0.2764})
        r = simulate(sc, progress=False)
        out[which] = drilling_metrics(r.t, r.signals, sc.formation, sc.model.bit.diameter)
    a, b = out["m0"]["lateral_cut"], out["m1"]["lateral_cut"]
    assert b["amplitude_rms_m"] == pytest.approx(a["amplitude_rms_m"], rel=0.1)
    assert b["rms_above_5hz_m"] == pytest.approx(a["rms_above_5hz_m"], rel=0.1)
    assert a["rms_above_5hz_m"] > 1e-5  # the shock does excite the lateral vibration

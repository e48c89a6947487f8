"""Section 3 of the paper, number by number: paper value, ours (default and paper mode), truth.

Run with ``pytest -s tests/test_paper_reproduction.py`` to see the table. The truth is computed
from the plant model (sim.plant: eq. 2 exactly, 1/Bm, Jtot/Bm, extrema of the true FRF).
"""

import math

import pytest

from commissioning.method.excitation import three_traits
from sim.plant import dc_gain, frf_extrema, load_plant, time_constant
from tests.support.procedure import LIMITS, TS, tuned

SEED = 1


def run(plant, paper_mode, pi_rule="stiff"):
    """The procedure on the preset at Table 1's limits (Ts = TS), seed SEED; once per session."""
    return tuned(plant, SEED, paper_mode=paper_mode, pi_rule=pi_rule)


def rows():
    out = []
    a1, a2 = 10.0 / (2 * 2.8e-4), 10.0 / (4 * 2.8e-4)
    (al1, tt1), (al2, tt2) = three_traits(a1, 300, 500), three_traits(a2, 300, 500)
    for plant in ("rigid", "elastic"):
        d, p = run(plant, False), run(plant, True)
        pl = load_plant(plant)
        lv_d, lv_p = d.excitation.levels, p.excitation.levels
        out += [
            (plant, "Kf_hat (Nm)", 0.052, d.friction.kf, p.friction.kf, pl.Kf),
            (plant, "t_tot1 (s)", 1.6835, lv_d[0].t_tot, lv_p[0].t_tot, tt1),
            (plant, "alpha1", 0.0100, lv_d[0].alpha, lv_p[0].alpha, al1),
            (plant, "t_tot2 (s)", 1.7003, lv_d[1].t_tot, lv_p[1].t_tot, tt2),
            (plant, "alpha2", 0.0198, lv_d[1].alpha, lv_p[1].alpha, al2),
            (plant, "omega_min (rad/s)", 0.1, d.frf.omega_rad_s[0], p.frf.omega_rad_s[0], 0.1),
            (plant, "omega_max (rad/s) '5Ts'", math.nan, d.frf.omega_rad_s[-1], p.frf.omega_rad_s[-1], math.pi / (5 * TS)),
            (plant, "N", 200, len(d.frf.omega_rad_s) - 1, len(p.frf.omega_rad_s) - 1, 200),
            (plant, "k ((rad/s)/Nm)", 31.303 if plant == "rigid" else 31.3383, d.model.k, p.model.k, dc_gain(pl)),
            (plant, "tp (s)", 0.0173 if plant == "rigid" else 0.0196, d.model.tp, p.model.tp, time_constant(pl)),
            (plant, "Ti (s)", 0.0173 if plant == "rigid" else 0.0196, d.pi.ti, p.pi.ti, time_constant(pl)),
            (plant, "Kp (Nm/(rad/s))", 0.050, d.pi.kp, p.pi.kp, 10.0 / 200.0),
        ]
        if plant == "elastic":
            (wa, wr), = frf_extrema(pl)
            out += [
                (plant, "omega_r (rad/s) [Table 2: real 199.5]", 201.27, d.resonances[0].omega_r, p.resonances[0].omega_r, wr),
                (plant, "omega_a (rad/s) [Table 2: real 118.6]", 116.18, d.resonances[0].omega_a, p.resonances[0].omega_a, wa),
            ]
        else:
            out.append((plant, "resonance pairs", 0, len(d.resonances), len(p.resonances), 0))
        out += [
            (plant, "peak speed (rad/s) [Fig. 5/9, ~200]", math.nan, d.peaks.speed_rad_s, p.peaks.speed_rad_s, math.nan),
            (plant, "travel (rad)", math.nan, d.peaks.travel_rad, p.peaks.travel_rad, math.nan),
            (plant, "experiment (s) [Fig. 5: ~10, Fig. 9: ~12]", math.nan, d.excitation.duration_s, p.excitation.duration_s, math.nan),
        ]
    return out


def test_print_table(capsys):
    table = rows()
    with capsys.disabled():
        print(f"\nSection 3 reproduced (seed {SEED}, noise 3 mrad/s RMS, Ts = 1 ms)")
        print(f"{'plant':8s} {'quantity':42s} {'paper':>10s} {'ours':>10s} {'paper mode':>11s} {'true':>10s}")
        for plant, name, paper, ours, pm, true in table:
            print(f"{plant:8s} {name:42s} {paper:10.5g} {ours:10.5g} {pm:11.5g} {true:10.5g}")
    assert len(table) > 30


def test_plan_and_gain_exactly_as_table_1():
    for plant in ("rigid", "elastic"):
        lv = run(plant, True).excitation.levels  # paper mode: Table 1's plan on 2 Jm
        assert [round(x.t_tot, 4) for x in lv] == [1.6835, 1.7003]
        assert [round(x.alpha, 4) for x in lv] == [0.0100, 0.0198]
        assert "probe" not in run(plant, True).trace.phase
        for mode in (False, True):
            assert round(run(plant, mode, "paper").pi.kp, 3) == 0.050  # eq. 13


def test_default_plan_is_sized_on_the_measured_axis():
    # the default mode plans on the inertia and viscous friction a first short move showed
    # (excitation.plan_levels_measured): more of the speed limit than Table 1's plan, within it
    for plant in ("rigid", "elastic"):
        d, p = run(plant, False), run(plant, True)
        assert d.excitation.extra["probe"]["inertia_kg_m2"] == pytest.approx(load_plant(plant).total_inertia, rel=0.05)
        assert p.peaks.speed_rad_s < d.peaks.speed_rad_s <= 0.9 * LIMITS.speed_rad_s


def test_paper_mode_numbers():
    assert round(run("rigid", True).friction.kf, 3) == 0.052
    assert round(run("elastic", True).friction.kf, 3) == 0.052
    r = run("rigid", True)
    assert r.model.k == pytest.approx(31.303, rel=0.003)
    assert r.model.tp == pytest.approx(0.0175, rel=0.005)  # paper 0.0173: its grid point
    e = run("elastic", True)
    assert e.model.k == pytest.approx(31.3383, rel=0.003)
    assert e.model.tp == pytest.approx(0.0196, rel=0.02)  # the -3 dB point bent by the dip


def test_default_is_closer_to_the_truth():
    for plant in ("rigid", "elastic"):
        d, p = run(plant, False), run(plant, True)
        pl = load_plant(plant)
        assert abs(d.friction.kf - pl.Kf) < abs(p.friction.kf - pl.Kf)
        assert abs(d.model.tp - time_constant(pl)) <= abs(p.model.tp - time_constant(pl)) + 1e-6

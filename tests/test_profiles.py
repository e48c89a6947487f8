"""Drive profiles (commissioning.profiles): the strict loader, the unit conversions against
hand-computed values, the tuning map and its round trip for every shipped profile, placement."""

from __future__ import annotations

import math
import textwrap
from pathlib import Path

import numpy as np
import pytest

from commissioning.errors import UsageError
from commissioning.method.resonance import Biquad, Pair, pair_biquads, pole_replacement_biquad
from commissioning.profiles import (
    PROFILE_DIR,
    ObjectRef,
    cycle_time_s,
    cycle_values,
    find_profile,
    load_profile,
    place_filters,
    read_tuning,
    resolve_units,
    shipped_profiles,
    tuning_writes,
    velocity_si_unit_rad_s,
)
from commissioning.profiles.tuning import continuous_of, integral_to_drive, kp_to_drive

TS = 1e-3
SIM = (PROFILE_DIR / "sim.toml").read_text()


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "drive.toml"
    path.write_text(textwrap.dedent(text))
    return path


# --- loader ---------------------------------------------------------------------------------

def test_shipped_profiles_load_and_vendor_files_say_not_verified():
    names = shipped_profiles()
    assert {"sim", "cia402", "akd", "copley"} <= set(names)
    for name in names:
        p = load_profile(name)
        assert p.name == name and p.title
        assert p.hardware_verified is False
        if name not in ("sim", "cia402"):
            assert "NOT verified on hardware" in p.note
            assert "NOT VERIFIED ON HARDWARE" in (PROFILE_DIR / f"{name}.toml").read_text()


def test_find_profile_by_identity():
    assert find_profile({"vendor_id": 0xCAF, "product_code": 0x402, "revision": 0x10000}).name == "sim"
    assert find_profile({"vendor_id": 0x12345, "product_code": 1}) is None


def test_load_profile_by_path_equals_by_name(tmp_path):
    from dataclasses import replace

    by_path = load_profile(_write(tmp_path, SIM))
    assert by_path.eds == tmp_path / "sim.eds"  # relative to the profile's file
    assert replace(by_path, eds=None) == replace(load_profile("sim"), eds=None)


@pytest.mark.parametrize(("edit", "key"), [
    (lambda s: s + "\n[surprise]\nx = 1\n", "surprise"),
    (lambda s: s.replace('[cycle]\n', '[cycle]\nperiod = 1\n'), "period"),
    (lambda s: s.replace('object = "0x1006"', 'object = "1006"'), "object"),
    (lambda s: s.replace('object = "0x1006"', 'object = "0x1017"'), "object"),
    (lambda s: s.replace('unit = { scale_rad_s = 1e-6 }', 'unit = "furlongs"'), "unit"),
    (lambda s: s.replace('unit = { scale_rad_s = 1e-6 }', 'unit = { scale_rad_s = -1.0 }'), "scale_rad_s"),
    (lambda s: s.replace('unit = "Nm/(rad/s)"', 'unit = "Nm/rpm"'), "unit"),
    (lambda s: s.replace('form = "coefficients"', 'form = "fir"', 1), "form"),
    (lambda s: s.replace('where = "forward"', 'where = "sideways"', 1), "where"),
    (lambda s: s.replace('b0 = "0x2101:01", ', '', 1), "b0"),
    (lambda s: s.replace('signature = "save"', 'signature = "store"'), "signature"),
    (lambda s: s.replace('ti = { object = "0x2100:02", unit = "s" }',
                         'ti = { object = "0x2100:02", unit = "s" }\nki = { object = "0x2100:03", unit = "Hz" }'), "ti"),
    (lambda s: s.replace('hardware_verified = false', 'hardware_verified = "no"'), "hardware_verified"),
    (lambda s: s.replace('name = "sim"\n', ''), "name"),
    (lambda s: s.replace('1 = "over-speed"', 'one = "over-speed"'), "trips"),
])
def test_loader_refuses_bad_keys_and_values_naming_file_and_key(tmp_path, edit, key):
    path = _write(tmp_path, edit(SIM))
    with pytest.raises(UsageError) as err:
        load_profile(path)
    message = str(err.value)
    assert str(path) in message and key in message
    assert "\n" not in message


def test_loader_refuses_missing_file_unknown_name_and_bad_toml(tmp_path):
    with pytest.raises(UsageError, match="no such file"):
        load_profile(tmp_path / "absent.toml")
    with pytest.raises(UsageError, match="no drive profile 'nosuch'.*cia402"):
        load_profile("nosuch")
    with pytest.raises(UsageError, match="not valid TOML"):
        load_profile(_write(tmp_path, "[profile\n"))


def test_sim_profile_describes_the_simulator_exactly():
    """sim.toml against the simulator's own table (sim/objects.py, docs/drive-interface.md)."""
    from sim import EDS_PATH
    from sim import drive as sim_drive
    from sim import objects as obj

    p = load_profile("sim")
    assert p.eds.read_bytes() == EDS_PATH.read_bytes()  # python -m sim.objects writes both
    assert p.matches({"vendor_id": obj.VENDOR_ID, "product_code": obj.PRODUCT_CODE})
    for maps, table in ((p.rpdo, obj.RPDO_MAPPING), (p.tpdo, obj.TPDO_MAPPING)):
        assert {m.number: [r.key for r in m.map] for m in maps} == {
            n: [(i, s) for i, s, _ in entries] for n, (_, entries) in table.items()}
    assert p.store.value == obj.SAVE_SIGNATURE and p.store.object == ObjectRef(0x1010, 1)
    assert p.emcy_trips == {sim_drive.TRIP_OVER_SPEED: "over-speed",
                            sim_drive.TRIP_POSITION_LIMIT: "software position limit",
                            sim_drive.TRIP_SYNC_WATCHDOG: "SYNC watchdog"}
    assert (p.velocity_loop.kp.object, p.velocity_loop.ti.object) == (ObjectRef(0x2100, 1), ObjectRef(0x2100, 2))
    units = resolve_units(p, {(0x6076, 0): obj.DEFAULT_RATED_TORQUE_MNM})
    assert units.fine_torque_nm_per_count == 1e-6
    assert units.velocity_rad_s_per_count == 1e-6 and units.position_rad_per_count == 1e-5


def test_the_simulator_holds_exactly_the_sim_profile_s_tuning_objects():
    """The tuning objects live in sim.toml alone: the simulator's dictionary (its table and the
    committed EDS both copies) holds every one of them and no other 0x2100..0x21FF object, as
    REAL64 (the writer reads them back bit for bit), rw, an empty slot a pass-through."""
    from canopen import objectdictionary as odm

    from sim import EDS_PATH
    from sim.objects import build_object_dictionary

    p = load_profile("sim")
    tuning = {ref.key for ref in p.tuning_objects()}
    empty = {ref.key: slot.off[field] for slot in p.filters for field, ref in slot.objects.items()}
    assert len(tuning) == 32 and all(v == (1.0 if k[1] == 1 else 0.0) for k, v in empty.items())
    for od in (build_object_dictionary(), odm.import_od(str(EDS_PATH), 1), odm.import_od(str(p.eds), 1)):
        held = {(v.index, v.subindex): v for entry in od.values() if 0x2100 <= entry.index <= 0x21FF
                for v in (entry.values() if not isinstance(entry, odm.ODVariable) else [entry])
                if v.subindex != 0}
        assert set(held) == tuning
        assert {v.data_type for v in held.values()} == {odm.REAL64}
        assert {v.access_type for v in held.values()} == {"rw"}
        assert {k: float(held[k].default) for k in empty} == empty


# --- units ----------------------------------------------------------------------------------

@pytest.mark.parametrize(("code", "rad_s"), [
    (0x00B44700, 2 * math.pi / 60),  # rpm, the EPOS4/Nanotec default
    (0xFDB44700, 2 * math.pi / 60 / 1000),  # 0.001 rpm
    (0x00B40300, 2 * math.pi),  # rev/s
    (0x00100300, 1.0),  # rad/s
    (0xFA100300, 1e-6),  # urad/s
])
def test_velocity_si_unit(code, rad_s):
    assert velocity_si_unit_rad_s(code) == pytest.approx(rad_s, rel=1e-12)


def test_velocity_si_unit_unknown_is_refused():
    with pytest.raises(UsageError, match="0x00010300"):
        velocity_si_unit_rad_s(0x00010300)  # metre per second


def test_cycle_objects():
    sim, akd = load_profile("sim").cycle, load_profile("akd").cycle
    assert cycle_time_s(sim, {(0x1006, 0): 500}) == pytest.approx(5e-4)
    assert cycle_values(sim, 2e-3) == [(0x1006, 0, 2000)]
    assert cycle_time_s(akd, {(0x60C2, 1): 2, (0x60C2, 2): 0xFD}) == pytest.approx(2e-3)  # 2 x 10^-3
    assert cycle_time_s(akd, {(0x60C2, 1): 25, (0x60C2, 2): 0xFC}) == pytest.approx(2.5e-3)
    assert cycle_values(akd, 4e-3) == [(0x60C2, 1, 4), (0x60C2, 2, -3)]
    assert cycle_time_s(akd, {(0x60C2, 1): 4, (0x60C2, 2): -3}) == pytest.approx(4e-3)  # canopen: signed
    with pytest.raises(UsageError, match="0x60C2"):
        cycle_values(akd, 2.5e-4)  # not whole ms
    # cia402: 0x1006, or where the drive has none (EPOS4) the SYNC at the profile's fixed_us
    cia = load_profile("cia402").cycle
    assert cycle_time_s(cia, {(0x1006, 0): 2000}) == pytest.approx(2e-3)
    assert cycle_time_s(cia, {}) == pytest.approx(1e-3)
    epos4 = load_profile("epos4").cycle
    assert epos4.object is None and cycle_time_s(epos4, {}) == pytest.approx(1e-3)
    assert cycle_values(epos4, 1e-3) == []
    with pytest.raises(UsageError, match="no cycle object"):
        cycle_values(epos4, 2e-3)


def test_cia402_units_from_the_drive_and_overrides():
    p = load_profile("cia402")
    drive = {(0x6076, 0): 2500, (0x60A9, 0): 0x00B44700, (0x608F, 1): 4096, (0x608F, 2): 1}
    u = resolve_units(p, drive)
    assert u.torque_nm_per_count == pytest.approx(2.5e-3)  # 1 per mille of 2.5 Nm
    assert u.rated_torque_nm == pytest.approx(2.5)
    assert u.velocity_rad_s_per_count == pytest.approx(0.10471975511965977)
    assert u.position_rad_per_count == pytest.approx(2 * math.pi / 4096)
    assert u.command_torque_nm_per_count == u.torque_nm_per_count  # no fine torque object
    # 0x608F:02 = 4 motor revolutions for 65536 increments
    assert resolve_units(p, {**drive, (0x608F, 1): 65536, (0x608F, 2): 4}).position_rad_per_count == \
        pytest.approx(2 * math.pi / 16384)
    # a file's 0 (EPOS4, Elmo) is "the drive fills it in": the operator must give it
    with pytest.raises(UsageError, match="0x6076"):
        resolve_units(p, {**drive, (0x6076, 0): 0})
    with pytest.raises(UsageError, match="0x608F"):
        resolve_units(p, {(0x6076, 0): 2500})
    # the factor group: with a feed constant 0x6092, a position unit is one feed unit
    group = {**drive, (0x608F, 1): 4096, (0x6091, 1): 3, (0x6091, 2): 1, (0x6092, 1): 1000, (0x6092, 2): 1}
    assert resolve_units(p, group).position_rad_per_count == pytest.approx(2 * math.pi * 3 / 1000)
    assert resolve_units(p, {**group, (0x6092, 1): 4096, (0x6091, 1): 1}).position_rad_per_count == \
        pytest.approx(2 * math.pi / 4096)  # feed = increments per revolution: increments
    u = resolve_units(p, {(0x6076, 0): 0}, rated_torque_nm=10.0, increments_per_rev=1 << 16)
    assert u.torque_nm_per_count == pytest.approx(0.01)
    assert u.position_rad_per_count == pytest.approx(2 * math.pi / 65536)
    assert u.velocity_rad_s_per_count == pytest.approx(2 * math.pi / 60)  # no 0x60A9: rpm


def test_increments_per_second_velocity_and_rated_current_reference(tmp_path):
    copley = load_profile("copley")
    u = resolve_units(copley, {(0x6076, 0): 1000})
    assert u.velocity_rad_s_per_count == pytest.approx(2 * math.pi / 65536)  # increments_per_rev
    text = (PROFILE_DIR / "cia402.toml").read_text().replace(
        'reference = "rated_torque"\nrated_torque = "0x6076"', 'reference = "rated_current"\nrated_current = "0x203B:01"')
    p = load_profile(_write(tmp_path, text))
    u = resolve_units(p, {(0x203B, 1): 3000, (0x608F, 1): 2000}, torque_constant_nm_per_a=0.5)
    assert u.rated_torque_nm == pytest.approx(1.5)  # 3 A x 0.5 Nm/A
    assert u.torque_nm_per_count == pytest.approx(1.5e-3)
    with pytest.raises(UsageError, match="torque constant"):
        resolve_units(p, {(0x203B, 1): 3000, (0x608F, 1): 2000})


# --- gains ----------------------------------------------------------------------------------

def test_gain_conversions_by_hand():
    akd, copley = load_profile("akd").velocity_loop, load_profile("copley").velocity_loop
    kt = 2.0  # Nm/A
    assert kp_to_drive(akd.kp, 0.5, kt) == pytest.approx(0.25)  # A/(rad/s)
    assert integral_to_drive(akd.ki, 0.5, 0.02, kt, True) == pytest.approx(1 / (2 * math.pi * 0.02))
    assert kp_to_drive(copley.kp, 0.5, kt) == 2500  # 0.25 A/(rad/s) / 1e-4
    assert integral_to_drive(copley.ki, 0.5, 0.02, kt, True) == 1250  # 12.5 A/rad / 0.01
    assert integral_to_drive(copley.ki, 0.5, 0.0, kt, True) == 0  # Ti = 0: no integral action
    from commissioning.profiles import Gain
    nanotec_kp = Gain(ObjectRef(0x321B, 1), "mA/Hz")
    assert kp_to_drive(nanotec_kp, 0.5, kt) == pytest.approx(0.25 * 2 * math.pi * 1e3)
    assert integral_to_drive(Gain(ObjectRef(0x321B, 2), "us"), 0.5, 0.02, kt, False) == pytest.approx(2e4)
    with pytest.raises(UsageError, match="torque constant"):
        kp_to_drive(akd.kp, 0.5, None)


# --- filters, placement, round trip -----------------------------------------------------------

def _designs() -> list[Biquad]:
    """The filters the method designs: pole shifts, a notch, eqs. 6 and 9."""
    out = [pole_replacement_biquad(2 * math.pi * 95.0, 0.04, 1.2, TS),
           pole_replacement_biquad(2 * math.pi * 210.0, 0.02, 1.0, TS)]
    out += pair_biquads(Pair(2 * math.pi * 60.0, 2 * math.pi * 130.0, 0.2, 4.0, 26.0), TS)
    return out


def _units(profile):
    return resolve_units(profile, {(0x6076, 0): 10000}, increments_per_rev=65536,
                         torque_constant_nm_per_a=0.8)


@pytest.mark.parametrize("name", [n for n in shipped_profiles() if load_profile(n).has_tuning_objects])
@pytest.mark.parametrize("which", [(0,), (1, 0), (2, 3)])
def test_tuning_round_trip_design_objects_design(name, which):
    p = load_profile(name)
    designs = [_designs()[i] for i in which]
    units = _units(p)
    kp, ti = 0.4321, 0.0237
    plan = tuning_writes(p, kp, ti, designs, units, TS)
    values = plan.values()
    back = read_tuning(p, values, units, TS)
    quantum = 1e-3 if p.velocity_loop.kp.integer else 1e-12
    assert back.kp_nm_s_rad == pytest.approx(kp, rel=quantum)
    assert back.ti_s == pytest.approx(ti, rel=2 * quantum)
    n = len(p.slots("forward"))
    placed = designs[:n]
    assert [pl.filter for pl in plan.placement.placed] == placed
    assert len(plan.placement.not_placed) == max(len(designs) - n, 0)
    # what the drive runs: the designed discrete biquads, then pass-throughs
    expected = [(b.b0, b.b1, b.b2, b.a1, b.a2) for b in placed]
    expected += [(1.0, 0.0, 0.0, 0.0, 0.0)] * (n - len(placed))
    np.testing.assert_allclose(np.array(back.filters), np.array(expected), rtol=1e-9, atol=1e-12)


def test_frequency_q_slot_reproduces_the_designed_continuous_biquad():
    akd = load_profile("akd")
    for bq in _designs():
        placement = place_filters(akd.slots("forward")[:1], [bq], TS)
        (placed,) = placement.placed
        num, den = continuous_of(placed.slot, placed.values)
        np.testing.assert_allclose(num, np.array(bq.num_s) / bq.num_s[2], rtol=1e-12)
        np.testing.assert_allclose(den, np.array(bq.den_s) / bq.den_s[2], rtol=1e-12)
    # hand check: a notch at 100 Hz, zeros damped 0.05, poles 0.5 -> Qz = 10, Qp = 1
    w = 2 * math.pi * 100.0
    notch = Biquad("notch", w, (1.0, 0.1 * w, w * w), (1.0, 1.0 * w, w * w), 1, 0, 0, 0, 0)
    v = place_filters(akd.slots("forward"), [notch], TS).placed[0].values
    assert v == pytest.approx({"fz": 100.0, "qz": 10.0, "fp": 100.0, "qp": 1.0})


def test_writes_keep_every_intermediate_coefficient_filter_stable():
    """Coefficients go a1 = 0, a2, a1, b0, b1, b2 (the simulator refuses unstable filters)."""
    p = load_profile("sim")
    plan = tuning_writes(p, 0.5, 0.02, _designs()[:2], _units(p), TS)
    slot = p.slots("forward")[0]
    order = [(ref, v) for ref, v in plan.writes if ref.index == slot.objects["a1"].index]
    assert [ref.subindex for ref, _ in order] == [4, 5, 4, 1, 2, 3]
    assert order[0][1] == 0.0


def test_placement_says_what_it_could_not_place():
    akd, copley, cia = (load_profile(n) for n in ("akd", "copley", "cia402"))
    d = _designs()
    pl = place_filters(copley.slots("forward"), d[:2], TS)
    assert len(pl.placed) == 1 and "all 1 slots are taken" in pl.not_placed[0].reason
    pl = place_filters(cia.slots("forward"), d[:1], TS)
    assert pl.placed == () and "no filter slot" in pl.not_placed[0].reason
    # a filter whose static gain is not 1 does not fit an s-domain slot; it still fits a
    # coefficient slot
    w = 2 * math.pi * 100.0
    gain2 = Biquad("pole-shift", w, (2.0, 0.1 * w, 2 * w * w), (1.0, w, w * w), 1, 0, 0, 0, 0)
    pl = place_filters(akd.slots("forward"), [gain2], TS)
    assert "static gain is 2" in pl.not_placed[0].reason and "AR1" in pl.not_placed[0].reason
    # out of the slot's range (AR filters: 5..5000 Hz)
    low = pole_replacement_biquad(2 * math.pi * 2.0, 0.05, 1.0, TS)
    assert "outside" in place_filters(akd.slots("forward"), [low], TS).not_placed[0].reason
    # a low-pass-only slot (EPOS4-like) takes no notch
    from dataclasses import replace
    lp = replace(akd.slots("forward")[0], form="lowpass", objects={"f": ObjectRef(0x30A2, 5)},
                 off={"f": 1000.0}, order=1)
    pl = place_filters([lp], d[:1], TS)
    assert "low-pass only" in pl.not_placed[0].reason
    lowpass = Biquad("lowpass", 628.3, (0.0, 0.0, 1.0), (0.0, 1 / 628.3, 1.0), 1, 0, 0, 0, 0)
    assert place_filters([lp], [lowpass], TS).placed[0].values["f"] == pytest.approx(100.0, rel=1e-4)


def test_cia402_writes_nothing_and_says_so():
    p = load_profile("cia402")
    assert not p.has_tuning_objects and p.tuning_objects() == ()
    with pytest.raises(UsageError, match="no tuning objects.*nothing vendor-specific"):
        tuning_writes(p, 0.5, 0.02, [], _units(p), TS)


def test_the_readme_worked_example_is_a_valid_profile(tmp_path):
    readme = (Path(__file__).parents[1] / "README.md").read_text()
    block = readme.split("A worked example")[1].split("```toml\n")[1].split("```")[0]
    p = load_profile(_write(tmp_path, block))
    assert p.torque.max is None and p.velocity.scale_rad_s == pytest.approx(2 * math.pi / 600)
    units = resolve_units(p, {(0x6076, 0): 2000}, torque_constant_nm_per_a=0.5)
    assert units.position_rad_per_count == pytest.approx(2 * math.pi / 131072)
    plan = tuning_writes(p, 0.5, 0.02, _designs()[:1], units, TS)
    assert plan.values()[(0x2300, 1)] == pytest.approx(1000.0)  # 0.5 Nm/(rad/s) / 0.5 Nm/A, mA
    assert plan.values()[(0x2300, 2)] == pytest.approx(20.0)  # ms
    assert len(plan.placement.placed) == 1


def test_frequency_damping_slot_beckhoff_like_round_trip():
    """A slot set by frequency and damping (Beckhoff-like): d = 1/(2 Q), the drive's discrete
    filter is the designed one."""
    from dataclasses import replace

    from commissioning.profiles import realise, slot_values

    akd = load_profile("akd").slots("forward")[0]
    objs = {"fz": ObjectRef(0x3163, 1), "dz": ObjectRef(0x3163, 2), "fp": ObjectRef(0x3163, 3),
            "dp": ObjectRef(0x3163, 4)}
    slot = replace(akd, form="frequency_damping", objects=objs,
                   off={"fz": 1000.0, "dz": 0.7, "fp": 1000.0, "dp": 0.7})
    for bq in _designs():
        v = slot_values(slot, bq, TS)
        q = slot_values(akd, bq, TS)
        assert v["dz"] == pytest.approx(1 / (2 * q["qz"])) and v["dp"] == pytest.approx(1 / (2 * q["qp"]))
        np.testing.assert_allclose(realise(slot, v, TS), (bq.b0, bq.b1, bq.b2, bq.a1, bq.a2), rtol=1e-9, atol=1e-12)
    assert realise(slot, slot.off, TS) == (1.0, 0.0, 0.0, 0.0, 0.0)  # the empty slot

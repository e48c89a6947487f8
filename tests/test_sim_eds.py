"""The simulator presents vendor EDS/DCF files and vendor-modelled profiles, checked with
canopen's own master (a RemoteNode on a separate bus of the same virtual channel).

The files in tests/data/eds are the vendors' (tests/data/eds/SOURCE.md)."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import can
import canopen
import numpy as np
import pytest
from canopen.objectdictionary import ODVariable, export_od
from canopen.sdo import SdoAbortedError

from commissioning.method.resonance import pole_replacement_biquad
from commissioning.profiles import load_profile, resolve_units, tuning_writes
from sim import SimulatedDrive, load_plant
from sim.loop import BiquadFilter, VelocityLoop
from sim.physics import PlantSimulator
from tests.support.cli import one_line_error

EDS_DIR = Path(__file__).parent / "data" / "eds"
EPOS4 = EDS_DIR / "maxon_EPOS4_0110h_6551h.eds"
ELMO = EDS_DIR / "Elmo_Gold.dcf"
SCHUNK = EDS_DIR / "Schunk.eds"
ZEROERR = EDS_DIR / "ZeroErr_eDriver_V1.5.eds"
RPM = 2 * math.pi / 60
SDO_TIMEOUT_S = 2.0
_channels = itertools.count()


@pytest.fixture
def channel(request):
    return f"sim-eds-{request.node.name}-{next(_channels)}"


class Master:
    """canopen's master on its own bus: a RemoteNode built from ``eds``, SYNC, NMT."""

    def __init__(self, channel: str, eds: Path, node_id: int):
        self.network = canopen.Network(can.Bus(interface="virtual", channel=channel))
        self.network.NOTIFIER_CYCLE = 0.05
        self.network.connect()
        self.node = canopen.RemoteNode(node_id, str(eds))
        self.node.sdo.RESPONSE_TIMEOUT = SDO_TIMEOUT_S
        self.network.add_node(self.node)

    def _var(self, index: int, sub: int):
        if isinstance(self.node.object_dictionary[index], ODVariable):
            return self.node.sdo[index]
        return self.node.sdo[index][sub]

    def write(self, index: int, sub: int, value) -> None:
        self._var(index, sub).raw = value

    def read(self, index: int, sub: int = 0):
        return self._var(index, sub).raw

    def close(self) -> None:
        self.network.disconnect()


def _drive(channel, eds, profile, node_id=2, **kwargs):
    return SimulatedDrive(load_plant("rigid"), channel, interface="virtual", node_id=node_id,
                          seed=3, eds=eds, profile=profile, sync_watchdog_s=None, **kwargs)


def _enable_cst(m: Master, permille: int) -> None:
    m.write(0x6060, 0, 10)
    for cw in (0x06, 0x07, 0x0F):
        m.write(0x6040, 0, cw)
    m.write(0x6071, 0, permille)


def test_epos4_objects_in_its_units_and_its_default_pdos(channel):
    with _drive(channel, EPOS4, "cia402") as drive:
        m = Master(channel, EPOS4, 2)
        try:
            assert m.read(0x6076) == 10_000  # 0 in the file: the drive fills in its default, mNm
            assert m.read(0x60A9) == 0x00B44700  # rpm
            assert m.read(0x1017) == 0  # the file's heartbeat: off
            assert drive.rated_torque_nm == pytest.approx(10.0)
            assert drive.sample_time_s == pytest.approx(1e-3)  # no 0x1006: follows the SYNC
            m.node.tpdo.read()
            t1 = m.node.tpdo[1]
            assert t1.enabled and t1.trans_type == 255 and [v.index for v in t1.map] == [0x6041]
            assert not any(m.node.tpdo[n].enabled for n in (2, 3, 4))  # COB-ID bit 31 in the file
            with pytest.raises(SdoAbortedError) as err:
                m.write(0x6060, 0, 9)  # 0x6502 = 0x225: no cyclic synchronous velocity
            assert err.value.code == 0x06090030
            m.write(0x6060, 0, 10)
        finally:
            m.close()


def test_epos4_remapped_by_sdo_sends_on_every_sync_in_rpm_and_increments(channel):
    with _drive(channel, EPOS4, "cia402", increments_per_rev=1 << 16):
        m = Master(channel, EPOS4, 2)
        try:
            m.node.tpdo.read()
            t = m.node.tpdo[1]
            t.clear()
            for index in (0x606C, 0x6064):
                t.add_variable(index)
            t.trans_type = 1
            t.enabled = True
            m.node.tpdo.save()  # canopen's own CiA 301 sequence: bit 31, count 0, entries, count
            assert m.read(0x1A00, 0) == 2 and m.read(0x1800, 2) == 1
            assert m.read(0x1800, 1) & 0x7FF == 0x182 and not m.read(0x1800, 1) & (1 << 31)
            m.node.nmt.state = "OPERATIONAL"
            _enable_cst(m, 300)  # 30 % of 10 Nm
            frames = []
            for _ in range(60):
                m.network.sync.transmit()
                t.wait_for_reception(SDO_TIMEOUT_S)
                frames.append((t.map[0].raw, t.map[1].raw))
            rpm = np.array([f[0] for f in frames], float)
            inc = np.array([f[1] for f in frames], float)
            # the speed from the position, rev/min, against 0x606C in rpm (the coarse unit)
            from_position = np.diff(inc) / 65536 / 1e-3 * 60
            assert rpm[-1] > 50  # the axis accelerates under 3 Nm
            np.testing.assert_allclose(rpm[1:][-20:], from_position[-20:], atol=2.0)
        finally:
            m.close()


def test_remapping_out_of_order_is_refused_per_cia_301(channel):
    with _drive(channel, EPOS4, "cia402"):
        m = Master(channel, EPOS4, 2)
        try:
            def code(index, sub, value):
                with pytest.raises(SdoAbortedError) as err:
                    m.write(index, sub, value)
                return err.value.code

            assert code(0x1A00, 1, 0x606C0020) == 0x08000022  # the PDO is valid (bit 31 clear)
            assert code(0x1800, 1, 0x190) == 0x06090030  # a valid PDO's COB-ID changes via bit 31
            m.write(0x1800, 1, 0x80000182)
            assert code(0x1A00, 1, 0x606C0020) == 0x08000022  # count is 1: write 0 first
            m.write(0x1A00, 0, 0)
            assert code(0x1A00, 1, 0x60760020) == 0x06040041  # 0x6076 is not mappable
            assert code(0x1A00, 1, 0x606C0010) == 0x06040041  # wrong length
            for sub, entry in enumerate((0x606C0020, 0x60640020, 0x60410010), start=1):
                m.write(0x1A00, sub, entry)
            assert code(0x1A00, 0, 3) == 0x06040042  # 80 bits > 64
            m.write(0x1A00, 0, 2)
            assert code(0x1800, 2, 245) == 0x06090030  # reserved transmission type
            m.write(0x1800, 1, 0x182)
        finally:
            m.close()


def test_a_remapped_pdo_is_stored_by_save_and_forgotten_by_reset_communication(channel):
    with _drive(channel, EPOS4, "epos4"):
        m = Master(channel, EPOS4, 2)
        try:
            def remap(entry):
                m.write(0x1800, 1, 0x80000182)
                m.write(0x1A00, 0, 0)
                m.write(0x1A00, 1, entry)
                m.write(0x1A00, 0, 1)
                m.write(0x1800, 1, 0x182)

            def reset(command):
                m.node.nmt.send_command(command)
                m.node.nmt.wait_for_bootup(SDO_TIMEOUT_S)

            remap(0x606C0020)
            reset(0x82)  # reset communication: the mapping back to its power-on value
            assert m.read(0x1A00, 1) == 0x60410010
            remap(0x606C0020)
            m.write(0x1010, 1, 0x65766173)  # "save"
            reset(0x81)  # reset node: the stored mapping
            assert m.read(0x1A00, 1) == 0x606C0020 and m.read(0x1800, 1) & 0x7FF == 0x182
            m.write(0x1011, 1, 0x64616F6C)  # "load": the file's defaults at the next reset
            reset(0x81)
            assert m.read(0x1A00, 1) == 0x60410010
        finally:
            m.close()


def test_elmo_dcf_takes_its_configured_values(channel):
    with _drive(channel, ELMO, "elmo", node_id=3) as drive:
        m = Master(channel, ELMO, 3)
        bus = can.Bus(interface="virtual", channel=channel)
        try:
            assert m.read(0x6072) == 50_000  # the DCF's (implausible) 50x rated torque
            assert m.read(0x6080) == 0xFFFFFFFF
            assert m.read(0x608F, 1) == 1 << 16  # 1/1 in the file: no encoder, the default
            assert m.read(0x1400, 2) == 1 and m.read(0x1600, 0) == 2  # ParameterValue, not default
            assert drive.sample_time_s == pytest.approx(1e-3)  # 0x1006 = 0: the default cycle
            # no 0x6502 value in the file: the drive names the modes it runs (bit 8 CSV, bit 9 CST)
            assert m.read(0x6502) == (1 << 8) | (1 << 9)
            m.node.nmt.state = "OPERATIONAL"
            while bus.recv(0.05) is not None:
                pass
            m.network.sync.transmit()
            seen = set()
            while (msg := bus.recv(0.5)) is not None:
                seen.add(msg.arbitration_id)
            assert {0x183, 0x383} <= seen  # TPDO1 and TPDO3: transmission type 1 in the DCF
            assert 0x283 not in seen  # TPDO2: no mapped object in the DCF, the mapping is disabled
        finally:
            bus.shutdown()
            m.close()


def test_without_a_profile_the_file_s_identity_chooses_it(channel):
    """As the tool does (find_profile on 0x1018): EPOS4 -> epos4, Elmo -> elmo, else cia402."""
    for eds, name in ((EPOS4, "epos4"), (ELMO, "elmo")):
        with _drive(channel, eds, None) as drive:
            assert drive.profile.name == name


def test_a_drive_without_target_torque_is_refused(channel):
    with pytest.raises(ValueError, match="0x6071"):
        _drive(channel, SCHUNK, "cia402")


@pytest.mark.parametrize("args", [
    ["--eds", str(SCHUNK), "--profile", "cia402"],  # no target torque
    ["--profile", "nosuch"],
    ["--eds", "/nonexistent.eds"],
    ["--rated-torque", "-1"],
])
def test_sim_drive_cli_refuses_what_it_cannot_present(args, tmp_path):
    from click.testing import CliRunner

    from sim.cli import cli

    result = CliRunner().invoke(cli, ["--interface", "virtual", "--channel", str(tmp_path), *args])
    one_line_error(result, 2, prefix="sim-drive: ", alone=True)


# --- the tuning objects of the vendor-modelled profiles --------------------------------------------

TS = 1e-3


def _designed():
    return [pole_replacement_biquad(2 * math.pi * 40.0, 0.05, 1.2, TS),
            pole_replacement_biquad(2 * math.pi * 120.0, 0.03, 1.0, TS)]


def _step(loop: VelocityLoop, plant, n=400, step_rad_s=10.0):
    sim = PlantSimulator(plant, TS, seed=5)
    w = 0.0
    out = np.empty(n)
    for k in range(n):
        tau, _ = loop.step(step_rad_s, w, 10.0)
        w = sim.step(tau).velocity_rad_s
        out[k] = w
    return out


@pytest.mark.parametrize(("profile", "eds"), [("akd", None), ("copley", None), ("epos4", EPOS4)])
def test_written_tuning_objects_read_back_in_drive_units_and_run_the_designed_loop(channel, tmp_path, profile, eds):
    p = load_profile(profile)
    plant = load_plant("elastic")
    with _drive(channel, eds, profile, sample_time_s=TS) as drive:
        # the master's dictionary: the file, or the one the drive presents
        if eds is None:
            eds = tmp_path / f"{profile}.eds"
            export_od(drive.od, str(eds))
        units = resolve_units(p, {(0x6076, 0): 10_000}, increments_per_rev=1 << 16,
                              torque_constant_nm_per_a=1.0)  # the drive's default Kt
        kp, ti = 0.35, 0.03
        plan = tuning_writes(p, kp, ti, _designed(), units, TS)
        writer, reader = Master(channel, eds, 2), None
        try:
            for ref, value in plan.writes:
                writer.write(ref.index, ref.subindex, value)
            reader = Master(channel, eds, 2)  # a second, separate master reads them back
            for key, value in plan.values().items():
                assert reader.read(*key) == pytest.approx(value, rel=1e-6, abs=1e-6)
        finally:
            writer.close()
            if reader is not None:
                reader.close()
        # the loop the drive runs from those objects, against the designed one
        placed = _designed()[:len(p.slots("forward"))]
        assert [pl.filter for pl in plan.placement.placed] == placed
        assert len(plan.placement.not_placed) == 2 - len(placed)  # and says why
        designed = VelocityLoop(kp=kp, ti=ti, sample_time_s=TS,
                                biquads=[BiquadFilter(b.b0, b.b1, b.b2, b.a1, b.a2) for b in placed])
        ran = VelocityLoop(kp=drive.loop.kp, ti=drive.loop.ti, sample_time_s=TS,
                           biquads=[BiquadFilter(*bq.coefficients) for bq in drive.loop.biquads])
        assert len(ran.biquads) == len(designed.biquads)
        a, b = _step(designed, plant), _step(ran, plant)
        assert np.max(np.abs(a - b)) <= 0.02 * 10.0  # within 2 % of the step, all along


def test_values_the_file_leaves_without_a_value_take_the_documented_defaults(channel):
    """The ZeroErr EDS gives 0x6076 and 0x6080 no value: the drive fills them as a real one does
    from its motor data (10 Nm, 3000 rpm); a 0x6080 of 0 written later trips at any speed."""
    with _drive(channel, ZEROERR, "cia402"):
        m = Master(channel, ZEROERR, 2)
        try:
            assert m.read(0x6076) == 10_000  # mNm
            assert m.read(0x6080) == 3000  # rpm
            assert m.read(0x6502) == 909  # the file's: bits 7, 8, 9 (CSP, CSV, CST) and pp, pv, tq
        finally:
            m.close()


"""PDO set-up by SDO (CiA 301), verified by reading back, and the drive's own mapping restored.

For each PDO the tool maps (:class:`~.pdo.FrameCodec`), of OUR node only, the procedure of
CiA 301 7.5.2.35/36:

1. COB-ID (0x1400/0x1800 + n - 1, sub 1) with bit 31 set: the PDO is not valid;
2. the number of mapped objects (0x1600/0x1A00 + n - 1, sub 0) = 0;
3. the mapping entries (sub 1..), index << 16 | sub-index << 8 | bits;
4. the number of mapped objects;
5. transmission type (sub 2) = 1 (synchronous, every SYNC);
6. the COB-ID of our node with bit 31 clear;

then every value read back and compared. What the drive had before is read first and written
back the same way by :meth:`PdoSetup.restore` (or stored, when the operator asks, with
:meth:`PdoSetup.store`). The TPDOs 1..4 of our node that the tool does not map are made not
valid for the session (a drive's event-driven defaults would otherwise fill the bus), and
restored too. Other nodes' PDOs are never touched.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from canopen.sdo.exceptions import SdoAbortedError

from ..errors import CommissioningError, ParameterWriteError, UsageError
from .pdo import RPDO_COB_BASE, TPDO_COB_BASE, FrameCodec, ProcessData
from .sdo import SdoAccess, abort_text, od_name

logger = logging.getLogger(__name__)

COB_ID_NOT_VALID = 0x80000000
#: Transmission type the tool maps: synchronous, every SYNC.
TRANSMISSION_SYNC = 1


def comm_index(kind: str, number: int) -> int:
    return (0x1400 if kind == "RPDO" else 0x1800) + number - 1


def map_index(kind: str, number: int) -> int:
    return (0x1600 if kind == "RPDO" else 0x1A00) + number - 1


@dataclass(frozen=True)
class PdoConfig:
    """One PDO's configuration as the drive holds it."""

    kind: str
    number: int
    cob_id: int
    transmission_type: int | None
    entries: tuple[int, ...]  # mapping values; () when the mapping could not be read

    @property
    def name(self) -> str:
        return f"{self.kind}{self.number}"


class PdoSetup:
    """Maps the profile's PDOs into our node and puts the drive's own back (module docstring)."""

    def __init__(self, sdo: SdoAccess, pd: ProcessData):
        self.sdo = sdo
        self.pd = pd
        self.saved: list[PdoConfig] = []  # what the drive had, for restore()

    # ------------------------------------------------------------------ read
    def read(self, kind: str, number: int) -> PdoConfig:
        """The drive's configuration of one PDO (by SDO)."""
        ci, mi = comm_index(kind, number), map_index(kind, number)
        cob = int(self.sdo.read(ci, 1))
        ttype = self.sdo.read_optional(ci, 2)
        count = int(self.sdo.read(mi, 0))
        entries = tuple(int(self.sdo.read(mi, sub)) for sub in range(1, count + 1))
        return PdoConfig(kind, number, cob, None if ttype is None else int(ttype), entries)

    def _exists(self, kind: str, number: int) -> bool:
        return self.sdo.has(comm_index(kind, number), 1) and self.sdo.has(map_index(kind, number), 0)

    # ------------------------------------------------------------------ set up
    def apply(self) -> None:
        """Save the drive's configuration, map ours, read it back.

        Raises
        ------
        ParameterWriteError
            The drive refused a step or read back another value; what was already changed is
            restored first (and the message says whether that worked).
        UsageError
            The object dictionary has no such PDO.
        """
        wanted = {(c.kind, c.number): c for c in self.pd.rpdos + self.pd.tpdos}
        extra = [("TPDO", n) for n in range(1, len(TPDO_COB_BASE) + 1)
                 if ("TPDO", n) not in wanted and self._exists("TPDO", n)]
        for kind, number in wanted:
            if not self._exists(kind, number):
                raise UsageError(f"the object dictionary has no {kind}{number} "
                                 f"(0x{comm_index(kind, number):04X}/0x{map_index(kind, number):04X})")
        try:
            for kind, number in list(wanted) + extra:
                self.saved.append(self.read(kind, number))
            for key, codec in wanted.items():
                self._write(PdoConfig(codec.kind, codec.number, codec.cob_id, TRANSMISSION_SYNC,
                                      tuple(e.mapping_value for e in codec.entries)))
            for kind, number in extra:
                old = next(c for c in self.saved if (c.kind, c.number) == (kind, number))
                if not old.cob_id & COB_ID_NOT_VALID:
                    self._write_cob_id(kind, number, old.cob_id | COB_ID_NOT_VALID)
        except (CommissioningError, SdoAbortedError) as e:
            what = self._restore_quietly()
            if isinstance(e, SdoAbortedError):
                raise ParameterWriteError(f"PDO set-up refused by the drive: SDO abort 0x{e.code:08X} "
                                          f"({abort_text(e)}); {what}", abort_code=e.code) from e
            raise ParameterWriteError(f"PDO set-up failed: {e}; {what}") from e

    def _write_cob_id(self, kind: str, number: int, value: int) -> None:
        ci = comm_index(kind, number)
        self.sdo.write(ci, 1, value)
        self._check(ci, 1, value)

    def _check(self, index: int, sub: int, value: int) -> None:
        got = int(self.sdo.read(index, sub))
        if got != value:
            raise ParameterWriteError(f"read-back of {od_name(index, sub)} gives 0x{got:X}, written 0x{value:X}")

    def _write(self, cfg: PdoConfig) -> None:
        """The CiA 301 procedure for one PDO, each value read back."""
        ci, mi = comm_index(cfg.kind, cfg.number), map_index(cfg.kind, cfg.number)
        w = self.sdo.write
        w(ci, 1, cfg.cob_id | COB_ID_NOT_VALID)
        w(mi, 0, 0)
        for sub, value in enumerate(cfg.entries, start=1):
            w(mi, sub, value)
        w(mi, 0, len(cfg.entries))
        if cfg.transmission_type is not None:
            w(ci, 2, cfg.transmission_type)
        w(ci, 1, cfg.cob_id)
        self._check(ci, 1, cfg.cob_id)
        if cfg.transmission_type is not None:
            self._check(ci, 2, cfg.transmission_type)
        self._check(mi, 0, len(cfg.entries))
        for sub, value in enumerate(cfg.entries, start=1):
            self._check(mi, sub, value)

    # ------------------------------------------------------------------ restore, store
    def restore(self) -> None:
        """Write the drive's own configuration back (each read back); safe twice.

        Raises
        ------
        ParameterWriteError
            A PDO could not be written back (the message names it).
        """
        saved, self.saved = self.saved, []
        failed = []
        for cfg in reversed(saved):
            try:
                self._write(cfg)
            except (CommissioningError, SdoAbortedError) as e:
                failed.append(f"{cfg.name}: {e}")
        if failed:
            raise ParameterWriteError("writing back the drive's own PDO mapping failed: " + "; ".join(failed))

    def _restore_quietly(self) -> str:
        try:
            self.restore()
        except ParameterWriteError as e:
            return str(e)
        return "the drive's own PDO mapping was written back"

    def store(self, store_object=None, signature: str = "save") -> None:
        """Keep the tool's mapping: store the communication parameters (0x1010:02, else
        ``store_object``, the profile's store command) and forget the saved configuration."""
        index, sub = (0x1010, 2) if self.sdo.has(0x1010, 2) else (
            (store_object.index, store_object.subindex) if store_object is not None else (0x1010, 1))
        try:
            self.sdo.download(index, sub, signature.encode("ascii"))
        except SdoAbortedError as e:
            raise ParameterWriteError(f"storing the PDO mapping ({od_name(index, sub)} '{signature}') refused: "
                                      f"SDO abort 0x{e.code:08X} ({abort_text(e)})", abort_code=e.code) from e
        self.saved = []


def mapping_of(codec: FrameCodec) -> tuple[int, ...]:
    """The mapping values of a compiled frame (for tests and messages)."""
    return tuple(e.mapping_value for e in codec.entries)


__all__ = ["COB_ID_NOT_VALID", "RPDO_COB_BASE", "TPDO_COB_BASE", "PdoConfig", "PdoSetup", "comm_index",
           "map_index", "mapping_of"]

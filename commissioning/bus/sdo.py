"""SDO access to one node: canopen's SDO client behind a lock, with retries and error mapping.

Every SDO transfer of the session goes through :class:`SdoAccess`: transfers are serialised by
one re-entrant lock (the cyclic thread's safe stop and a caller's read must not interleave on
the one SDO channel), an answer that belongs to another master's transfer is asked again
(:func:`retry_unexpected`), and canopen's and python-can's exceptions become the tool's
(:mod:`commissioning.errors`). An SDO abort (``SdoAbortedError``) is the drive's answer and
passes through: the caller knows what a refusal means for its object.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Iterator
from pathlib import Path

import can
from canopen.objectdictionary import ObjectDictionaryError, ODVariable, datatypes
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from ..errors import BusError, CommunicationTimeoutError, DriveFaultError, UsageError

logger = logging.getLogger(__name__)

#: How often an SDO transfer is repeated after an answer that belongs to another transfer.
SDO_UNEXPECTED_RETRIES = 2
#: How canopen words an answer that belongs to another master's transfer.
_OTHER_MASTER = ("Unexpected response", "Node returned a value for")


def retry_unexpected(transfer):
    """Run an SDO transfer; repeat it when canopen saw an answer to someone else's request.

    Another master on the default SDO channel (a second tool, a test's checking client) makes
    its answers arrive in our queue too; canopen then raises "Unexpected response" (and sends
    an abort), or "Node returned a value for <another object>". The transfers the session makes
    are idempotent, so asking again is correct.
    Timeouts are not repeated: the SDO timeout bounds them.
    """
    for attempt in range(SDO_UNEXPECTED_RETRIES + 1):
        try:
            return transfer()
        except SdoCommunicationError as e:
            if not str(e).startswith(_OTHER_MASTER) or attempt == SDO_UNEXPECTED_RETRIES:
                raise
            logger.info("SDO: %s; asking again", e)


#: CiA 301 data type code -> its name (canopen's constants), for messages.
_TYPE_NAMES = {v: k for k, v in vars(datatypes).items() if k.isupper() and isinstance(v, int)}


class SdoSizeMismatchError(DriveFaultError):
    """The drive answered an SDO upload in another size than its object dictionary's data type
    (the EDS does not describe this drive, or this firmware): a drive fault, exit 6."""


def od_name(index: int, subindex: int | None) -> str:
    """``0x6072`` or ``0x1010:1``."""
    return f"0x{index:04X}" if subindex is None else f"0x{index:04X}:{subindex}"


def abort_text(e: SdoAbortedError) -> str:
    """canopen's text of an abort code, without the code."""
    text = str(e)
    return text.split(": ", 1)[1] if ": " in text else text


class SdoAccess:
    """The SDO client of one ``canopen.RemoteNode``, serialised and with the tool's errors.

    Parameters
    ----------
    node : canopen.RemoteNode
        The drive's node (its object dictionary decodes :meth:`read` / encodes :meth:`write`).
    timeout_s : float
        SDO response timeout, s.
    od_source : path-like or str
        Where the object dictionary came from, for messages.
    """

    def __init__(self, node, timeout_s: float, od_source):
        self.node = node
        self.node_id = node.id
        self.timeout_s = float(timeout_s)
        self.od_source = Path(od_source) if not isinstance(od_source, str) else od_source
        self.lock = threading.RLock()
        node.sdo.RESPONSE_TIMEOUT = self.timeout_s

    @contextlib.contextmanager
    def patient(self, timeout_s: float) -> Iterator[None]:
        """Within the block (holding the lock) the SDO timeout is at least ``timeout_s``."""
        with self.lock:
            self.node.sdo.RESPONSE_TIMEOUT = max(self.timeout_s, timeout_s)
            try:
                yield
            finally:
                self.node.sdo.RESPONSE_TIMEOUT = self.timeout_s

    def _run(self, transfer, index: int, subindex: int | None, writing: bool):
        verb = "writing" if writing else "reading"
        with self.lock:
            try:
                return retry_unexpected(transfer)
            except SdoCommunicationError as e:
                raise CommunicationTimeoutError(
                    f"no SDO answer from node {self.node_id} {verb} {od_name(index, subindex)}: {e}") from e
            except can.CanError as e:
                raise BusError(f"CAN bus failed during an SDO {'write' if writing else 'read'}: {e}") from e

    def _var(self, index: int, subindex: int | None):
        try:
            return self.node.sdo[index] if subindex is None else self.node.sdo[index][subindex]
        except KeyError as e:
            raise UsageError(f"{od_name(index, subindex)} is not in the object dictionary {self.od_source}") from e

    def has(self, index: int, subindex: int | None = None) -> bool:
        """Whether the object dictionary (EDS) has the object."""
        od = self.node.object_dictionary
        if index not in od:
            return False
        return subindex is None or subindex in od[index]

    def read(self, index: int, subindex: int | None = None):
        """Read an object by SDO, decoded with the object dictionary's data type.

        Raises :class:`SdoSizeMismatchError` (one line: the object, the bytes the drive sent,
        the type the dictionary says) where the answer is shorter than that type (canopen
        truncates a longer one, as drives that answer in 32 bits do)."""
        var = self._var(index, subindex)
        data = self._run(lambda: var.data, index, subindex, writing=False)
        try:
            return var.od.decode_raw(data)
        except ObjectDictionaryError:
            od = var.od
            kind = _TYPE_NAMES.get(od.data_type, f"data type 0x{od.data_type:04X}")
            raise SdoSizeMismatchError(
                f"node {self.node_id} answered {od_name(index, subindex)} ({od.name}) with {len(data)} "
                f"byte{'s' if len(data) != 1 else ''}, but the object dictionary {self.od_source} says "
                f"{kind} ({len(od) // 8} bytes): that EDS does not describe this drive") from None

    def write(self, index: int, subindex: int | None, value) -> None:
        """Write an object by SDO, encoded with the object dictionary's data type."""
        var = self._var(index, subindex)
        self._run(lambda: setattr(var, "raw", value), index, subindex, writing=True)

    def download(self, index: int, subindex: int, data: bytes) -> None:
        """Write raw bytes (no object dictionary needed)."""
        self._run(lambda: self.node.sdo.download(index, subindex, data), index, subindex, writing=True)

    def upload(self, index: int, subindex: int) -> bytes:
        """Read raw bytes (no object dictionary needed)."""
        return self._run(lambda: self.node.sdo.upload(index, subindex), index, subindex, writing=False)

    def _address(self, ref) -> tuple[int, int | None] | None:
        """(index, sub-index or None for a plain variable) of an ObjectRef in the dictionary."""
        od = self.node.object_dictionary
        if ref.index not in od:
            return None
        obj = od[ref.index]
        if isinstance(obj, ODVariable):
            return (ref.index, None) if ref.subindex == 0 else None
        return (ref.index, ref.subindex) if ref.subindex in obj else None

    def read_ref(self, ref, default=None, required: bool = False):
        """Read a profile's object (:class:`~commissioning.profiles.ObjectRef`, a variable or a
        sub-index); ``default`` when the dictionary lacks it or the drive refuses it, unless
        ``required`` (then UsageError / the SDO abort)."""
        address = self._address(ref)
        if address is None:
            if required:
                raise UsageError(f"{ref} is not in the object dictionary {self.od_source}")
            return default
        if required:
            return self.read(*address)
        return self.read_optional(*address, default=default)

    def write_ref(self, ref, value) -> None:
        """Write a profile's object (UsageError when the dictionary lacks it)."""
        address = self._address(ref)
        if address is None:
            raise UsageError(f"{ref} is not in the object dictionary {self.od_source}")
        self.write(*address, value)

    def variable(self, ref) -> ODVariable:
        """The object dictionary's entry of a profile's object (its data type encodes and
        decodes); UsageError when the dictionary lacks it."""
        address = self._address(ref)
        if address is None:
            raise UsageError(f"{ref} is not in the object dictionary {self.od_source}")
        return self._var(*address).od

    def has_ref(self, ref) -> bool:
        return self._address(ref) is not None

    def read_optional(self, index: int, subindex: int | None = None, default=None):
        """:meth:`read`, or ``default`` when the drive refuses or the dictionary lacks the object."""
        try:
            return self.read(index, subindex)
        except (SdoAbortedError, UsageError) as e:
            logger.info("%s not readable: %s", od_name(index, subindex), e)
            return default

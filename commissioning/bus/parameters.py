"""The drive's parameters: every readable object of its dictionary by SDO, and a DCF of them."""

from __future__ import annotations

import logging

import canopen
from canopen.sdo.exceptions import SdoAbortedError

from ..errors import UsageError
from .sdo import SdoAccess, SdoSizeMismatchError, od_name

logger = logging.getLogger(__name__)


def read_parameters(sdo: SdoAccess) -> list[dict]:
    """Every readable object of the node's object dictionary read from the drive by SDO.

    Returns
    -------
    list of dict
        ``index``, ``subindex``, ``name`` (EDS), ``value`` (decoded with the EDS type), in
        object-dictionary order; objects the drive refuses are left out.
    """
    rows = []
    for var in od_variables(sdo.node.object_dictionary):
        if not var.readable or var.data_type == canopen.objectdictionary.DOMAIN:
            continue
        try:
            value = sdo.read(var.index, var.subindex if _is_sub(var) else None)
        except SdoAbortedError as e:
            logger.debug("%s not readable: %s", od_name(var.index, var.subindex), e)
            continue
        except SdoSizeMismatchError as e:  # one odd object is no reason to lose the export
            logger.warning("%s left out of the parameters: %s", od_name(var.index, var.subindex), e)
            continue
        rows.append({"index": var.index, "subindex": var.subindex, "name": _full_name(var), "value": value})
    return rows


def export_dcf(sdo: SdoAccess, eds_path, node_id: int, path) -> list[dict]:
    """The drive's current parameters read by SDO, written as a DCF with canopen's export_od.

    Returns the parameters read (:func:`read_parameters`), for a plain list next to the DCF.
    """
    from canopen.objectdictionary import export_od, import_od

    rows = read_parameters(sdo)
    od = import_od(str(eds_path), node_id)
    for row in rows:
        obj = od[row["index"]]
        var = obj if isinstance(obj, canopen.objectdictionary.ODVariable) else obj[row["subindex"]]
        var.value = row["value"]
        var.value_raw = None  # canopen formats the value by its data type
    try:
        export_od(od, str(path), doc_type="dcf")
    except OSError as e:
        raise UsageError(f"cannot write the DCF {path}: {e}") from e
    return rows


def od_variables(od):
    """Every variable of an object dictionary (sub-indices of records and arrays included)."""
    for obj in od.values():
        if isinstance(obj, canopen.objectdictionary.ODVariable):
            yield obj
        else:
            yield from obj.values()


def _is_sub(var) -> bool:
    return var.parent is not None and not isinstance(var.parent, canopen.objectdictionary.ObjectDictionary)


def _full_name(var) -> str:
    if _is_sub(var):
        return f"{var.parent.name}.{var.name}"
    return var.name

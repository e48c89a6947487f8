"""Both sides of the drive contract against its text (docs/drive-interface.md).

The master (commissioning) and the device (sim) each hold what they must know of the contract;
neither imports the other. Where both state one fact, it is checked here against the document.
"""

from __future__ import annotations

import re
from pathlib import Path

import canopen

from commissioning.bus import watch
from sim import drive

DOC = Path(__file__).resolve().parents[1] / "docs" / "drive-interface.md"


def _trip_table() -> dict[int, tuple[str, int]]:
    """byte 3 -> (trip name, EMCY code) from the document's "Drive-side limits" table."""
    text = DOC.read_text()
    section = text[text.index("## Drive-side limits"):]
    rows = {}
    for line in section.splitlines()[1:]:
        if line.startswith("## "):
            break
        cells = [c.strip() for c in line.replace("\\|", "").strip().strip("|").split("|")]
        if len(cells) == 4 and re.fullmatch(r"0x[0-9A-Fa-f]{4}", cells[2]) and cells[3].isdigit():
            rows[int(cells[3])] = (cells[0], int(cells[2], 16))
    return rows


def test_the_document_lists_three_trips():
    assert sorted(_trip_table()) == [1, 2, 3]


def test_the_session_names_every_trip_byte_of_the_document():
    table = _trip_table()
    assert sorted(watch.EMCY_LIMIT_TRIPS) == sorted(table)
    for byte, (name, _code) in table.items():
        # the table's first column starts with the session's name (it adds the sim's parameter)
        assert name.lower().startswith(watch.EMCY_LIMIT_TRIPS[byte].lower()), (byte, name)


def test_the_simulator_sends_the_documents_codes_and_bytes():
    table = _trip_table()
    sent = {drive.TRIP_OVER_SPEED: drive.EMCY_OVER_SPEED,
            drive.TRIP_POSITION_LIMIT: drive.EMCY_POSITION_LIMIT,
            drive.TRIP_SYNC_WATCHDOG: drive.EMCY_SYNC_WATCHDOG}
    assert sent == {byte: code for byte, (_name, code) in table.items()}


def test_each_trip_emcy_is_described_with_its_name():
    for byte, (_name, code) in _trip_table().items():
        entry = canopen.emcy.EmcyError(code, 0x01, bytes([byte, 0, 0, 0, 0]), 0.0)
        text = watch.describe_emcy(entry)
        assert text.startswith(f"EMCY 0x{code:04X}")
        assert text.endswith(f", {watch.EMCY_LIMIT_TRIPS[byte]} trip"), text

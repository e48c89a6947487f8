"""Read objects of a drive by SDO through a given EDS, as a third process, and print them as JSON.

    python tests/vcan/read_objects.py --channel vcan0 --node-id 1 --eds drive.eds 0x3548 0x1A00:1

Prints ``{"0x3548:00": value, "0x1A00:01": value}`` (a plain variable is sub-index 0).
"""

import argparse
import json

import can
import canopen
from canopen.objectdictionary import ODVariable


def _key(text: str) -> tuple[int, int]:
    index, _, sub = text.partition(":")
    return int(index, 16), int(sub, 16) if sub else 0


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--interface", default="socketcan")
    parser.add_argument("--channel", default="vcan0")
    parser.add_argument("--node-id", type=int, default=1)
    parser.add_argument("--eds", required=True)
    parser.add_argument("objects", nargs="+", type=_key)
    args = parser.parse_args()
    network = canopen.Network(can.Bus(interface=args.interface, channel=args.channel))
    network.connect()
    try:
        node = canopen.RemoteNode(args.node_id, args.eds)
        network.add_node(node)
        node.sdo.RESPONSE_TIMEOUT = 2.0  # the emulated machine is slow
        values = {}
        for index, sub in args.objects:
            entry = node.sdo[index]
            var = entry if isinstance(node.object_dictionary[index], ODVariable) else entry[sub]
            values[f"0x{index:04X}:{sub:02X}"] = var.raw
    finally:
        network.disconnect()
    print(json.dumps(values))


if __name__ == "__main__":
    main()

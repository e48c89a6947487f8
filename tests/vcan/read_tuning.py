"""Read the velocity-loop tuning out of a drive by SDO, as a third process, and print it as JSON.

    python tests/vcan/read_tuning.py --channel vcan0 --node-id 1
"""

import argparse
import json

import can
import canopen

from commissioning.profiles import load_profile
from sim import EDS_PATH


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--interface", default="socketcan")
    parser.add_argument("--channel", default="vcan0")
    parser.add_argument("--node-id", type=int, default=1)
    args = parser.parse_args()
    network = canopen.Network(can.Bus(interface=args.interface, channel=args.channel))
    network.connect()
    try:
        node = canopen.RemoteNode(args.node_id, str(EDS_PATH))
        network.add_node(node)
        profile = load_profile("sim")  # the objects are the profile's (commissioning/profiles/sim.toml)

        def read(ref):
            return node.sdo[ref.index][ref.subindex].raw

        loop = profile.velocity_loop
        tuning = {
            "kp": read(loop.kp.object),
            "ti": read(loop.ti.object),
            "biquads": [[read(slot.objects[f]) for f in ("b0", "b1", "b2", "a1", "a2")]
                        for slot in profile.slots("forward")],
            "statusword": node.sdo[0x6041].raw,
        }
    finally:
        network.disconnect()
    print(json.dumps(tuning))


if __name__ == "__main__":
    main()

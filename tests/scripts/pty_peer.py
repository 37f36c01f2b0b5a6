"""The GAP8 side of the two-process pty test: run as a separate OS process.

Usage: python tests/scripts/pty_peer.py SLAVE_PATH N — sends N subject poses, receives N states,
prints "ready" once the port is open (pyserial flushes the input buffer on open, so the
other side must not send before), then one JSON line with what it received.
"""

import json
import sys
import time

from link.endpoint import Endpoint
from link.ids import GAP8_COMPONENT, SYSTEM_ID
from link.transport import SerialTransport

BATCH = 20


def main() -> None:
    path, n = sys.argv[1], int(sys.argv[2])
    endpoint = Endpoint(SerialTransport(path), system_id=SYSTEM_ID, component_id=GAP8_COMPONENT)
    print("ready", flush=True)
    received = []
    sent = 0
    deadline = time.monotonic() + 60
    while (sent < n or len(received) < n) and time.monotonic() < deadline:
        for _ in range(min(BATCH, n - sent)):
            endpoint.send(endpoint.mav.statefly_subject_pose_encode(
                sent, 1.0, 0.0, 0.0, 0.0, 0.0, sent, 20800, 0, 1))
            sent += 1
        for frame in endpoint.poll(0.01):
            received.append(frame["time_usec"])
    print(json.dumps({"sent": sent, "received": received, "stats": endpoint.stats.as_dict()}))
    endpoint.close()


if __name__ == "__main__":
    main()

"""A Zenoh session for the deployment tests, run inside a network namespace
(``ip netns exec NS python tests/zenoh_probe.py ...``); prints one JSON line per event.

    connect CONFIG                  open and close a session: {"ok": true} or {"ok": false, "error": ...}
    sub CONFIG KEYS N TIMEOUT_S     subscribe to each of KEYS (comma-separated), print {"ready": true}, then
                                    {"key", "from"} per sample until N samples or the timeout
    pub CONFIG KEY HZ NAME          wait (deadline-bounded) for a matching subscriber, print {"matching"},
                                    then put {"from": NAME, "i"} HZ times a second until stdin closes
"""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path

import zenoh


def _config(path: str) -> zenoh.Config:
    return zenoh.Config.from_json5(Path(path).read_text())


def main(argv: list[str]) -> int:
    verb, config = argv[0], argv[1]
    if verb == "connect":
        try:
            with zenoh.open(_config(config)):
                print(json.dumps({"ok": True}), flush=True)
        except zenoh.ZError as exc:
            print(json.dumps({"ok": False, "error": str(exc)}), flush=True)
        return 0
    key, n = argv[2], int(argv[3])
    with zenoh.open(_config(config)) as session:
        if verb == "sub":
            subs = [session.declare_subscriber(k, zenoh.handlers.FifoChannel(1024)) for k in key.split(",")]
            print(json.dumps({"ready": True}), flush=True)
            deadline, got = time.monotonic() + float(argv[4]), 0
            while got < n and time.monotonic() < deadline:
                samples = [s for s in (sub.try_recv() for sub in subs) if s is not None]
                if not samples:
                    time.sleep(0.01)  # poll interval of a deadline-bounded wait
                for sample in samples:
                    got += 1
                    print(json.dumps({"key": str(sample.key_expr), **json.loads(sample.payload.to_bytes())}),
                          flush=True)
            return 0
        pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.monotonic() + 30
        while not pub.matching_status and time.monotonic() < deadline:
            time.sleep(0.02)  # poll interval of a deadline-bounded wait
        print(json.dumps({"matching": bool(pub.matching_status)}), flush=True)
        closed = threading.Event()
        threading.Thread(target=lambda: (sys.stdin.read(), closed.set()), daemon=True).start()
        i = 0
        while not closed.wait(1.0 / n):  # the publishing rate
            pub.put(json.dumps({"from": argv[4], "i": i}))
            i += 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

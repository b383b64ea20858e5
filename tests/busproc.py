"""A publisher process for service-level tests: waits for a peer's liveliness, then publishes a message mix.

python tests/busproc.py --connect tcp/127.0.0.1:PORT --prefix P --wait-for recorder [--clouds 3] [--small 20]
  [--period 0.05] [--forever]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from factories import message_mix

from schemas import codec
from services import bus
from services.settings import BusSettings


def _recorded(session: object, prefix: str, n: int, timeout: float) -> bool:
    """Wait until the recorder's status counts at least n recorded messages."""
    import threading

    from schemas.messages import ServiceStatus
    from schemas.topics import STATUS

    done = threading.Event()

    def on_status(_key: str, st: ServiceStatus) -> None:
        if st.counters.get("recorded", 0) >= n:
            done.set()

    sub = bus.Subscription(session, STATUS.key(prefix, service="recorder"), on_status, model=ServiceStatus)  # type: ignore[arg-type]
    try:
        return done.wait(timeout)
    finally:
        sub.close()


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--connect", required=True)
    p.add_argument("--prefix", required=True)
    p.add_argument("--wait-for", action="append", default=[])
    p.add_argument("--clouds", type=int, default=3)
    p.add_argument("--small", type=int, default=20)
    p.add_argument("--period", type=float, default=0.0, help="seconds between messages")
    p.add_argument("--forever", action="store_true", help="repeat the mix until killed")
    p.add_argument("--wire", action="store_true", help="each message in its wire format (clouds packed), not JSON")
    args = p.parse_args()
    settings = BusSettings(connect=(args.connect,), prefix=args.prefix)
    mix = [
        (key, codec.encode_wire(msg), codec.wire_encoding_of(msg)) if args.wire
        else (key, codec.encode(msg), codec.encoding_of(msg))
        for key, msg in message_mix(args.prefix, args.clouds, args.small)
    ]
    session = bus.open_session(settings)
    try:
        alive = bus.Liveliness(session, args.prefix)
        if not alive.wait_for(set(args.wait_for), timeout=30.0):
            print(f"timed out waiting for {args.wait_for}", file=sys.stderr)
            return 1
        alive.close()
        pubs = {}
        sent = 0
        while True:
            for key, payload, encoding in mix:
                if key not in pubs:
                    import zenoh

                    pubs[key] = session.declare_publisher(
                        key, encoding=encoding, congestion_control=zenoh.CongestionControl.BLOCK
                    )
                pubs[key].put(payload)
                sent += 1
                if args.period:
                    time.sleep(args.period)  # pacing a load generator, not synchronisation
            print(f"sent {sent}", flush=True)
            if not args.forever:
                break
        # Closing a session may drop what is still queued in it: stay until the recorder has it all.
        if args.wait_for == ["recorder"] and not _recorded(session, args.prefix, sent, timeout=60.0):
            print("the recorder did not confirm every message within 60 s", file=sys.stderr)
            return 1
        for pub in pubs.values():
            pub.undeclare()
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())

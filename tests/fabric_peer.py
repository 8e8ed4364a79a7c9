"""A second process for fabric tests: echoes every message type, reports its counters.

python -m tests.fabric_peer --connect ENDPOINT --id NAME
  - for each model M: TypedSubscriber on test/in/M re-publishes the decoded message
    on test/out/M (so a round trip passes the codec on both sides);
  - queryable test/stats/NAME answers JSON {model: StreamStats};
  - liveliness token alive/test/NAME.
"""

from __future__ import annotations

import argparse
import json
import signal
import threading

import zenoh

from schemas import to_wire
from services.fabric import (
    TypedPublisher,
    TypedSubscriber,
    ZenohSettings,
    declare_alive,
    open_session,
)
from tests.samples import MODELS


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--id", required=True)
    args = ap.parse_args()
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    session = open_session(ZenohSettings(connect=[args.connect]))
    subs = {}
    pubs = {}
    for name, model in MODELS.items():
        pub = TypedPublisher(session, f"test/out/{name}", model, drop_when_congested=False)
        pubs[name] = pub

        def echo(msg, _key, pub=pub):
            w = to_wire(msg)
            pub.put_raw(w.payload, w.attachment)

        subs[name] = TypedSubscriber(session, f"test/in/{name}", model, echo)

    def stats(query: zenoh.Query) -> None:
        body = {name: sub.stats.as_dict() for name, sub in subs.items()}
        query.reply(query.key_expr, json.dumps(body).encode())

    queryable = session.declare_queryable(f"test/stats/{args.id}", stats)
    token = declare_alive(session, "test", args.id)
    print("ready", flush=True)
    stop.wait()
    token.undeclare()
    queryable.undeclare()
    session.close()


if __name__ == "__main__":
    main()

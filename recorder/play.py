"""`recorder play FILE`: republish an episode on its original keys with its timing."""

from __future__ import annotations

import gc
import time
from pathlib import Path

import zenoh

import schemas as s
from recorder.mcap_io import read_messages
from schemas import keys
from services.fabric import TypedPublisher, ZenohSettings, open_session


def robot_id_of(key: str) -> str:
    return key.split("/")[1]


def play(path: Path, zsettings: ZenohSettings, rate: float = 1.0, stop_event=None) -> int:
    """Blocks until the episode is replayed; returns the number of messages sent."""
    if rate <= 0:
        raise ValueError("rate must be > 0")
    records = list(read_messages(path))
    if not records:
        return 0
    z = open_session(zsettings)
    pubs: dict[str, TypedPublisher] = {}
    try:
        for rec in records:
            if rec.key not in pubs:
                topic = keys.topic_for_key(rec.key, robot_id_of(rec.key))
                model = topic.model if topic else s.Message
                prio = (
                    zenoh.Priority.DATA_LOW
                    if model is s.CompressedImage
                    else zenoh.Priority.INTERACTIVE_HIGH
                )  # as the robot publishes them
                pubs[rec.key] = TypedPublisher(
                    z, rec.key, model, drop_when_congested=False, priority=prio
                )
        # Convert everything to wire form first: the timing loop only sleeps and puts.
        frames = []
        for rec in records:
            pub = pubs[rec.key]
            if pub.model is s.CompressedImage:
                w = s.to_wire(s.decode(s.CompressedImage, rec.data))
                frames.append((rec.log_ns, pub, w.payload, w.attachment, w.encoding))
            else:
                frames.append((rec.log_ns, pub, rec.data, None, s.wire.JSON_ENCODING))
        time.sleep(0.5)  # let subscribers match the new publishers
        t0_log = frames[0][0]
        gc.disable()  # a collection pause would show up as a timing error
        t0 = time.monotonic()
        sent = 0
        for log_ns, pub, payload, attachment, encoding in frames:
            if stop_event is not None and stop_event.is_set():
                break
            delay = t0 + (log_ns - t0_log) / 1e9 / rate - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            pub.put_raw(payload, attachment, encoding)
            sent += 1
        time.sleep(0.2)
        return sent
    finally:
        gc.enable()
        for p in pubs.values():
            p.close()
        z.close()

"""Typed publish/subscribe on top of the codec, with drop and reject accounting."""

from __future__ import annotations

import itertools
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Generic, Literal, TypeVar

import zenoh

from schemas import DecodeError, Message, from_wire, to_wire

log = logging.getLogger(__name__)
M = TypeVar("M", bound=Message)
_ENCODINGS: dict[str, zenoh.Encoding] = {}


def _encoding(name: str) -> zenoh.Encoding:
    enc = _ENCODINGS.get(name)
    if enc is None:
        enc = _ENCODINGS[name] = zenoh.Encoding(name)
    return enc


class TypedPublisher(Generic[M]):
    """Publishes one message type on one key; stamps a per-publisher sequence number."""

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        model: type[M],
        *,
        express: bool = False,
        drop_when_congested: bool = True,
        priority: zenoh.Priority | None = None,
    ):
        self.key = key
        self.model = model
        self._pub = session.declare_publisher(
            key,
            express=express,
            congestion_control=(
                zenoh.CongestionControl.DROP
                if drop_when_congested
                else zenoh.CongestionControl.BLOCK
            ),
            priority=priority,
        )
        self._id = self._pub.id  # the source of every sample, for subscribers' gap counts
        self._seq = itertools.count()
        self._lock = threading.Lock()
        self.sent = 0

    def put(self, msg: M) -> int:
        """Stamp `msg.seq`, encode and publish; returns the sequence number used."""
        if not isinstance(msg, self.model):
            raise TypeError(f"{self.key} carries {self.model.__name__}, not {type(msg).__name__}")
        with self._lock:
            seq = next(self._seq)
            msg.seq = seq
            wire = to_wire(msg)
            self._pub.put(
                wire.payload,
                encoding=_encoding(wire.encoding),
                attachment=wire.attachment,
                source_info=zenoh.SourceInfo(self._id, seq),
            )
            self.sent += 1
        return seq

    def put_raw(
        self, payload: bytes, attachment: bytes | None = None, encoding: str | None = None
    ) -> None:
        """Publish wire bytes as they are (recorder play keeps the recorded seqs)."""
        with self._lock:
            self._pub.put(
                payload, attachment=attachment, encoding=_encoding(encoding) if encoding else None
            )
            self.sent += 1

    def close(self) -> None:
        # under the lock: undeclaring while another thread's put holds the native publisher
        # raised "RuntimeError: Already borrowed" (a scripted operator closed mid-answer)
        with self._lock:
            try:
                self._pub.undeclare()
            except zenoh.ZError:
                pass


@dataclass
class StreamStats:
    """What a subscriber has seen: good messages, rejects and sequence gaps."""

    received: int = 0
    rejected: int = 0
    gaps: int = 0  # messages missing between consecutive sequence numbers
    restarts: int = 0  # a publisher's sequence went backwards (it restarted)
    overflow: int = 0  # dropped locally because the reader fell behind ("queue")
    last_error: str | None = None
    _last_seq: dict[str, int] = field(default_factory=dict, repr=False)

    def see(self, source: str, seq: int) -> None:
        self.received += 1
        last = self._last_seq.get(source)
        if last is not None:
            if seq > last + 1:
                self.gaps += seq - last - 1
            elif seq <= last:
                self.restarts += 1
        self._last_seq[source] = seq

    def as_dict(self) -> dict[str, int | str | None]:
        return {
            "received": self.received,
            "rejected": self.rejected,
            "gaps": self.gaps,
            "restarts": self.restarts,
            "overflow": self.overflow,
            "last_error": self.last_error,
        }


def _source_of(sample: zenoh.Sample, key: str) -> str:
    info = sample.source_info
    return key if info is None else str(info.source_id)


class TypedSubscriber(Generic[M]):
    """Decodes one message type from a key expression; rejects and counts bad payloads.

    handler:
      - "callback": `on_message(msg, key)` runs on Zenoh's thread; keep it short.
      - "latest": keep only the newest sample (cameras); read with `latest()`/`recv()`.
      - "queue": a bounded FIFO (oldest dropped and counted when full); read with `recv()`.
    For "latest"/"queue" Zenoh's thread only stores the bytes; decoding happens in
    the reader's thread, so a slow reader never blocks the network.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        model: type[M],
        on_message: Callable[[M, str], None] | None = None,
        *,
        handler: Literal["callback", "latest", "queue"] = "callback",
        capacity: int = 256,
    ):
        if handler not in ("callback", "latest", "queue"):
            raise ValueError(f"unknown handler {handler!r}")
        if handler == "callback" and on_message is None:
            raise ValueError("handler='callback' needs on_message")
        self.key = key
        self.model = model
        self.stats = StreamStats()
        self._handler = handler
        self._on_message = on_message
        self._lock = threading.Lock()
        self._ready = threading.Condition(self._lock)
        self._pending: deque[tuple[bytes, bytes | None, str, str]] = deque(
            maxlen=1 if handler == "latest" else capacity
        )
        self._latest: M | None = None
        self._exact = not any(c in key for c in "*$")  # every sample's key is `key`
        self._sub = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        key = self.key if self._exact else str(sample.key_expr)
        att = sample.attachment
        item = (
            sample.payload.to_bytes(),
            None if att is None else att.to_bytes(),
            key,
            _source_of(sample, key),
        )
        if self._handler == "callback":
            got = self._decode(*item)
            if got is not None:
                try:
                    self._on_message(*got)  # type: ignore[misc]
                except Exception:  # a subscriber's bug must not kill Zenoh's thread
                    log.exception("on_message failed for %s", self.key)
            return
        with self._ready:
            if self._handler == "queue" and len(self._pending) == self._pending.maxlen:
                self.stats.overflow += 1
            self._pending.append(item)
            self._ready.notify()

    def _decode(
        self, payload: bytes, attachment: bytes | None, key: str, source: str
    ) -> tuple[M, str] | None:
        try:
            msg = from_wire(self.model, payload, attachment)
        except DecodeError as err:
            with self._lock:
                self.stats.rejected += 1
                self.stats.last_error = str(err)
                n = self.stats.rejected
            if n <= 10 or n % 1000 == 0:
                log.warning("rejected message on %s (%d so far): %s", key, n, err)
            return None
        with self._lock:
            self.stats.see(source, msg.seq)
            self._latest = msg
        return msg, key

    def recv(self, timeout: float | None = None) -> tuple[M, str] | None:
        """Next valid message ("queue") or the newest one ("latest"); None on timeout."""
        if self._handler == "callback":
            raise RuntimeError("recv() needs handler='latest' or 'queue'")
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            with self._ready:
                while not self._pending:
                    remaining = None if deadline is None else deadline - time.monotonic()
                    if remaining is not None and remaining <= 0:
                        return None
                    self._ready.wait(remaining)
                item = self._pending.popleft()
            got = self._decode(*item)
            if got is not None:
                return got

    def drain(self) -> M | None:
        """Decode whatever is waiting, without blocking; return the newest valid message."""
        while True:
            with self._lock:
                if not self._pending:
                    break
                item = self._pending.popleft()
            self._decode(*item)
        return self.latest()

    def latest(self) -> M | None:
        with self._lock:
            return self._latest

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except zenoh.ZError:
            pass

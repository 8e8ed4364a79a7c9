"""Typed queryables and queries (control claims, sim reset, policy run)."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Generic, TypeVar

import zenoh

from schemas import DecodeError, Message, decode, encode

log = logging.getLogger(__name__)
Req = TypeVar("Req", bound=Message)
Rep = TypeVar("Rep", bound=Message)
JSON = zenoh.Encoding.APPLICATION_JSON


class QueryError(RuntimeError):
    """No valid reply: nobody answered in time, the replier refused, or the reply was bad."""


class TypedQueryable(Generic[Req, Rep]):
    """Answers queries on `key`: `handle(request) -> reply` runs on Zenoh's thread.

    A malformed request is answered with an error reply and counted; it never reaches
    `handle`.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        request_model: type[Req],
        handle: Callable[[Req], Rep],
    ):
        self.key = key
        self.request_model = request_model
        self.rejected = 0
        self._handle = handle
        self._q = session.declare_queryable(key, self._on_query)

    def _on_query(self, q: zenoh.Query) -> None:
        payload = q.payload
        try:
            request = decode(self.request_model, payload.to_bytes() if payload else b"")
        except DecodeError as err:
            self.rejected += 1
            log.warning("rejected query on %s: %s", self.key, err)
            q.reply_err(str(err).encode(), encoding=zenoh.Encoding.TEXT_PLAIN)
            return
        try:
            reply = self._handle(request)
        except Exception as err:
            log.exception("query handler failed on %s", self.key)
            q.reply_err(f"handler failed: {err}".encode(), encoding=zenoh.Encoding.TEXT_PLAIN)
            return
        q.reply(self.key, encode(reply), encoding=JSON)

    def close(self) -> None:
        try:
            self._q.undeclare()
        except zenoh.ZError:
            pass


def query(
    session: zenoh.Session,
    key: str,
    request: Message,
    reply_model: type[Rep],
    timeout: float = 2.0,
) -> Rep:
    """Send one request and return the first valid reply, or raise QueryError.

    A get that finds no queryable returns at once (for instance just after this
    session opened, before the router told it about the replier), so an empty
    answer is retried until `timeout`.
    """
    payload = encode(request)
    deadline = time.monotonic() + timeout
    errors: list[str] = []
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            break
        replies = session.get(key, payload=payload, encoding=JSON, timeout=remaining)
        for reply in replies:
            if reply.ok is not None:
                try:
                    return decode(reply_model, reply.ok.payload.to_bytes())
                except DecodeError as err:
                    errors.append(str(err))
            elif reply.err is not None:
                errors.append(reply.err.payload.to_string())
        if errors:
            break
        time.sleep(0.05)
    raise QueryError(f"{key}: " + ("; ".join(errors) if errors else f"no reply in {timeout} s"))

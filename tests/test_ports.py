"""Ports for a stack of one's own: never one the kernel may give an outgoing connection."""

from __future__ import annotations

import socket

from deploy import stack


def test_ports_are_below_the_ephemeral_range_distinct_and_free():
    low = stack._ephemeral_low()
    ports = [stack.free_port() for _ in range(50)]
    assert len(set(ports)) == 50
    assert all(1024 <= p < low for p in ports)
    for p in ports:
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", p))


def test_a_port_someone_listens_on_is_skipped(monkeypatch):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", stack.free_port()))
        busy.listen()
        taken = busy.getsockname()[1]
        stack._HANDED_OUT.discard(taken)
        draws = iter([taken, taken])
        real = stack.random.randrange
        monkeypatch.setattr(stack.random, "randrange", lambda a, b: next(draws, None) or real(a, b))
        port = stack.free_port()
        assert port != taken

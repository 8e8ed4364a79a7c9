"""`recorder inspect FILE`: topics, counts, rates, gaps, drops and metadata of an episode.

Rates and gaps use the source stamps (publish time), so they read the same for a
realtime and a lockstep episode; drops are gaps in the publishers' sequence numbers.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from recorder.mcap_io import read_messages, read_metadata


@dataclass
class ChannelReport:
    key: str
    schema: str
    count: int = 0
    first_ns: int = 0
    last_ns: int = 0
    max_gap_ms: float = 0.0
    drops: int = 0
    _last_log: int | None = field(default=None, repr=False)
    _last_seq: int | None = field(default=None, repr=False)

    @property
    def rate_hz(self) -> float:
        span = (self.last_ns - self.first_ns) / 1e9
        return (self.count - 1) / span if self.count > 1 and span > 0 else 0.0


def inspect(path: Path) -> tuple[dict[str, ChannelReport], dict[str, dict[str, str]]]:
    channels: dict[str, ChannelReport] = {}
    for rec in read_messages(path):
        ch = channels.get(rec.key)
        if ch is None:
            ch = channels[rec.key] = ChannelReport(rec.key, rec.schema_name, first_ns=rec.pub_ns)
        ch.count += 1
        ch.last_ns = rec.pub_ns
        if ch._last_log is not None:
            ch.max_gap_ms = max(ch.max_gap_ms, (rec.pub_ns - ch._last_log) / 1e6)
        ch._last_log = rec.pub_ns
        try:
            seq = json.loads(rec.data).get("seq")
        except ValueError:
            seq = None
        if isinstance(seq, int):
            if ch._last_seq is not None and seq > ch._last_seq + 1:
                ch.drops += seq - ch._last_seq - 1
            ch._last_seq = seq
    return channels, read_metadata(path)


def print_report(path: Path) -> None:
    from rich.console import Console
    from rich.table import Table

    channels, meta = inspect(path)
    console = Console(width=150)
    table = Table(title=str(path))
    for col in ("key", "schema", "messages", "rate (Hz)", "max gap (ms)", "drops"):
        table.add_column(col, justify="left" if col in ("key", "schema") else "right")
    for ch in sorted(channels.values(), key=lambda c: c.key):
        table.add_row(
            ch.key,
            ch.schema,
            str(ch.count),
            f"{ch.rate_hz:.2f}",
            f"{ch.max_gap_ms:.1f}",
            str(ch.drops),
        )
    console.print(table)
    for name, values in meta.items():
        console.print(f"[bold]{name}[/bold]")
        for k, v in sorted(values.items()):
            console.print(f"  {k}: {v}")

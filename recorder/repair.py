"""`recorder repair FILE`: rewrite a truncated MCAP (crash, disk full) into a valid one."""

from __future__ import annotations

from pathlib import Path

from mcap.writer import CompressionType, Writer

from recorder.mcap_io import LIBRARY, salvage


def repair(path: Path, out: Path | None = None) -> tuple[Path, int, str]:
    """Returns (output path, messages kept, what was wrong with the input)."""
    schemas, channels, messages, metadata, status = salvage(path)
    out = out or path.with_name(path.stem + ".repaired.mcap")
    with open(out, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library=LIBRARY)
        sid = {}
        for sc in schemas:
            if sc.id not in sid:
                sid[sc.id] = w.register_schema(sc.name, sc.encoding, sc.data)
        cid = {}
        for ch in channels:
            if ch.id not in cid:
                cid[ch.id] = w.register_channel(
                    ch.topic, ch.message_encoding, sid.get(ch.schema_id, 0), dict(ch.metadata)
                )
        kept = 0
        for m in messages:
            if m.channel_id in cid:
                w.add_message(cid[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence)
                kept += 1
        for md in metadata:
            w.add_metadata(md.name, dict(md.metadata))
        if status != "complete":
            w.add_metadata(
                "repair", {"source": str(path), "status": status, "messages_kept": str(kept)}
            )
        w.finish()
    return out, kept, status

"""Garbage-collector pauses in the policy server. While Python's cyclic collector runs,
every thread waits, the control thread too; a full collection over the ~415k objects
that torch and lerobot leave after import takes 0.3 s here (docs/BENCHMARKS.md)."""

from __future__ import annotations

import gc
import logging
import time

log = logging.getLogger(__name__)


def freeze() -> None:
    """Put everything alive now (imports, loaded models) out of the collector's reach:
    later collections scan only what was made since. The price: a frozen cycle is never
    freed (a replaced model's, after a rollout reloads its folder)."""
    gc.collect()
    gc.freeze()


class PauseWatch:
    """Counts and logs the collections that stopped the process longer than
    `threshold_ms`: a stall of the command stream can be told from a GC pause."""

    def __init__(self, threshold_ms: float = 10.0):
        self.threshold_s = threshold_ms / 1e3
        self.long_pauses = 0
        self.longest_ms = 0.0
        self._t0: float | None = None
        gc.callbacks.append(self._on_gc)

    def _on_gc(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
            return
        if self._t0 is None:
            return
        took = time.perf_counter() - self._t0
        self._t0 = None
        self.longest_ms = max(self.longest_ms, took * 1e3)
        if took > self.threshold_s:
            self.long_pauses += 1
            log.warning("GC pause of %.1f ms (generation %d, %d objects freed)", took * 1e3,
                        info["generation"], info["collected"])  # fmt: skip

    def close(self) -> None:
        gc.callbacks.remove(self._on_gc)

"""The supervisor's Prometheus metrics, named as Prometheus expects: counters end in
`_total`, durations are `_seconds` histograms, and no `_created` series (a counter
named `..._created` would also export `..._created_created`)."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, disable_created_metrics
from prometheus_client.core import CounterMetricFamily

disable_created_metrics()  # the `_created` timestamps nobody graphs, doubling every counter

RECOVERY_BUCKETS = (5, 10, 20, 30, 45, 60, 90, 120, 180, 300, 600)
STAGE_BUCKETS = (0.5, 1, 2, 5, 10, 15, 20, 30, 45, 60, 120)


class RejectedCollector:
    """Malformed messages each subscriber rejected, read from its own count at scrape time
    (a counter: it only grows while the supervisor runs)."""

    def __init__(self, subscribers):
        self.subscribers = subscribers

    def collect(self):
        family = CounterMetricFamily(
            "pnr_rejected_messages",
            "malformed messages rejected by the supervisor's subscribers",
            labels=["key"],
        )
        for sub in self.subscribers:
            family.add_metric([sub.key], sub.stats.rejected)
        yield family


class SupervisorMetrics:
    def __init__(self, subscribers):
        self.registry = CollectorRegistry()
        r = self.registry
        self.created = Counter("pnr_recoveries_created", "recoveries created", registry=r)
        self.finished = Counter(
            "pnr_recoveries_finished", "recoveries by final state", ["state"], registry=r
        )
        self.escalations = Counter("pnr_escalations", "escalations by stage", ["stage"], registry=r)
        self.active = Gauge("pnr_recoveries_active", "recoveries running", registry=r)
        self.recovery_seconds = Histogram(
            "pnr_recovery_duration_seconds",
            "wall time from a recovery's creation to its end, by final state",
            ["state"],
            buckets=RECOVERY_BUCKETS,
            registry=r,
        )
        self.stage_seconds = Histogram(
            "pnr_stage_duration_seconds",
            "a stage's start to its confirmation on the robot's clock (sim time in lockstep)",
            ["stage"],
            buckets=STAGE_BUCKETS,
            registry=r,
        )
        r.register(RejectedCollector(subscribers))

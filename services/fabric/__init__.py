"""One way to talk Zenoh: sessions from settings, typed pub/sub, queries, liveliness."""

from services.fabric.liveliness import LivelinessWatcher, declare_alive
from services.fabric.pubsub import StreamStats, TypedPublisher, TypedSubscriber
from services.fabric.query import QueryError, TypedQueryable, query
from services.fabric.session import ZenohSettings, open_session, zenoh_config

__all__ = [
    "LivelinessWatcher",
    "QueryError",
    "StreamStats",
    "TypedPublisher",
    "TypedQueryable",
    "TypedSubscriber",
    "ZenohSettings",
    "declare_alive",
    "open_session",
    "query",
    "zenoh_config",
]

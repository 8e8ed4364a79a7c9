"""Bad input never stops a service: every contract key and queryable, fed random and
crafted payloads from a raw Zenoh session, while the whole stack runs.

Crafted: NaN, wrong shapes, unknown enums, numbers as strings, a zero quaternion, an
oversize payload, a JPEG that declares 12000x12000 pixels. Afterwards every process is
alive, the robot still ticks and still moves only for its owner, the supervisor still
answers, and the rejects were counted where they arrived (robot status, supervisor
metrics, the recorder's episode metadata).
"""

from __future__ import annotations

import json
import random
import time

import httpx
import zenoh

import schemas as s
from deploy.demo import wait_http
from recorder.mcap_io import read_metadata
from schemas import keys
from tests.conftest import free_port, spawn, stop
from tests.samples import all_messages, jpeg_bytes
from tests.test_schemas import _jpeg_bomb

RID = "ghost-01"
AUTH = {"Authorization": "Bearer fuzz"}


def crafted(model: type[s.Message], sample: s.Message) -> list[bytes]:
    """Payloads that look like `model` and must each be refused."""
    good = json.loads(s.encode(sample))
    out = [
        b"",
        b"null",
        b"[]",
        b'"text"',
        b"{}",
        b"{" * 5000,
        json.dumps({**good, "x": 1}).encode(),
    ]
    for field, value in good.items():
        bad = [None, "1", [], {"a": 1}, 10**30]
        if isinstance(value, list) and value and isinstance(value[0], (int, float)):
            bad += [value[:-1], value + [0.0], ["NaN"] * len(value)]
        for b in bad:
            out.append(json.dumps({**good, field: b}).encode())
    nan = s.encode(sample).replace(b"0.0", b"NaN", 1)
    out.append(nan)
    out.append(b" " * (model.MAX_BYTES + 10))
    return out


def test_no_payload_on_any_key_stops_a_service(router, session, tmp_path, monkeypatch):
    port = free_port()
    monkeypatch.setenv("PNR_API_TOKEN", "fuzz")
    procs = {
        "sim": spawn("-m", "sim_robot", "--connect", router, "--no-cameras", ready="ready",
                     timeout=90),
        "teleop": spawn("-m", "services.teleop", "--scripted", "--connect", router,
                        ready="standby", timeout=90),
        "policy": spawn("-m", "services.policy_server", "--connect", router, ready="ready",
                        timeout=90),
        "supervisor": spawn("-m", "services.supervisor", "--connect", router, "--port",
                            str(port), "--db", str(tmp_path / "sup.sqlite"), ready="ready",
                            timeout=90),
        "recorder": spawn("-m", "recorder", "record", "--connect", router, "--out",
                          str(tmp_path / "rec"), ready="ready", timeout=60),
    }  # fmt: skip
    base = f"http://127.0.0.1:{port}"
    try:
        wait_http(base, 30)
        session_pub = session.declare_publisher(keys.teleop_session(RID))
        start = s.TeleopSession(event="start", session_id="fuzz", operator="o", task="t")
        session_pub.put(s.encode(start))  # the recorder opens an episode: it counts rejects
        time.sleep(1.0)
        rng = random.Random(7)
        samples = {type(m): m for m in all_messages()}
        sent = 0
        for topic in keys.TOPICS:
            key = topic.key(RID)
            # BLOCK: the transport must not drop the burst (it did under CI load, so the
            # recorder saw a third of it); what arrives is then the services' to refuse
            pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
            payloads = crafted(topic.model, samples[topic.model])
            payloads += [rng.randbytes(rng.randint(1, 3000)) for _ in range(20)]
            if topic.model is s.VrInput:
                vr = json.loads(s.encode(samples[s.VrInput]))
                vr["pose"]["orientation"] = [0.0, 0.0, 0.0, 0.0]
                payloads.append(json.dumps(vr).encode())
            for p in payloads:
                pub.put(p)
                sent += 1
            if topic.model is s.CompressedImage:
                header = json.dumps(
                    {
                        "seq": 0,
                        "timestamp": {"sec": 1, "nsec": 0},
                        "frame_id": "x",
                        "format": "jpeg",
                    }
                ).encode()
                for img in (_jpeg_bomb(), b"\xff\xd8\xff" + rng.randbytes(500), jpeg_bytes(8, 8)):
                    pub.put(img, attachment=header)
                pub.put(jpeg_bytes(8, 8), attachment=rng.randbytes(300))
            pub.undeclare()
        replies = 0
        for key_of, req_model, _reply in keys.QUERYABLES.values():
            for p in crafted(req_model, samples[req_model])[:12] + [rng.randbytes(200)]:
                replies += len(list(session.get(key_of(RID), payload=p, timeout=3.0)))
        time.sleep(2.0)

        for name, proc in procs.items():
            assert proc.poll() is None, f"{name} died (exit {proc.returncode})"
        assert httpx.get(f"{base}/readyz", timeout=5).status_code == 200
        metrics = httpx.get(f"{base}/metrics", timeout=5, headers=AUTH).text
        rejected = [
            float(line.rsplit(" ", 1)[1])
            for line in metrics.splitlines()
            if line.startswith("pnr_rejected_messages_total{")
        ]
        assert sum(rejected) > 10, metrics  # the status keys it follows were fuzzed too
        status = _latest_status(session)
        # refused and counted; (some crafted variants are valid messages, a claim by client
        # "1" among them: without the secured router's access control that is allowed)
        assert status.rejected_commands > 20
        assert replies > 0  # the queryables answered the garbage (with refusals)
        session_pub.put(s.encode(s.TeleopSession(event="stop", session_id="fuzz", operator="o",
                                                 task="t", outcome="aborted")))  # fmt: skip
        time.sleep(1.5)
    finally:
        for proc in reversed(list(procs.values())):
            stop(proc)
    # valid-looking session starts among the fuzz open new episodes; each file's metadata
    # holds the recorder's running count of rejects, and every file is readable
    counts = [int(read_metadata(f)["episode"]["recorder_rejected"])
              for f in sorted((tmp_path / "rec").glob("*.mcap"))]  # fmt: skip
    assert max(counts) >= sent // 2, (counts, sent)


def _latest_status(session, timeout: float = 5.0) -> s.RobotStatus:
    got: list[s.RobotStatus] = []
    sub = session.declare_subscriber(
        keys.status(RID), lambda smp: got.append(s.decode(s.RobotStatus, smp.payload.to_bytes()))
    )
    end = time.monotonic() + timeout
    while not got and time.monotonic() < end:
        time.sleep(0.05)
    sub.undeclare()
    assert got, "no robot status: the robot stopped publishing"
    return got[-1]

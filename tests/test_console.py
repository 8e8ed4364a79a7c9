"""The operator console (services/console) against a real stack over Zenoh and HTTP:
an operator logs in, sees the cameras, drives the arm from the keyboard's controller
messages through the VR bridge, and records a session; a second operator only watches;
a handover escalated by the supervisor goes to the one operator who accepts it."""

from __future__ import annotations

import json
import os
import shutil
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from websockets.sync.client import connect

import schemas as s
from schemas import keys
from services.fabric import TypedSubscriber
from services.robot_model import ToolIK
from tests.conftest import ROOT, free_port, owner_within, spawn, stop

RID = "ghost-01"
OPERATORS = {"alice": "alice-token-1", "bob": "bob-token-2"}


class Browser:
    """What a console page does on the wire: one WebSocket, events and frames kept."""

    def __init__(self, port: int, op: str, rid: str = RID):
        auth = f"{op}:{OPERATORS[op]}"
        url = f"ws://127.0.0.1:{port}/ws/{rid}?auth={auth}"
        self.ws = connect(url, max_size=2**24).__enter__()  # closed by close()
        self.events: list[dict] = []
        self.frames: list[bytes] = []
        self.frame_ns: list[int] = []  # arrival time of each frame (benchmarks.bench_console)
        self.cond = threading.Condition()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        try:
            while True:
                msg = self.ws.recv()
                with self.cond:
                    if isinstance(msg, bytes):
                        self.frames.append(msg)
                        self.frame_ns.append(time.time_ns())
                    else:
                        self.events.append(json.loads(msg))
                    self.cond.notify_all()
        except Exception:  # noqa: BLE001 - closed
            pass

    def send(self, **doc) -> None:
        self.ws.send(json.dumps(doc))

    def wait(self, pred, timeout: float = 10.0):
        end = time.monotonic() + timeout
        with self.cond:
            while time.monotonic() < end:
                hit = next((e for e in reversed(self.events) if pred(e)), None)
                if hit is not None:
                    return hit
                self.cond.wait(0.1)
        raise AssertionError(f"no such event in {timeout} s; last: {self.events[-5:]}")

    def close(self) -> None:
        self.ws.close()


class ToolWatch:
    """The tool position from the robot's own joint stream: what the arm really did."""

    def __init__(self, session):
        self.joints = TypedSubscriber(session, keys.joints(RID), s.JointState, handler="latest")
        self.ik = ToolIK()

    def __call__(self) -> np.ndarray:
        js = self.joints.drain()
        assert js is not None
        return self.ik.tool_pose(np.array(js.position))[0]

    def close(self) -> None:
        self.joints.close()


def _vr(b: Browser, position, engage=True, orientation=(1.0, 0.0, 0.0, 0.0), **kw) -> None:
    b.send(type="vr", frame="base", engage=engage, trigger=0.0, grip=1.0 if engage else 0.0,
           pose={"position": list(position), "orientation": list(orientation)}, **kw)  # fmt: skip


CHROMIUM_ARGS = ["--no-sandbox", "--use-gl=swiftshader", "--enable-unsafe-swiftshader"]
IWER = ROOT / "tests" / "webxr" / "node_modules" / "iwer" / "build" / "iwer.js"
# PNR_SCREENSHOTS=docs/console refreshes the docs' pictures; else they go to tmp_path
SCREENSHOTS = os.environ.get("PNR_SCREENSHOTS")


def _chromium() -> str:
    exe = shutil.which("chromium")
    if exe is None or not IWER.exists():
        if os.environ.get("CI"):
            pytest.fail("chromium or iwer missing (./pnr test installs both)")
        pytest.skip("Debian's chromium or tests/webxr/node_modules missing")
    return exe


def _login(page, base: str, op: str = "alice", frames: bool = True) -> None:
    page.goto(base)
    page.fill("#op", op)
    page.fill("#token", OPERATORS[op])
    page.click("#login button[type=submit]")
    page.wait_for_selector("#desk:not([hidden])", timeout=10_000)
    if frames:
        page.wait_for_function("window.pnrConsole.frames > 5", timeout=30_000)
    else:
        page.wait_for_function("window.pnrConsole.ws?.readyState === 1", timeout=10_000)


def _wait_up(url: str, timeout_s: float = 30.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            if httpx.get(url, timeout=1).status_code == 200:
                return
        except httpx.HTTPError:
            time.sleep(0.2)
    raise TimeoutError(url)


@pytest.fixture
def console_stack(router, tmp_path):
    port = free_port()
    procs = [
        spawn("-m", "sim_robot", "--connect", router, "--clock", "realtime", "--scenario", "3",
              ready="ready", timeout=90),
        spawn("-m", "services.teleop", "--connect", router, "--robot-id", RID,
              ready="ready", timeout=90),
        spawn("-m", "recorder", "record", "--connect", router, "--robot-id", RID,
              "--out", str(tmp_path / "episodes"), ready="ready", timeout=90),
    ]  # fmt: skip
    ops = tmp_path / "operators.txt"
    ops.write_text("".join(f"{n}:{t}\n" for n, t in OPERATORS.items()))
    procs.append(spawn("-m", "services.console", "--connect", router, "--port", str(port),
                       "--operators-file", str(ops), ready="ready", timeout=90))  # fmt: skip
    _wait_up(f"http://127.0.0.1:{port}/healthz")
    yield port, tmp_path / "episodes", procs
    for p in reversed(procs):
        stop(p)


def test_an_operator_drives_the_arm_and_records_a_session(console_stack, session, tmp_path):
    port, episodes, _ = console_stack
    base = f"http://127.0.0.1:{port}"
    assert httpx.get(f"{base}/api/whoami").status_code == 401
    bad = {"Authorization": "Bearer alice:wrong"}
    refused = httpx.get(f"{base}/api/whoami", headers=bad)
    assert refused.status_code == 401 and refused.headers["www-authenticate"] == "Bearer"
    assert refused.json()["detail"].startswith("log in")  # RFC 9457 problem details
    good = {"Authorization": f"Bearer alice:{OPERATORS['alice']}"}
    assert httpx.get(f"{base}/api/whoami", headers=good).json()["operator"] == "alice"
    assert "Enter VR" in httpx.get(base).text and httpx.get(f"{base}/static/console.js").is_success

    tool = ToolWatch(session)

    alice, bob = Browser(port, "alice"), Browser(port, "bob")
    try:
        alice.wait(lambda e: e["type"] == "status", 15)
        end = time.monotonic() + 15
        while not alice.frames and time.monotonic() < end:
            time.sleep(0.1)
        assert alice.frames and alice.frames[0][0] in (0, 1)  # camera id, stamp, JPEG
        assert alice.frames[-1][9:11] == b"\xff\xd8"

        alice.send(type="start")
        alice.wait(lambda e: e["type"] == "control" and e["holder"] == "alice")
        bob.send(type="start")
        assert "alice holds" in bob.wait(lambda e: e["type"] == "refused")["reason"]
        bob.events.clear()
        _vr(bob, (0.1, 0, 0))
        assert "does not hold" in bob.wait(lambda e: e["type"] == "refused")["reason"]
        time.sleep(1.0)  # the bridge has claimed control
        assert any(e.get("owner") == keys.teleop_client_id(RID)
                   for e in alice.events if e["type"] == "status")  # fmt: skip

        start = tool()
        for i in range(60):  # 1.2 s of keyboard "W": the virtual controller moves 8 cm ahead
            _vr(alice, (0.08 * min(i, 40) / 40, 0.0, 0.0))
            time.sleep(0.02)
        time.sleep(0.5)
        moved = tool() - start
        assert moved[0] > 0.04 and abs(moved[1]) < 0.03, moved  # the tool followed, ahead

        held = tool()
        alice.events.clear()
        for _ in range(25):  # a zero quaternion: refused, the arm holds
            _vr(alice, (0.3, 0, 0), orientation=(0, 0, 0, 0))
            time.sleep(0.02)
        refused = alice.wait(lambda e: e["type"] == "refused")
        assert "unit quaternion" in refused["reason"]
        assert np.linalg.norm(tool() - held) < 0.01

        alice2 = Browser(port, "alice")  # the same operator's second tab only watches
        alice2.wait(lambda e: e["type"] == "control" and e["holder"] == "alice")
        _vr(alice2, (0.1, 0, 0))
        assert "does not hold" in alice2.wait(lambda e: e["type"] == "refused")["reason"]
        alice.send(type="mark")
        alice.send(type="stop", outcome="success")
        alice.wait(lambda e: e["type"] == "control" and e["holder"] is None)

        status = TypedSubscriber(session, keys.status(RID), s.RobotStatus, handler="latest")
        time.sleep(1.5)  # the first session's file closes before the next one opens
        alice2.send(type="start")
        alice2.wait(lambda e: e["type"] == "control" and e["yours"])
        assert owner_within(status, keys.teleop_client_id(RID)) == keys.teleop_client_id(RID)
        alice2.close()  # a closed tab: its session stops, the robot is released
        assert owner_within(status, None) is None
        status.close()
    finally:
        alice.close()
        bob.close()
        tool.close()

    from recorder.mcap_io import read_metadata

    end, metas = time.monotonic() + 20, []
    while time.monotonic() < end and len(metas) < 2:
        time.sleep(0.5)
        metas = []
        for f in sorted(episodes.glob("*.mcap")):
            try:
                metas.append(read_metadata(f)["episode"])
            except Exception:  # noqa: BLE001 - not finished yet
                pass
    assert [(m.get("outcome"), m.get("operator")) for m in metas] == [
        ("success", "alice"), ("failure", "alice")
    ], metas  # fmt: skip
    from recorder.convert import ConvertOptions, convert

    first = sorted(episodes.glob("*.mcap"))[0]  # a console session converts like any other
    # On this 2-core VM the realtime robot skips camera frames while the console, bridge
    # and recorder share the cores (counted in RobotStatus.*_frames_skipped): its render
    # workers run 10 nicer than physics, so the other test worker's training or eval
    # starves them. The head camera lost up to 460 ms at a time in 8 runs alone on
    # 2026-12-16 and 1760 ms under CI's two workers on 2026-12-17, against the converter's
    # default 250 ms. What this test checks is the console's path into a dataset, so the
    # tolerance is one the machine cannot miss (the gap tests are the converter's own).
    report = convert([first], ConvertOptions(out=tmp_path / "ds", image_size=(48, 64),
                                             max_gap_ms=10_000, progress=False))  # fmt: skip
    assert len(report.converted) == 1, report.results
    assert report.converted[0].frames > 0


def test_a_handover_goes_to_the_one_operator_who_accepts_it(router, tmp_path, checkpoint,
                                                            monkeypatch):  # fmt: skip
    """The supervisor escalates a tiny FTACT's recovery; both operators see the request,
    bob (in chromium) takes it, alice is refused and sees it taken, bob drives and
    finishes: the record says resolved_by_operator by bob (no scripted operator here)."""
    from playwright.sync_api import sync_playwright

    token = "console-e2e"
    monkeypatch.setenv("PNR_API_TOKEN", token)
    port, api = free_port(), free_port()
    ops = tmp_path / "operators.txt"
    ops.write_text("".join(f"{n}:{t}\n" for n, t in OPERATORS.items()))
    procs = [
        spawn("-m", "sim_robot", "--connect", router, "--clock", "realtime", "--scenario", "4",
              "--no-cameras", ready="ready", timeout=90),
        spawn("-m", "services.teleop", "--connect", router, ready="ready", timeout=90),
        spawn("-m", "services.policy_server", "--connect", router, ready="ready", timeout=90),
        spawn("-m", "services.supervisor", "--connect", router, "--port", str(api), "--db",
              str(tmp_path / "sup.sqlite"), "--checkpoint", str(checkpoint), ready="ready",
              timeout=90),
        spawn("-m", "services.console", "--connect", router, "--port", str(port),
              "--operators-file", str(ops), ready="ready", timeout=90),
    ]  # fmt: skip
    auth = {"Authorization": f"Bearer {token}"}
    alice = browser = None
    try:
        _wait_up(f"http://127.0.0.1:{api}/readyz")
        _wait_up(f"http://127.0.0.1:{port}/healthz")
        alice = Browser(port, "alice")
        pw = sync_playwright().start()
        browser = pw.chromium.launch(executable_path=_chromium(), args=CHROMIUM_ARGS)
        bob = browser.new_page()
        _login(bob, f"http://127.0.0.1:{port}", "bob", frames=False)
        r = httpx.post(f"http://127.0.0.1:{api}/v1/recoveries", headers=auth, timeout=10,
                       json={"robot_id": RID, "case": "fallen_bottle"})  # fmt: skip
        assert r.status_code == 202, r.text
        rec = r.json()["id"]
        req = alice.wait(lambda e: e["type"] == "handover", 180)
        assert req["recovery_id"] == rec and req["why"]
        bob.click("#inbox button:text('Accept')", timeout=20_000)  # bob, in chromium
        alice.wait(lambda e: e["type"] == "handover" and e["taken_by"] == "bob")
        alice.send(type="accept", handover_id=req["handover_id"])
        assert "taken by bob" in alice.wait(lambda e: e["type"] == "refused")["reason"]
        alice.send(type="finish", outcome="success")
        assert "does not hold" in alice.wait(
            lambda e: e["type"] == "refused" and e["command"] == "finish")["reason"]  # fmt: skip
        alice.wait(lambda e: e["type"] == "recovery" and e["kind"] == "handover_accepted", 15)
        bob.wait_for_function("window.pnrConsole.yours === true", timeout=10_000)
        bob.keyboard.down("r")  # bob drives a little (the bridge holds control now)
        time.sleep(0.5)
        bob.keyboard.up("r")
        bob.click("#inbox button:text('Finished: success')")
        end, doc = time.monotonic() + 30, {}
        while time.monotonic() < end:
            doc = httpx.get(f"http://127.0.0.1:{api}/v1/recoveries/{rec}", headers=auth,
                            timeout=5).json()  # fmt: skip
            if doc["state"] not in ("running", "escalated", "pending"):
                break
            time.sleep(0.3)
        assert doc["state"] == "resolved_by_operator", doc
        assert doc["escalation"]["operator"] == "bob", doc["escalation"]
        alice.wait(lambda e: e["type"] == "handover_closed", 10)
        assert "handover_accepted" in bob.inner_text("#timeline")  # the stage timeline
    finally:
        if alice is not None:
            alice.close()
        if browser is not None:
            browser.close()
            pw.stop()
        for p in reversed(procs):
            stop(p)


def test_the_page_in_chromium_keyboard_then_webxr(console_stack, session, tmp_path):
    """Debian's chromium, headless: log in, see frames, drive with the keyboard; then an
    emulated Quest 3 (iwer): the tool follows the right controller while the grip is
    squeezed, and stays put when the grip is let go and the controller moves back."""
    from playwright.sync_api import sync_playwright

    exe = _chromium()
    port, episodes, _ = console_stack
    base = f"http://127.0.0.1:{port}"
    tool = ToolWatch(session)

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 820})
            page.add_init_script(path=str(IWER))
            page.add_init_script(
                "window.__xr = new IWER.XRDevice(IWER.metaQuest3);"
                "window.__xr.installRuntime({ forceInstall: true });"
            )
            _login(page, base)
            page.click("#start")
            page.wait_for_function("window.pnrConsole.holder === 'alice'", timeout=10_000)
            time.sleep(1.0)  # the bridge claims control
            start = tool()
            page.keyboard.down("w")
            time.sleep(1.2)
            page.keyboard.up("w")
            time.sleep(0.6)
            moved = tool() - start
            assert moved[0] > 0.05 and abs(moved[1]) < 0.03, moved  # W: ahead (+x base)
            shots = Path(SCREENSHOTS) if SCREENSHOTS else tmp_path
            shots.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(shots / "keyboard.png"))

            page.wait_for_function("!document.getElementById('enter-vr').disabled")
            page.click("#enter-vr")
            page.wait_for_function("window.pnrConsole.xr !== null", timeout=10_000)
            ctl = "window.__xr.controllers.right"
            page.evaluate(f"{ctl}.position.set(0.2, 1.2, -0.3)")
            time.sleep(0.5)
            page.evaluate(f"{ctl}.updateButtonValue('squeeze', 1)")
            time.sleep(0.3)
            before = tool()
            for i in range(1, 21):  # 10 cm ahead of the operator (-z) over 1 s
                page.evaluate(f"{ctl}.position.set(0.2, 1.2, {-0.3 - 0.005 * i})")
                time.sleep(0.05)
            time.sleep(0.6)
            followed = tool() - before
            assert followed[0] > 0.05 and abs(followed[2]) < 0.03, followed
            page.evaluate(f"{ctl}.updateButtonValue('squeeze', 0)")  # the clutch let go
            time.sleep(0.3)
            held = tool()
            for i in range(1, 11):
                page.evaluate(f"{ctl}.position.set(0.2, 1.2, {-0.4 + 0.01 * i})")
                time.sleep(0.05)
            time.sleep(0.5)
            assert np.linalg.norm(tool() - held) < 0.01  # re-centring moves nothing
            page.screenshot(path=str(shots / "webxr.png"))
            page.evaluate("window.pnrConsole.xr.end()")
            page.click("#stop-ok")
            page.wait_for_function("window.pnrConsole.holder === null", timeout=10_000)
        finally:
            browser.close()
            tool.close()
    end, files = time.monotonic() + 20, []
    while time.monotonic() < end and not files:
        files = [f for f in episodes.glob("*.mcap") if f.stat().st_size > 0]
        time.sleep(0.5)
    time.sleep(2.0)
    from recorder.mcap_io import read_metadata

    assert read_metadata(files[0])["episode"]["outcome"] == "success"

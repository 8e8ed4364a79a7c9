"""Camera rendering in worker processes: MuJoCo offscreen (EGL) -> JPEG -> Zenoh.

Rendering on software OpenGL holds the GIL for 5-10 ms a frame, which would jitter
the 50 Hz joint stream, so each camera stream renders in its own process (spawned,
never forked: Zenoh sessions do not survive fork). The physics process sends the
joint/object state of a sample time; the worker renders it, encodes JPEG and
publishes a foxglove.CompressedImage stamped with that sample time.
Shadows, reflections, skybox and multisampling are off (7x cheaper in software).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time

import numpy as np

STREAMS = {
    "gripper": ("gripper_cam",),
    "head": ("head_left", "head_right"),  # stitched side by side into one panorama
}
HEIGHT, WIDTH = 480, 640
NO_EFFECTS = ("mjRND_SHADOW", "mjRND_REFLECTION", "mjRND_SKYBOX")  # off: 7x cheaper


def render_jpeg(renderer, data, cams: tuple[str, ...], quality: int) -> bytes | None:
    """One stream's frame for `data`'s current kinematics: each camera rendered without
    shadows, reflections or skybox, stitched side by side, JPEG-encoded (None if the
    encoder refuses)."""
    import cv2
    import mujoco

    frames = []
    for cam in cams:
        renderer.update_scene(data, cam)
        for f in NO_EFFECTS:
            renderer.scene.flags[getattr(mujoco.mjtRndFlag, f)] = 0
        frames.append(renderer.render())
    img = frames[0] if len(frames) == 1 else np.hstack(frames)
    ok, buf = cv2.imencode(".jpg", img[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
    return buf.tobytes() if ok else None


def _worker(
    conn, parent: int, stream: str, xml: str, endpoint_cfg: dict, key: str, quality: int
) -> None:
    from services.fabric.cli import die_outright_with, exit_within

    die_outright_with(parent)  # a start-up killed with the robot must not outlive it
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.nice(10)  # the physics/publishing process must win the CPU over rendering
    import mujoco

    from schemas import CompressedImage
    from services.fabric import TypedPublisher, ZenohSettings, open_session

    session = open_session(ZenohSettings(**endpoint_cfg))
    import zenoh

    pub = TypedPublisher(session, key, CompressedImage, priority=zenoh.Priority.DATA_LOW)
    cams = STREAMS[stream]

    def build(xml_text: str):
        model = mujoco.MjModel.from_xml_string(xml_text)
        data = mujoco.MjData(model)
        renderer = mujoco.Renderer(model, HEIGHT, WIDTH)
        return model, data, renderer

    model, data, renderer = build(xml)
    conn.send(("ready",))
    try:
        while True:
            msg = conn.recv()
            if msg[0] == "stop":
                break
            if msg[0] == "load":
                renderer.close()
                model, data, renderer = build(msg[1])
                conn.send(("loaded",))
                continue
            _, stamp_ns, qpos = msg
            data.qpos[:] = qpos
            mujoco.mj_kinematics(model, data)
            mujoco.mj_camlight(model, data)
            jpeg = render_jpeg(renderer, data, cams, quality)
            if jpeg is not None:
                pub.put(CompressedImage.make(stamp_ns, f"{stream}_camera", jpeg))
            conn.send(("done", stamp_ns))
    except (EOFError, KeyboardInterrupt):  # EOF: the physics process is gone
        pass
    finally:
        # nothing to save: a Zenoh close that hangs (the router going at the same moment,
        # as when the command that started the stack is killed) must not keep this alive
        exit_within(5.0)
        pub.close()
        renderer.close()
        session.close()


class CameraWorker:
    """One camera stream's render process, with up to MAX_IN_FLIGHT frames queued.

    A short queue absorbs a slow frame (CPU contention) without skipping; a frame
    that would exceed it is skipped and counted, so the sim never falls behind.
    """

    MAX_IN_FLIGHT = 3

    def __init__(self, stream: str, xml: str, zenoh_cfg: dict, key: str, quality: int = 85):
        ctx = mp.get_context("spawn")
        self.stream = stream
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(
            target=_worker,
            args=(child, os.getpid(), stream, xml, zenoh_cfg, key, quality),
            name=f"render-{stream}",
            daemon=True,
        )
        self.proc.start()
        self.in_flight = 0
        self.rendered = 0
        self.skipped = 0
        if not self.conn.poll(60):
            raise RuntimeError(f"camera worker {stream} did not start")
        self.conn.recv()

    def poll(self) -> None:
        while self.in_flight and self.conn.poll():
            if self.conn.recv()[0] == "done":
                self.in_flight -= 1
                self.rendered += 1

    def submit(self, stamp_ns: int, qpos: np.ndarray) -> bool:
        """Queue a frame; False (and counted) if the queue is full."""
        self.poll()
        if self.in_flight >= self.MAX_IN_FLIGHT:
            self.skipped += 1
            return False
        self.conn.send(("render", stamp_ns, qpos))
        self.in_flight += 1
        return True

    def wait(self, timeout: float = 10.0) -> None:
        """Block until every queued frame is published (lockstep)."""
        end = time.monotonic() + timeout
        while self.in_flight and self.conn.poll(max(0.0, end - time.monotonic())):
            self.poll()

    def load(self, xml: str) -> None:
        self.wait()
        self.conn.send(("load", xml))
        if self.conn.poll(60):
            self.conn.recv()

    def close(self) -> None:
        try:
            self.conn.send(("stop",))
        except (BrokenPipeError, OSError):
            pass
        self.proc.join(timeout=5)
        if self.proc.is_alive():
            self.proc.kill()

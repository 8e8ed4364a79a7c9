"""The policy server: `policy/{rid}/run` starts or stops a checkpoint on a robot.

One server drives any number of robots, one RobotRunner each; checkpoints are
loaded once and shared. PolicyStatus goes out per robot every status period.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path

from schemas import PolicyAction, PolicyRunReply, PolicyRunRequest, PolicyState, keys
from services.fabric import TypedQueryable, declare_alive, open_session
from services.policy_server import gc_pauses
from services.policy_server.checkpoint import CheckpointError, LoadedPolicy, stamp, warm_imports
from services.policy_server.runner import RobotRunner
from services.policy_server.settings import PolicyServerSettings

log = logging.getLogger(__name__)


class PolicyServer:
    def __init__(self, settings: PolicyServerSettings):
        import torch

        torch.set_num_threads(settings.torch_threads)
        warm_imports()  # before it is alive: its first start only loads the checkpoint
        gc_pauses.freeze()  # the imports' objects: a full collection of them stalls 0.3 s
        self.gc_watch = gc_pauses.PauseWatch()
        self.s = settings
        self.session = open_session(settings.zenoh)
        self.token = declare_alive(self.session, "policy_server", settings.server_id)
        self.policies: dict[Path, LoadedPolicy] = {}
        self.runners: dict[str, RobotRunner] = {}
        self._lock = threading.Lock()
        self.stop_event = threading.Event()
        self.q_run = TypedQueryable(
            self.session, keys.POLICY_RUN_ALL, PolicyRunRequest, self.handle
        )

    def load(self, checkpoint: str) -> LoadedPolicy:
        """The checkpoint, loaded once per content: a folder whose files changed since
        (a rollout moved a new model onto it) is loaded again."""
        path = Path(checkpoint).resolve()
        roots = [Path(r).resolve() for r in self.s.checkpoint_roots]
        if not any(path.is_relative_to(r) for r in roots):
            raise CheckpointError(
                f"{path} is outside the checkpoint roots ({', '.join(map(str, roots))}; "
                "PNR_POLICY_CHECKPOINT_ROOTS)"
            )
        if not path.is_dir():
            raise CheckpointError(f"no checkpoint folder at {path}")
        cached = self.policies.get(path)
        if cached is None or cached.stamp != stamp(path):
            self.policies[path] = LoadedPolicy(path, self.s.device, self.s.wrench_input)
            gc_pauses.freeze()  # the model's objects, likewise
            log.info("loaded %s (sha256 %s)", path, self.policies[path].sha256[:12])
            if self.s.wrench_input != "live":
                log.warning(
                    "%s reads its training data's mean wrench, not the robot's "
                    "(wrench_input=%s: an ablation)",
                    path,
                    self.s.wrench_input,
                )
        return self.policies[path]

    def handle(self, req: PolicyRunRequest) -> PolicyRunReply:
        rid = keys.check_id(req.robot_id)
        with self._lock:
            old = self.runners.pop(rid, None)
            if old is not None:
                old.stop()
            if req.action == PolicyAction.STOP:
                return PolicyRunReply(ok=True, state=PolicyState.STOPPED)
            if not req.checkpoint:
                return PolicyRunReply(
                    ok=False, state=PolicyState.IDLE, reason="no checkpoint given"
                )
            try:
                policy = self.load(req.checkpoint)
            except CheckpointError as err:
                return PolicyRunReply(ok=False, state=PolicyState.ERROR, reason=str(err))
            self.runners[rid] = RobotRunner(self.session, rid, policy, self.s, req.lockstep)
            return PolicyRunReply(
                ok=True, state=PolicyState.RUNNING, checkpoint_sha256=policy.sha256
            )

    def run(self) -> None:
        print(f"policy_server {self.s.server_id} ready", flush=True)
        while not self.stop_event.wait(self.s.status_period_s):
            with self._lock:
                runners = list(self.runners.values())
            for r in runners:
                r.publish_status()

    def close(self) -> None:
        self.stop_event.set()
        with self._lock:
            for r in self.runners.values():
                r.stop()
            self.runners.clear()
        self.q_run.close()
        self.token.undeclare()
        self.session.close()

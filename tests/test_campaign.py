"""trainer/campaign.sh's order and resumption, with a stub in place of ./pnr.

The campaign costs about 31 h of this machine across many sessions; what a rerun does
after an interruption decides whether a session's work is kept. The stub logs each call
and leaves behind what the real step would (folders, a step file, an eval JSON), so the
script's own logic runs as it is.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

from tests.conftest import ROOT

STUB = r"""#!/usr/bin/env bash
shift  # py
all="$*"; echo "OMP=${OMP_NUM_THREADS:-} ${all//$'\n'/ }" >> calls.log  # a call a line
[[ $1 == -c && $2 == *json.load* ]] && PYTHONPATH=$REPO exec "$PYTHON" "$@"  # the real readers
arg() {  # the value of option $1 in the rest
  local k=$1; shift
  while [[ $# -gt 0 ]]; do [[ $1 == "$k" ]] && { echo "$2"; return; }; shift; done
}
case "$1 $2 $3" in
  "-m recorder collect"|"-m recorder convert"|"-m recorder relayout")
    mkdir -p "$(arg --out "$@")";;
  "-m trainer train")  # a checkpoint every --save-freq steps and at the end, as lerobot
    out=$(arg --out "$@"); steps=$(arg --steps "$@"); every=$(arg --save-freq "$@")
    for ((s = every; s < steps + every; s += every)); do
      ((s > steps)) && s=$steps; mkdir -p "$out/checkpoints/$(printf '%06d' "$s")"
    done
    ln -sfn "$(printf '%06d' "$steps")" "$out/checkpoints/last"; echo "$steps" > "$out/step"
    parent=$(arg --init-from "$@")  # the record's parentage: the parent's total steps
    if [[ -n $parent ]]; then PYTHONPATH=$REPO "$PYTHON" -c "import json, sys; \
      from trainer.train import chain_steps; r = json.load(open(sys.argv[1])); \
      json.dump({'init_from': {'step': chain_steps(r)}}, open(sys.argv[2], 'w'))" \
      "$parent/pnr_train.json" "$out/pnr_train.json"; fi;;
  "-m trainer eval") echo '{}' > "$(arg --out "$@")";;
  "-m trainer table") echo table > "$(arg --out "$@")";;
  "-m trainer flywheel") ;;
  *) [[ -f $3/step ]] && cat "$3/step" || echo 0;;  # step_of: python -c CODE RUN
esac
"""
ENV = {"EPISODES": "4", "CHUNK": "2", "STEPS": "1000", "MILESTONES": "500", "TRIALS": "3"}


def _campaign(root) -> list[str]:
    """Run the campaign in `root`; the calls it made to ./pnr this time."""
    log = root / "calls.log"
    before = log.read_text().splitlines() if log.exists() else []
    proc = subprocess.run(
        ["bash", "trainer/campaign.sh"],
        cwd=root,
        env={**os.environ, **ENV, "REPO": str(ROOT), "PYTHON": sys.executable},
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return log.read_text().splitlines()[len(before) :]


def _setup(tmp_path):
    (tmp_path / "trainer").mkdir()
    shutil.copy(ROOT / "trainer" / "campaign.sh", tmp_path / "trainer" / "campaign.sh")
    (tmp_path / "pnr").write_text(STUB)
    (tmp_path / "pnr").chmod(0o755)
    return tmp_path


def _work(calls: list[str]) -> list[str]:
    """The calls that do work (not the step queries)."""
    return [c for c in calls if " -c " not in c]


def test_the_campaign_runs_in_order_and_a_rerun_does_nothing_again(tmp_path):
    root = _setup(tmp_path)
    calls = _work(_campaign(root))
    kinds = [c.split()[2] + " " + c.split()[3] for c in calls]
    assert kinds[:4] == ["recorder collect", "recorder collect", "recorder convert",
                         "recorder relayout"]  # fmt: skip
    train = [c for c in calls if "trainer train" in c]
    assert len(train) == 4 and all(c.startswith("OMP=1 ") for c in train)  # side by side
    assert sorted("--resume" in c for c in train) == [False, False, True, True]
    assert all("--steps 500" in c for c in train if "--resume" not in c)
    evals = [c for c in calls if "trainer eval" in c]
    assert len(evals) == 4
    assert "checkpoints/000500/pretrained_model" in evals[0] and "evals_500" in evals[0]
    assert all("checkpoints/001000/pretrained_model" in c for c in evals[1:])
    press = [c for c in evals if "--from-stage press" in c]
    assert len(press) == 2 and all("--max-sim-s 30" in c for c in press)
    assert calls.index(evals[0]) < min(calls.index(c) for c in train if "--resume" in c)
    assert "trainer flywheel" in calls[-1] and "001000" in calls[-1]

    again = _work(_campaign(root))
    assert not [c for c in again if "collect" in c or "convert" in c or "relayout" in c]
    assert not [c for c in again if "trainer train" in c or "trainer eval" in c]
    for variant in ("ftact", "act"):  # the newest, every 1000th and the milestone's stay
        kept = sorted(p.name for p in (root / "runs/campaign" / variant / "checkpoints").iterdir())
        assert kept == ["000500", "001000", "last"], kept


def test_a_campaign_stopped_after_the_milestone_resumes_the_training(tmp_path):
    root = _setup(tmp_path)
    _campaign(root)
    for variant in ("ftact", "act"):  # as if killed just after the milestone's evaluation
        (root / "runs/campaign" / variant / "step").write_text("500\n")
    for name in ("from_press", "trained", "untrained"):
        (root / "runs/campaign/evals" / f"{name}.json").unlink()
    calls = _work(_campaign(root))
    train = [c for c in calls if "trainer train" in c]
    assert len(train) == 2 and all("--resume" in c and "--steps 1000" in c for c in train)
    evals = [c for c in calls if "trainer eval" in c]
    assert len(evals) == 3 and not [c for c in evals if "evals_500" in c]  # kept


def test_a_new_machine_goes_on_from_the_shipped_models_on_scenes_they_never_saw(tmp_path):
    """A new machine has no runs/ or data/: what the repository ships (models/) carries the
    campaign on, each policy from its shipped model, on the seeds after its record's."""
    import json

    root = _setup(tmp_path)
    for variant in ("ftact", "act"):
        shipped = root / "models" / variant
        shipped.mkdir(parents=True)
        (shipped / "config.json").write_text("{}")
        # 300 steps of its own after a parent's 100: STEPS and MILESTONES count all 400
        record = {"step": 300, "init_from": {"step": 100}, "scenarios": {"trained": [*range(80)]}}
        (shipped / "pnr_train.json").write_text(json.dumps(record))
    calls = _work(_campaign(root))
    collect = [c for c in calls if "recorder collect" in c]
    assert sorted(c.split("--seed ")[1].split()[0] for c in collect) == ["80", "82"]
    starts = [c for c in calls if "trainer train" in c and "--resume" not in c]
    assert len(starts) == 2
    assert {c.split("--init-from ")[1].split()[0] for c in starts} == {"models/ftact", "models/act"}
    assert all("--steps 100" in c for c in starts)  # to the chain's 500
    evals = [c for c in calls if "trainer eval" in c]
    assert "evals_500" in evals[0] and "checkpoints/000100/pretrained_model" in evals[0]
    assert all("checkpoints/000600/pretrained_model" in c for c in evals[1:])  # the chain's 1000
    assert "checkpoints/000600/pretrained_model" in calls[-1]  # the flywheel
    assert (root / "runs/campaign/first_seed").read_text().strip() == "80"

    # the session's end ships its models; a rerun on the same disk keeps its own seeds,
    # and its steps still count from the parent its runs started from, not the new export
    record.update(step=600, init_from={"step": 400}, scenarios={"trained": list(range(84))})
    (root / "models/ftact/pnr_train.json").write_text(json.dumps(record))
    assert not [c for c in _work(_campaign(root)) if "collect" in c or "trainer train" in c]

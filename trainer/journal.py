"""Finished trials of an evaluation, one JSON line each, written as they finish.

A 50-trial evaluation takes about half an hour on a 2-core machine; a Ctrl-C, a SIGTERM or
a crash should cost the trial that was running, not the ones already judged. A trial's
outcome depends only on its seed, so trials kept from an earlier run are the same
results a single uninterrupted run would have produced. The first line records what
makes trials comparable (checkpoint, split, time limit); a resume under other conditions
is refused rather than mixed in.
"""

from __future__ import annotations

import json
import os
from pathlib import Path


class JournalError(ValueError):
    """The journal cannot be used as asked (exists without --resume, other conditions)."""


def journal_path(out: Path) -> Path:
    return out.with_name(out.name + ".partial.jsonl")


def trials_in(result: Path, conditions: dict) -> dict[int, dict]:
    """The trials of a finished evaluation JSON, by seed, if it ran under these conditions
    (a resumed --compare keeps the first checkpoint's evaluation that did finish)."""
    if not result.is_file():
        return {}
    prev = json.loads(result.read_text())
    if any(prev.get(k) != v for k, v in conditions.items()):
        return {}
    return {int(t["seed"]): t for t in prev["trials"]}


class TrialJournal:
    def __init__(self, path: Path, conditions: dict):
        self.path = path
        self.conditions = conditions
        self._file = None

    def open(self, resume: bool) -> dict[int, dict]:
        """Start the journal, or with resume read it back: finished trials by seed."""
        done: dict[int, dict] = {}
        if self.path.exists():
            header, done = self._read()
            if not resume:
                raise JournalError(
                    f"{self.path} holds {len(done)} finished trials of an interrupted "
                    "evaluation: pass --resume to keep them, or delete it"
                )
            if header != self.conditions:
                raise JournalError(
                    f"{self.path} was written for {header}, not {self.conditions}: "
                    "delete it or evaluate under the same conditions"
                )
            self._rewrite(done)  # drops a line half-written by a crash
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._rewrite({})
        self._file = self.path.open("a")
        return done

    def add(self, trial: dict) -> None:
        self._file.write(json.dumps(trial) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def finish(self) -> None:
        """The evaluation's JSON is written: the journal has done its job."""
        self.close()
        self.path.unlink(missing_ok=True)

    def _read(self) -> tuple[dict, dict[int, dict]]:
        lines = self.path.read_text().splitlines()
        try:
            header = json.loads(lines[0])["conditions"]
        except (IndexError, KeyError, TypeError, json.JSONDecodeError) as err:
            raise JournalError(f"{self.path} is not a trial journal ({err}): delete it") from None
        done = {}
        for line in lines[1:]:
            try:
                trial = json.loads(line)
            except json.JSONDecodeError:
                continue  # the last line, cut off mid-write
            done[int(trial["seed"])] = trial
        return header, done

    def _rewrite(self, done: dict[int, dict]) -> None:
        tmp = self.path.with_name(self.path.name + ".tmp")
        lines = [json.dumps({"conditions": self.conditions})]
        lines += [json.dumps(done[s]) for s in sorted(done)]
        tmp.write_text("\n".join(lines) + "\n")
        os.replace(tmp, self.path)


def run_evaluation(req, out: Path, resume: bool, on_start=None, on_trial=None) -> dict:
    """`trainer.evaluate.evaluate(req)` with each finished trial journalled next to `out`
    first, so a kill costs only the running trials; writes `out`, returns the result.
    on_start(kept) hears how many trials an earlier run left, on_trial(trial) each new one."""
    from trainer.evaluate import evaluate

    conditions = {
        "checkpoint": str(req.checkpoint.resolve()),
        "split": req.split,
        "max_sim_s": req.max_sim_s,
        "from_stage": req.from_stage,
        "variation": req.variation,
    }
    if req.wrench_input != "live":  # (journals from before the ablation have no such key)
        conditions["wrench_input"] = req.wrench_input
    journal = TrialJournal(journal_path(out), conditions)
    done = journal.open(resume)
    if resume:
        done = trials_in(out, conditions) | done
    if on_start:
        on_start(sum(s in done for s in range(req.seed, req.seed + req.trials)))

    def finished(trial: dict) -> None:
        journal.add(trial)
        if on_trial:
            on_trial(trial)

    try:
        result = evaluate(req, progress=finished, done=done)
    finally:
        journal.close()
    out.write_text(json.dumps(result, indent=2))
    journal.finish()
    return result

#!/usr/bin/env bash
# The issue-16/17 experiment end to end on one machine, resumable: run it again after any
# interruption (a kill, a reboot, a new session on the same disk) and it continues where
# it stopped, losing at most one episode, one checkpoint interval or one trial.
#
#   nice -n 19 trainer/campaign.sh            # everything, in order
#   EPISODES=100 STEPS=4000 MILESTONES=2000 trainer/campaign.sh  # a smaller run
#
# Across machines: runs/ and data/ are not in the repository, and a new machine has neither.
# What carries the campaign from one machine to the next is the model the repository ships
# (models/ftact, models/act; `trainer export`): a campaign with no runs of its own starts
# each policy from it (`trainer train --init-from`) and collects scenes it never saw, from
# the seed after the last one in its training record (runs/campaign/first_seed keeps the
# choice, so a rerun on the same disk resumes instead). INIT_FROM= (empty) starts from scratch.
# STEPS and MILESTONES count the chain's steps, every link's: a link from a model that
# trained 1,700 steps trains 8,300 of its own to reach STEPS=10000, and its evaluations
# are the chain's (runs/campaign/evals_6000 at 6,000 in all).
#
# Steps: collect EPISODES scripted episodes (trained split, store variation, seeds from
# FIRST_SEED, in chunks of CHUNK, each its own folder, COLLECTORS chunks at once; a half-done
# one resumes with the seeds it lacks);
# convert them to ftact and derive the act layout (recorder relayout); train FTACT and ACT
# (small preset, --resume) side by side, one thread each, so both reach each of MILESTONES
# together (the same machine time as one after the other, and a paired comparison at every
# milestone instead of none until both are done); at each milestone below STEPS, the paired
# evaluation from Press (runs/campaign/evals_STEP/); at STEPS the paired evaluations from
# Press (issue 16's first measurement) and of the whole PnR on trained and untrained
# bottles; then the tables; then the handover flywheel on the final FTACT (3 rounds).
# Logs: runs/campaign/*.log.
set -euo pipefail
cd "$(dirname "$0")/.."

EPISODES=${EPISODES:-400}
CHUNK=${CHUNK:-20}
COLLECTORS=${COLLECTORS:-2}
STEPS=${STEPS:-10000}  # the chain's, counting the links before this campaign's runs
MILESTONES=${MILESTONES:-6000}  # steps with a paired from-Press evaluation on the way to STEPS
# A checkpoint every 100 steps: 6-13 min of the two runs side by side (3.7-7.8 s a step,
# depending on the VM's day), the most a session's end loses; writing one takes 0.24 s.
# Each is about 180 MB with the optimizer, so a run keeps only its newest, every 1000th
# and the milestones' (prune_checkpoints).
SAVE_FREQ=${SAVE_FREQ:-100}
TRIALS=${TRIALS:-100}
FLYWHEEL_ROUNDS=${FLYWHEEL_ROUNDS:-3}
FLYWHEEL_RECOVERIES=${FLYWHEEL_RECOVERIES:-20}
FLYWHEEL_EVAL_TRIALS=${FLYWHEEL_EVAL_TRIALS:-50}
INIT_FROM=${INIT_FROM-models}  # folder of shipped models/{ftact,act} to start from
EP=data/campaign/episodes
LOG=runs/campaign
mkdir -p "$EP" "$LOG"
py() { ./pnr py "$@"; }
say() { echo "[campaign $(date -u +%H:%M:%S)] $*" | tee -a "$LOG/campaign.log"; }

next_seed() {  # the trained-split seed after every one the shipped FTACT learnt from (0: none)
    local rec=$INIT_FROM/ftact/pnr_train.json
    [[ -n $INIT_FROM && -f $rec ]] || { echo 0; return; }
    py -c "import json, sys; s = json.load(open(sys.argv[1])).get('scenarios', {}).get('trained', []); print(max(s) + 1 if s else 0)" "$rec"
}
[[ -f $LOG/first_seed ]] || echo "${FIRST_SEED:-$(next_seed)}" >"$LOG/first_seed"
FIRST_SEED=$(<"$LOG/first_seed")
LAST_SEED=$((FIRST_SEED + EPISODES))  # one past the last

chunk_dir() { printf '%s/chunk_%06d' "$EP" "$1"; }  # first seed: the chunk's folder
collect_chunk() {  # first seed: collect a chunk, or finish a half-done one
    local first=$1 dir n
    dir=$(chunk_dir "$first")
    [[ -f $dir/.done ]] && return 0
    n=$((LAST_SEED - first < CHUNK ? LAST_SEED - first : CHUNK))
    say "collect seeds $first..$((first + n - 1))"
    py -m recorder collect --episodes "$n" --seed "$first" --split trained --out "$dir" \
        --resume >>"$(printf '%s/collect_%06d.log' "$LOG" "$first")" 2>&1
    touch "$dir/.done"
}
# COLLECTORS chunks at once, each its own stack (its own router on a free port): a
# lockstep episode keeps about one core busy, so two use the machine's two.
running=0
for ((first = FIRST_SEED; first < LAST_SEED; first += CHUNK)); do
    collect_chunk "$first" &
    if ((++running >= COLLECTORS)); then
        wait -n
        running=$((running - 1))
    fi
done
wait  # (its own status is 0: a chunk that failed has no .done, checked here)
for ((first = FIRST_SEED; first < LAST_SEED; first += CHUNK)); do
    [[ -f $(chunk_dir "$first")/.done ]] && continue
    say "chunk $first is not complete (runs/campaign/collect_*.log): run the campaign again"
    exit 1
done

# `setsid` gives the campaign its own autogroup, and the scheduler shares the CPU equally
# between autogroups whatever the processes' nice (sched(7), "The autogroup feature"):
# at nice 19 the campaign still took half the machine from CI and benchmarks. Conversion
# and training have no wall-clock deadlines, so they run with the autogroup at nice 19 and
# yield to any other work; collection and the evaluations (lockstep, with wall-clock
# limits) keep nice 0.
autogroup_nice() { { echo "$1" >/proc/self/autogroup; } 2>/dev/null || true; }

ds=data/campaign/ds_ftact
autogroup_nice 19
if [[ ! -f $ds/.done ]]; then
    say "convert ftact"
    py -m recorder convert "$EP"/chunk_*/*.mcap --out "$ds" --layout ftact \
        --image-size 96x128 >>"$LOG/convert_ftact.log" 2>&1
    touch "$ds/.done"
fi
if [[ ! -f data/campaign/ds_act/.done ]]; then  # the same frames without the wrench
    say "relayout act"
    rm -rf data/campaign/ds_act
    py -m recorder relayout "$ds" --out data/campaign/ds_act --layout act >>"$LOG/convert_act.log" 2>&1
    touch data/campaign/ds_act/.done
fi
autogroup_nice 0

chain_base() {  # the chain's steps before this campaign's runs: their parent's total (0: none)
    local shipped=
    [[ -n $INIT_FROM && -f $INIT_FROM/ftact/config.json ]] && shipped=$INIT_FROM/ftact/pnr_train.json
    py -c "
import json, os, sys
run, shipped = sys.argv[1:]
if os.path.isfile(run):  # this campaign's run: what it started from (models/ moves on)
    print((json.load(open(run)).get('init_from') or {}).get('step', 0))
elif os.path.isfile(shipped):  # a new run starts from the shipped model: its steps and its parents'
    from trainer.train import chain_steps
    print(chain_steps(json.load(open(shipped))))
else:
    print(0)" runs/campaign/ftact/pnr_train.json "$shipped"
}
BASE=$(chain_base)
if ((BASE >= STEPS)); then
    say "the chain has trained $BASE steps, STEPS=$STEPS: nothing left to train"
    exit 1
fi
mine() { echo $(($1 - BASE)); }  # a chain step as this campaign's runs count it

step_of() {  # the step of a run's newest checkpoint (0: none yet)
    py -c "import sys; from pathlib import Path; from trainer.train import last_step; print(last_step(Path(sys.argv[1])))" "$1"
}
prune_checkpoints() {  # run folder: drop the checkpoints nothing will read again
    local dir newest step
    [[ -d $1/checkpoints ]] || return 0
    newest=$(basename "$(readlink "$1/checkpoints/last" || echo none)")
    for dir in "$1"/checkpoints/[0-9]*; do
        [[ -d $dir ]] || continue
        [[ $(basename "$dir") == "$newest" ]] && continue
        step=$((10#$(basename "$dir")))
        ((step % 1000 == 0)) && continue
        [[ " $(mine "$MILESTONES") $(mine "$STEPS") " == *" $step "* ]] && continue
        rm -rf "$dir"
    done
}
train_to() {  # variant, step: train the variant's run, or resume it, up to that step
    local variant=$1 steps=$2 out=runs/campaign/$1 done_steps start=()
    prune_checkpoints "$out"
    done_steps=$(step_of "$out")
    ((done_steps >= steps)) && return 0
    if ((done_steps == 0)); then
        rm -rf "$out"  # killed before its first checkpoint: nothing to resume
        if [[ -n $INIT_FROM && -f $INIT_FROM/$variant/config.json ]]; then
            start=(--init-from "$INIT_FROM/$variant")
            say "train $variant from $INIT_FROM/$variant (to step $steps)"
        else
            say "train $variant from scratch (to step $steps)"
        fi
    else
        start=(--resume)
        say "train $variant: resume at step $done_steps (to step $steps)"
    fi
    OMP_NUM_THREADS=1 py -m trainer train --dataset "data/campaign/ds_$variant" \
        --variant "$variant" --preset small --steps "$steps" --save-freq "$SAVE_FREQ" \
        --out "$out" "${start[@]}" >>"$LOG/train_$variant.log" 2>&1
}
# From Press a policy has 30 s of sim time after the handover: the demonstrations' press
# and place take 11-12 s (the whole task's 45 s is 2.4x its 19 s; this is 2.6x), and a
# policy that fails would otherwise hold each trial for 45 s.
FROM_PRESS=(--from-stage press --split trained --max-sim-s 30)
evaluate() {  # folder, name, the chain's step, then eval's own options
    local dir=$1 name=$2 step=$3 out=$1/$2.json
    shift 3
    [[ -f $out ]] && return 0
    mkdir -p "$dir"
    say "eval $name at step $step (the runs' $(mine "$step"))"
    local ck resume=()
    ck=checkpoints/$(printf '%06d' "$(mine "$step")")/pretrained_model
    [[ -f $out.partial.jsonl ]] && resume=(--resume)
    py -m trainer eval --checkpoint "runs/campaign/ftact/$ck" --compare "runs/campaign/act/$ck" \
        --trials "$TRIALS" --workers 2 --out "$out" "${resume[@]}" "$@" \
        >>"$LOG/eval_${name}_$step.log" 2>&1
}
for m in $MILESTONES $STEPS; do
    ((m > STEPS || m <= BASE)) && continue  # (a milestone an earlier link passed: no checkpoint)
    autogroup_nice 19
    train_to ftact "$(mine "$m")" &
    ft=$!
    train_to act "$(mine "$m")" &
    act=$!
    wait "$ft"
    wait "$act"
    autogroup_nice 0
    if ((m < STEPS)); then
        evaluate "runs/campaign/evals_$m" from_press "$m" "${FROM_PRESS[@]}"
        py -m trainer table --evals "runs/campaign/evals_$m" --out "runs/campaign/RESULTS_$m.md" \
            >>"$LOG/table.log" 2>&1 || say "the table at step $m failed (runs/campaign/table.log)"
    fi
done

EVALS=runs/campaign/evals
evaluate "$EVALS" from_press "$STEPS" "${FROM_PRESS[@]}"
evaluate "$EVALS" trained "$STEPS" --split trained
evaluate "$EVALS" untrained "$STEPS" --split untrained
say "table"
py -m trainer table --evals "$EVALS" --out runs/campaign/RESULTS.md >>"$LOG/table.log" 2>&1

# Issue 17's flywheel on the final FTACT: per round, recoveries through the supervisor on
# the flywheel's own scenes, the operator's interventions into a copy of the dataset, a
# fine-tune, an evaluation on the fixed evaluation seeds (resumable: the same command).
say "flywheel ($FLYWHEEL_ROUNDS rounds of $FLYWHEEL_RECOVERIES recoveries)"
py -m trainer flywheel --checkpoint "runs/campaign/ftact/checkpoints/$(printf '%06d' "$(mine "$STEPS")")/pretrained_model" \
    --dataset data/campaign/ds_ftact --out runs/campaign/flywheel --rounds "$FLYWHEEL_ROUNDS" \
    --recoveries "$FLYWHEEL_RECOVERIES" --eval-trials "$FLYWHEEL_EVAL_TRIALS" \
    >>"$LOG/flywheel.log" 2>&1
say "done"

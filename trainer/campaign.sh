#!/usr/bin/env bash
# The issue-16/17 experiment end to end on one machine, resumable: run it again after any
# interruption (a kill, a reboot, a new session on the same disk) and it continues where
# it stopped, losing at most one episode, one checkpoint interval or one trial.
#
#   nice -n 19 trainer/campaign.sh            # everything, in order
#   EPISODES=100 STEPS=4000 trainer/campaign.sh  # a smaller run
#
# Steps: collect EPISODES scripted episodes (trained split, store variation, seeds from 0,
# in chunks of CHUNK, each its own folder; a half-done one resumes with the seeds it lacks);
# convert them to ftact and derive the act layout (recorder relayout); train FTACT and ACT (small preset) with --resume; then the
# paired evaluations: from Press (issue 16's first measurement), whole PnR on trained and
# untrained bottles; then the tables. Logs: runs/campaign/*.log.
set -euo pipefail
cd "$(dirname "$0")/.."

EPISODES=${EPISODES:-400}
CHUNK=${CHUNK:-20}
STEPS=${STEPS:-10000}
SAVE_FREQ=${SAVE_FREQ:-500}  # about 30 min of fp32 training on 2 cores: what a kill loses
TRIALS=${TRIALS:-100}
EP=data/campaign/episodes
LOG=runs/campaign
mkdir -p "$EP" "$LOG"
py() { ./pnr py "$@"; }
say() { echo "[campaign $(date -u +%H:%M:%S)] $*" | tee -a "$LOG/campaign.log"; }

for ((first = 0; first < EPISODES; first += CHUNK)); do
    dir=$(printf '%s/chunk_%06d' "$EP" "$first")
    [[ -f $dir/.done ]] && continue
    n=$((EPISODES - first < CHUNK ? EPISODES - first : CHUNK))
    say "collect seeds $first..$((first + n - 1))"
    py -m recorder collect --episodes "$n" --seed "$first" --split trained --out "$dir" \
        --resume >>"$LOG/collect.log" 2>&1
    touch "$dir/.done"
done

ds=data/campaign/ds_ftact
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

step_of() {  # the step of a run's newest checkpoint (0: none yet)
    py -c "import sys; from pathlib import Path; from trainer.train import last_step; print(last_step(Path(sys.argv[1])))" "$1"
}
for variant in ftact act; do
    out=runs/campaign/$variant
    done_steps=$(step_of "$out")
    ((done_steps >= STEPS)) && continue
    resume=()
    if ((done_steps == 0)); then
        rm -rf "$out"  # killed before its first checkpoint: nothing to resume
        say "train $variant from scratch ($STEPS steps)"
    else
        resume=(--resume)
        say "train $variant: resume at step $done_steps"
    fi
    py -m trainer train --dataset "data/campaign/ds_$variant" --variant "$variant" \
        --preset small --steps "$STEPS" --save-freq "$SAVE_FREQ" --out "$out" "${resume[@]}" \
        >>"$LOG/train_$variant.log" 2>&1
done

FT=runs/campaign/ftact/checkpoints/last/pretrained_model
ACT=runs/campaign/act/checkpoints/last/pretrained_model
EVALS=runs/campaign/evals
mkdir -p "$EVALS"
evaluate() {  # name, then eval's own options
    local name=$1 out=$EVALS/$1.json
    shift
    [[ -f $out ]] && return 0
    say "eval $name"
    local resume=()
    [[ -f $out.partial.jsonl ]] && resume=(--resume)
    py -m trainer eval --checkpoint "$FT" --compare "$ACT" --trials "$TRIALS" --workers 2 \
        --out "$out" "${resume[@]}" "$@" >>"$LOG/eval_$name.log" 2>&1
}
evaluate from_press --from-stage press --split trained
evaluate trained --split trained
evaluate untrained --split untrained
say "table"
py -m trainer table --evals "$EVALS" --out runs/campaign/RESULTS.md >>"$LOG/table.log" 2>&1
say "done"

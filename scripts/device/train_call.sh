#!/usr/bin/env bash
# Device side of the study (docs/RESULTS.md, "To continue"): trains one task's methods, three seeds
# each, six processes on the card, then packs each run's work folder into its own tar under $OUT
# (a checkpoint is ~5.7 MB; a file over 16 MB does not come back), for evaluation on the CPU here.
#
# Usage, in the last wheel call (see split_wheels.sh):
#   bash .gpuN/unpack.sh && bash scripts/device/train_call.sh TASK METHODS SECONDS [study.py args]
# SECONDS bounds the training (study.py gets SIGTERM then: each train.py saves its checkpoint at the
# end of its iteration, and the packed work folder resumes from it); keep it ~90 s under the call's limit.
# Only the runs this call trained are packed: a warm machine keeps the work folders of its earlier
# calls, and a call brings back at most 8 files (2026-12-21: a second ramp_climb call packed the first
# call's six runs beside its own, and its last five tars stayed behind).
set -u
[ $# -ge 3 ] || { echo "usage: train_call.sh TASK METHODS SECONDS [more study.py args]" >&2; exit 2; }
[[ "$3" =~ ^[0-9]+$ ]] || { echo "SECONDS must be a whole number, got '$3'" >&2; exit 2; }
task=$1; methods=$2; limit=$3; shift 3
export PYTHONPATH=/tmp/site:$PWD MUJOCO_GL=disable PYTHONUNBUFFERED=1
out=${OUT:?OUT is not set: this runs on the device machine}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
start=$(date +%s)
marker=$(mktemp)  # the runs this call trained have a train.log newer than this
timeout -s TERM -k 60 "$limit" python scripts/study.py run --tasks "$task" --methods "$methods" --seeds 3 \
  --env-steps 9928704 --num-envs 4096 --device cuda --parallel 6 --stage train "$@" > "$out/study.log" 2>&1
echo "study.py exit $? after $(( $(date +%s) - start )) s"
for d in runs/study/"$task"/*/seed*; do
  [ -d "$d" ] && [ "$d/train.log" -nt "$marker" ] || continue
  last=$(ls -v "$d"/train/model_*.pt 2>/dev/null | tail -1)
  # shellcheck disable=SC2086  # the globs may match nothing; tar is told to skip what is not there
  tar czf "$out/$(echo "$d" | cut -d/ -f3-5 | tr / _).tgz" --ignore-failed-read "$d"/*.json "$d"/*.log \
    "$d"/train/config.json "$d"/train/events* $last 2>/dev/null
  echo "$d: ${last:+$(basename "$last")} after $(grep -c 'Learning iteration' "$d"/train.log 2>/dev/null || echo 0) iterations"
done
rm -f "$marker"
tail -n 5 "$out/study.log"

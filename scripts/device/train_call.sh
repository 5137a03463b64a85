#!/usr/bin/env bash
# Device side of the study (docs/RESULTS.md, "To continue"): trains one task's methods, three seeds
# each, six processes on the card, then packs each run's work folder into its own tar under $OUT
# (a checkpoint is ~5.7 MB; a file over 16 MB does not come back), for evaluation on the CPU here.
#
# TASK may be a comma-separated list (e.g. staircase,platform_beam with one method: six runs).
# Usage, in the last wheel call (see split_wheels.sh):
#   bash .gpuN/unpack.sh && bash scripts/device/train_call.sh TASK METHODS SECONDS [--sweep KEY=V1,V2,...] [study.py args]
# SECONDS bounds the call's study.py (SIGTERM then: each train.py saves its checkpoint at the end of
# its iteration, and the packed work folder resumes from it); keep it ~60 s under the call's limit.
# --sweep runs one study.py per value side by side, each with --set KEY=V, its own result folder
# results/TASK_<last part of KEY>V and work folder runs/study_<last part of KEY>V (the names the
# hopper's sweeps have), e.g. --sweep algo.alpha=0.5,1.0 → results/ramp_climb_alpha0.5, ...
# `--stage all` among the study.py args evaluates on the card too (play.py, every condition): the
# result files the call wrote come back in one results_TASK.tgz (untar it in the project root), and
# the work folders carry play.py's outputs, so a call cut off mid-evaluation is finished here.
# A run cut off by SECONDS resumes in the next call on the same warm machine (study.py skips what is
# done): that call packs it too — its train_resumed.log is the new one — with resumes.txt beside it.
# `--work runs/study_X` among the study.py args (e.g. a 3x budget's own folder) is the folder packed from,
# its tars named X_TASK_METHOD_seedN.tgz.
# Only the runs this call trained are packed: a warm machine keeps the work folders of its earlier
# calls, and a call brings back at most 8 files (2026-12-21: a second ramp_climb call packed the first
# call's six runs beside its own, and its last five tars stayed behind): keep to six runs a call
# (six tars, study.log and results_TASK.tgz).
set -u
[ $# -ge 3 ] || { echo "usage: train_call.sh TASK METHODS SECONDS [--sweep KEY=V1,V2,...] [more study.py args]" >&2; exit 2; }
[[ "$3" =~ ^[0-9]+$ ]] || { echo "SECONDS must be a whole number, got '$3'" >&2; exit 2; }
task=$1; methods=$2; limit=$3; shift 3
key=""; values=(); args=()
while [ $# -gt 0 ]; do
  if [ "$1" = "--sweep" ]; then
    [[ "${2:-}" =~ ^([A-Za-z_][A-Za-z0-9_.]*)=([^=]+)$ ]] || {
      echo "--sweep wants KEY=V1,V2,... (e.g. algo.alpha=0.5,1.0), got '${2:-}'" >&2; exit 2; }
    key=${BASH_REMATCH[1]}; IFS=, read -ra values <<< "${BASH_REMATCH[2]}"; shift 2
  else
    args+=("$1"); shift
  fi
done
export PYTHONPATH=/tmp/site:$PWD MUJOCO_GL=disable PYTHONUNBUFFERED=1
out=${OUT:?OUT is not set: this runs on the device machine}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
start=$(date +%s)
marker=$(mktemp)  # the runs this call trained have a train.log (resumed: train_resumed.log) newer than this
logs=$(mktemp -d)
common=(--tasks "$task" --methods "$methods" --seeds 3 --env-steps 9928704 --num-envs 4096 --device cuda --stage train)
works=()
if [ -z "$key" ]; then
  works=(runs/study)
  for i in "${!args[@]}"; do [ "${args[$i]}" = "--work" ] && works=("${args[$((i + 1))]:-runs/study}"); done
  timeout -s TERM -k 60 "$limit" python scripts/study.py run "${common[@]}" --parallel 6 "${args[@]}" > "$logs/study.log" 2>&1
  echo "study.py exit $? after $(( $(date +%s) - start )) s"
else
  n_methods=$(tr , '\n' <<< "$methods" | grep -c .)
  for v in "${values[@]}"; do
    tag=${key##*.}$v
    works+=("runs/study_$tag")
    timeout -s TERM -k 60 "$limit" python scripts/study.py run "${common[@]}" --parallel $(( 3 * n_methods )) \
      --set "$key=$v" --results "results/${task}_$tag" --work "runs/study_$tag" "${args[@]}" > "$logs/study_$tag.log" 2>&1 &
  done
  wait
  echo "study.py (${#values[@]} sweep values) done after $(( $(date +%s) - start )) s"
fi
for w in "${works[@]}"; do
  prefix=${w#runs/study}; prefix=${prefix#_}
  for d in $(for t in ${task//,/ }; do echo "$w/$t"/*/seed*; done); do
    [ -d "$d" ] && { [ "$d/train.log" -nt "$marker" ] || [ "$d/train_resumed.log" -nt "$marker" ]; } || continue
    last=$(ls -v "$d"/train/model_*.pt 2>/dev/null | tail -1)
    name=$(echo "$d" | cut -d/ -f3-5 | tr / _)
    # shellcheck disable=SC2086  # the globs may match nothing; tar is told to skip what is not there
    tar czf "$out/${prefix:+${prefix}_}$name.tgz" --ignore-failed-read "$d"/*.json "$d"/*.log \
      "$d"/resumes.txt "$d"/train/config.json "$d"/train/events* $last "$d"/eval 2>/dev/null
    echo "$d: ${last:+$(basename "$last")} after $(cat "$d"/train*.log 2>/dev/null | grep -c 'Learning iteration') iterations"
  done
done
written=$(mktemp)
[ -d results ] && find results -type f -newer "$marker" > "$written"
if [ -s "$written" ]; then
  tar czf "$out/results_${task//,/_}.tgz" -T "$written"
  echo "results_${task//,/_}.tgz: $(wc -l < "$written") result files"
fi
rm -f "$marker" "$written"
for f in "$logs"/*.log; do  # one study.log (a sweep's logs one after another): the files back are few
  { [ -z "$key" ] || echo "== $(basename "$f")"; cat "$f"; } >> "$out/study.log"
  echo "== $(basename "$f")"; tail -n 5 "$f"
done
rm -rf "$logs"

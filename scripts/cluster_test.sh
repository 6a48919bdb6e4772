#!/usr/bin/env bash
# `make test-slurm` / `make test-ray` / `make test-devices`: the demo dataset augmented once in one
# process (the reference) and once spread over 4 shards, then merged; the two outputs must hold the
# same files byte for byte (timing.json, the one record of wall times, aside). Prints both wall times.
#   slurm    the array script of `ropa slurm --submit` on the local Slurm cluster (scripts/slurm_local.sh);
#            one array task is killed mid-episode and requeued (`scontrol requeue`, what preemption does)
#   ray      scripts/ray_augment.py on a local Ray (num_cpus = 2); shard 2's first attempt is killed
#   devices  `ropa augment --devices 0,1` (two shard processes, then the merge; no GPU needed)
# Everything is written under out/cluster-test/ (ropa's own scratch directory, replaced each run).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
MODE=${1:?usage: scripts/cluster_test.sh slurm|ray|devices}
ROPA=${ROPA:-$ROOT/target/release/ropa}
T=$ROOT/out/cluster-test
SHARDS=4
export OMP_NUM_THREADS=1

mkdir -p "$T"
touch "$T/.ropa-cluster-test"
# the dataset and config (generated: the same bytes every time)
if [ ! -f "$T/data/task.toml" ]; then "$ROPA" demo-data --out "$T/data" --force >/dev/null; fi
sed -e "s#\"\.\./out/demo\"#\"$T/data\"#" -e "s#\"\.\./#\"$ROOT/#g" configs/demo.toml > "$T/task.toml"

# only ropa's outputs under this scratch directory are removed
clean() { for d in "$@"; do case "$d" in "$T"/*) rm -rf "$d" ;; *) echo "refusing to remove $d" >&2; exit 1 ;; esac; done; }

REF=$T/single
if [ ! -f "$REF/manifest.json" ] || [ "$(cat "$T/single.key" 2>/dev/null)" != "$(sha256sum "$ROPA" "$T/task.toml" | sha256sum)" ]; then
  clean "$REF"
  t0=$(date +%s.%N)
  "$ROPA" augment --config "$T/task.toml" --out "$REF" --no-progress > "$T/single.log"
  t1=$(date +%s.%N)
  echo "$(python3 -c "print(round($t1 - $t0, 1))")" > "$T/single.wall"
  sha256sum "$ROPA" "$T/task.toml" | sha256sum > "$T/single.key"
fi
echo "single run: $(cat "$T/single.wall") s wall ($(python3 -c 'import json,sys; print(len(json.load(open(sys.argv[1]))["episodes"]))' "$REF/manifest.json") episodes)"

OUT=$T/$MODE
clean "$OUT" "$OUT.shards" "$OUT.slurm"
t0=$(date +%s.%N)
case "$MODE" in
  slurm)
    bash scripts/slurm_local.sh
    "$ROPA" slurm --config "$T/task.toml" --out "$OUT" --shards $SHARDS --gpus-per-task 0 --cpus-per-task 1 \
      --time 01:00:00 --submit | tee "$T/slurm-submit.log"
    ids=$(grep -o 'array job [0-9]*, merge job [0-9]*' "$T/slurm-submit.log")
    array=$(echo "$ids" | awk '{print $3}' | tr -d ,)
    merge=$(echo "$ids" | awk '{print $6}')
    # kill one array task mid-episode and requeue it: the first task seen writing an episode
    victim=""
    for _ in $(seq 1 1200); do
      for i in $(seq 0 $((SHARDS - 1))); do
        # a file of its first episode exists (ropa's hidden temporary while it is being written)
        if ls -A "$OUT.shards/shard-$i/augmented/" 2>/dev/null | grep -q .; then victim=$i; break 2; fi
      done
      sleep 0.1
    done
    [ -n "$victim" ] || { echo "error: no array task started writing" >&2; exit 1; }
    echo "requeueing array task ${array}_$victim while it writes"
    scontrol requeue "${array}_$victim"
    # wait for the merge job to finish
    for _ in $(seq 1 3600); do
      squeue -h -j "$merge" 2>/dev/null | grep -q . || break
      sleep 1
    done
    state=$(scontrol show job "$merge" 2>/dev/null | grep -o 'JobState=[A-Z_]*' || echo "JobState=gone")
    echo "merge job $merge: $state"
    restarts=$(grep -c "restart [1-9]" "$OUT.slurm/logs/augment-${array}_$victim.out" || true)
    echo "array task $victim ran $((restarts + 1)) time(s) (log $OUT.slurm/logs/augment-${array}_$victim.out)"
    [ "$restarts" -ge 1 ] || { echo "error: the requeued task did not run again" >&2; exit 1; }
    # killed mid-episode: the run after the requeue had that episode still to do
    sed -n '/restart 1/,$p' "$OUT.slurm/logs/augment-${array}_$victim.out" | grep -q "^augmented [1-9]" \
      || { echo "error: task $victim had finished before the requeue killed it" >&2; exit 1; }
    ;;
  ray)
    RAY_VENV=${RAY_VENV:?set by make test-ray}
    "$RAY_VENV/bin/python" scripts/ray_augment.py --config "$T/task.toml" --out "$OUT" --shards $SHARDS \
      --gpus-per-shard 0 --cpus-per-shard 1 --num-cpus 2 --ropa "$ROPA" --fail-once 2
    [ -f "$OUT.shards/.ray-failed-once-2" ] || { echo "error: shard 2 was not failed on purpose" >&2; exit 1; }
    # killed mid-episode: the retry had that episode still to do
    awk '/^== /{n++} n>=2' "$OUT.shards/shard-2.log" | grep -q "^augmented [1-9]" \
      || { echo "error: shard 2 had finished before it was killed" >&2; exit 1; }
    ;;
  devices)
    SHARDS=2
    "$ROPA" augment --config "$T/task.toml" --out "$OUT" --devices 0,1 --no-progress
    ;;
  *) echo "unknown mode $MODE" >&2; exit 2 ;;
esac
t1=$(date +%s.%N)
echo "$MODE: $(python3 -c "print(round($t1 - $t0, 1))") s wall for $SHARDS shards and the merge"
[ -f "$OUT/manifest.json" ] || { echo "error: $OUT/manifest.json was not written" >&2; exit 1; }
if diff -r -x timing.json "$REF" "$OUT" > "$T/$MODE.diff"; then
  echo "$MODE: merged output is byte-identical to the single run ($(find "$OUT" -type f | wc -l) files)"
else
  echo "error: $MODE output differs from the single run:" >&2; head -20 "$T/$MODE.diff" >&2; exit 1
fi

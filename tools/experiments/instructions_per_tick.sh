#!/bin/bash
# Instructions per tick of the closed-loop simulator and of the stepped replay at two commits,
# counted by valgrind (deterministic, unlike timings on a shared VM):
#
#     tools/experiments/instructions_per_tick.sh REV_A REV_B [REPLAY_LOG]
#
# Each revision is checked out in a worktree under /tmp, its hot path compiled (make compile's
# tool), and run at 150 s and at 300 s of simulated (or replayed) time: the difference divided by
# the 15 000 ticks between them is the per-tick count, start-up excluded. REPLAY_LOG defaults to
# out/endurance/can.log (`powerctl sim endurance --out out/endurance`). Takes ~10 min.
# PYTHONHASHSEED is fixed; the counts still move by up to ~1 % between runs of the same commit
# (allocation addresses, GC timing), so compare repeated runs, not single ones.
set -euo pipefail
export PYTHONHASHSEED=0
repo=$(cd "$(dirname "$0")/../.." && pwd)
py="$repo/.venv/bin/python"
log=${3:-$repo/out/endurance/can.log}
[ -f "$log" ] || { echo "error: replay log $log not found (powerctl sim endurance --out out/endurance)" >&2; exit 2; }
command -v valgrind >/dev/null || { echo "error: valgrind is not installed" >&2; exit 2; }
count() {  # count REV JOB DURATION -> instructions
    local wt=$1 job=$2 d=$3 out args
    out=$(mktemp)
    if [ "$job" = sim ]; then
        args=(sim endurance --config "$wt/config/et17.toml" --duration "$d" --no-plots --quiet --out "$out.d")
    else
        args=(replay "$log" --config "$wt/config/et17.toml" --duration "$d" --out "$out.log")
    fi
    (cd /tmp && PYTHONPATH="$wt" valgrind --tool=cachegrind --cache-sim=no --cachegrind-out-file=/dev/null \
        "$py" -m controller.cli "${args[@]}" >"$out" 2>&1)
    grep "I *refs" "$out" | tr -d ',' | awk '{print $NF}'
}
for rev in "$1" "$2"; do
    wt=$(mktemp -d /tmp/powerctl-ipt.XXXXXX)
    git -C "$repo" worktree add -q --detach "$wt" "$rev"
    (cd "$wt" && "$py" tools/compile_hot_path.py >/dev/null)
    for job in sim replay; do
        a=$(count "$wt" $job 150); b=$(count "$wt" $job 300)
        echo "$rev $job: $(( (b - a) / 15000 )) instructions per tick"
    done
    git -C "$repo" worktree remove --force "$wt"
done

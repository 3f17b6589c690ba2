#!/usr/bin/env bash
# usage: [TARGETS=rollout|td] train_ranks.sh GREVIT WORK_DIR MPIEXEC NPFLAG LAUNCHER_FLAGS...
# Data-parallel grevit train on 2 ranks: two runs of the same settings write the same model and log
# (but the time column); a run whose rank 1 is killed fails, names the lost rank, and --resume from
# its last checkpoint ends with the uninterrupted run's model; a resume with another number of
# ranks is refused by name.
set -uo pipefail
grevit=$(realpath "$1") work=$2 mpiexec=$3 npflag=$4
shift 4
flags=("$@")
np() { local n=$1; shift; "$mpiexec" "$npflag" "$n" "${flags[@]}" "$grevit" "$@"; }
rm -rf "$work" && mkdir -p "$work" && cd "$work" || exit 1
args=(train --bin 6,6,6 --features 8 --heads 2 --layers 1 --mlp 16 --actor-features 8 --targets "${TARGETS:-rollout}" --steps 480
      $([ "${TARGETS:-rollout}" = td ] && echo --return-weight 0.5)
      --envs 4 --batch 8 --warmup 60 --log-every 40 --validate-every 240 --validation-sequences 6
      --threads 1)
failed=0
fail() { echo "FAIL: $*"; failed=1; }
log_but_time() { cut -d, -f1-11,13 "$1/log.csv"; }

np 2 "${args[@]}" --checkpoint-every 120 --out a > a.txt 2>&1 || fail "the first run failed: $(tail -3 a.txt)"
np 2 "${args[@]}" --checkpoint-every 120 --out b > b.txt 2>&1 || fail "the second run failed: $(tail -3 b.txt)"
[ -f a/replay-480.rank1.bin ] || fail "rank 1 wrote no replay file: $(ls a)"
cmp -s a/model.safetensors b/model.safetensors || fail "two runs of 2 ranks wrote different models"
diff <(log_but_time a) <(log_but_time b) > /dev/null || fail "two runs of 2 ranks wrote different logs"
[ "$(log_but_time a | wc -l)" -eq 13 ] || fail "the log has $(log_but_time a | wc -l) lines, expected 13"
grep -q "^parallel: 2 rank(s)" a.txt || fail "no timing line: $(tail -2 a.txt)"

# Kill rank 1 once the checkpoint at step 240 is there.
np 2 "${args[@]}" --checkpoint-every 240 --out c > c.txt 2>&1 &
launcher=$!
# The ranks are the launcher's children, or its children's (a subshell runs the launcher).
descendants() { local c; for c in $(pgrep -P "$1"); do echo "$c"; descendants "$c"; done; }
# Poll often and freeze the job the moment the checkpoint is there: the tiny run's last 240 steps
# take well under a second, and a job that finished before rank 1 was found failed this test.
for _ in $(seq 1 12000); do
  [ -f c/checkpoint.safetensors ] && break
  kill -0 "$launcher" 2> /dev/null || break
  sleep 0.01
done
frozen=$(descendants "$launcher")
[ -n "$frozen" ] && kill -STOP $frozen 2> /dev/null
rank1=""
for child in $frozen; do
  tr '\0' '\n' < "/proc/$child/environ" 2>/dev/null | grep -qx "OMPI_COMM_WORLD_RANK=1\|PMIX_RANK=1" && rank1=$child
done
if [ -z "$rank1" ]; then
  [ -n "$frozen" ] && kill -CONT $frozen 2> /dev/null
  fail "no rank 1 process under the launcher $launcher"
  wait "$launcher"
else
  kill -9 "$rank1"
  kill -CONT $frozen 2> /dev/null
  if wait "$launcher"; then fail "the job with a killed rank exited 0"; fi
  grep -qi "signal 9\|killed" c.txt || fail "the launcher did not say a rank was killed: $(tail -5 c.txt)"
  np 2 "${args[@]}" --checkpoint-every 240 --out c --resume > c2.txt 2>&1 || fail "the resume failed: $(tail -3 c2.txt)"
  grep -q "resumed from" c2.txt || fail "the resume did not start from the checkpoint: $(head -3 c2.txt)"
  cmp -s a/model.safetensors c/model.safetensors || fail "the resumed run's model differs from the uninterrupted run's"
  diff <(log_but_time a) <(log_but_time c) > /dev/null || fail "the resumed run's log differs from the uninterrupted run's"
fi

# Another number of ranks is refused by name.
np 1 "${args[@]}" --out a --resume > r1.txt 2>&1 && fail "a resume on 1 rank of a 2-rank checkpoint was accepted"
grep -q "ranks = '2'" r1.txt || fail "the refusal on 1 rank does not name ranks: $(grep error r1.txt | head -2)"
np 4 "${args[@]}" --out a --resume > r4.txt 2>&1 && fail "a resume on 4 ranks of a 2-rank checkpoint was accepted"
grep -q "ranks = '2', this run has '4'" r4.txt || fail "the refusal on 4 ranks does not name ranks: $(grep error r4.txt | head -2)"
[ $failed -eq 0 ] && echo "ok: repeatable, resumable after a killed rank, other rank counts refused"
exit $failed

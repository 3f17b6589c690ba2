#!/usr/bin/env bash
# Reruns the cheap results tables (scripts/reproduce.sh --checked) into a scratch folder and
# compares them with the committed docs/results/NAME.md: the commands and the tables between the
# "compared" markers must be the same (the seconds and the machine line are not compared). Also
# checks that docs/results.md is what `scripts/reproduce.sh --assemble` writes. Any difference
# fails with the diff (exit 1).
#
#   scripts/check-results.sh              the check (needs build/examples/grevit; GREVIT=PATH)
#   scripts/check-results.sh --self-test  shows the comparison catches a hand-edited figure:
#                                         a copy of docs/results passes, the copy with one digit
#                                         of a table changed fails, with a changed time it passes
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"

# The compared part of a results page: each command and the tables printed by it.
compared_part() {
  awk '
    /^```sh$/ { getline; print "command: " $0; next }
    /^<!-- compared: begin -->$/ { inside = 1; next }
    /^<!-- compared: end -->$/ { inside = 0; next }
    inside { print }
  ' "$1"
}

# compare EXPECTED_DIR ACTUAL_DIR NAME...: 0 when every NAME.md agrees, else 1 with the diffs.
compare() {
  local expected=$1 actual=$2 n status=0; shift 2
  for n in "$@"; do
    if [[ ! -f "$expected/$n.md" ]]; then
      echo "check-results: $expected/$n.md is missing (scripts/reproduce.sh $n writes it)"
      status=1; continue
    fi
    if [[ ! -f "$actual/$n.md" ]]; then
      echo "check-results: $actual/$n.md is missing"
      status=1; continue
    fi
    if ! diff -u --label "$expected/$n.md (compared part)" --label "$actual/$n.md (compared part)" \
         <(compared_part "$expected/$n.md") <(compared_part "$actual/$n.md"); then
      status=1
    fi
  done
  return $status
}

# page_is_assembled TREE: 0 when TREE/docs/results.md is what --assemble writes from
# TREE/docs/results (assembled in a scratch copy laid out the same, so its links read the same).
page_is_assembled() {
  local tree=$1 scratch status=0; scratch=$(mktemp -d)
  mkdir -p "$scratch/docs"
  cp -r "$tree/docs/results" "$scratch/docs/results"
  bash scripts/reproduce.sh --assemble --results "$scratch/docs/results" --page "$scratch/docs/results.md" 2>/dev/null
  diff -u --label "$tree/docs/results.md" --label "scripts/reproduce.sh --assemble" \
    "$tree/docs/results.md" "$scratch/docs/results.md" || status=1
  rm -rf "$scratch"
  return $status
}

mapfile -t checked < <(bash scripts/reproduce.sh --checked)

# Writes FILE with one digit changed: the last digit of the first figure (the second cell of the
# first row) of the first compared table.
change_one_digit() {
  awk '
    /^<!-- compared: begin -->$/ { inside = 1 }
    inside && !done && /^\| / && !/^\|---/ && ++rows == 2 {
      n = split($0, c, "|")
      if (match(c[3], /[0-9]+\.[0-9]+/)) {
        at = RSTART + RLENGTH - 1
        d = substr(c[3], at, 1)
        c[3] = substr(c[3], 1, at - 1) ((d + 1) % 10) substr(c[3], at + 1)
        line = c[1]; for (i = 2; i <= n; i++) line = line "|" c[i]
        $0 = line; done = 1
      }
    }
    { print }
    END { if (!done) exit 3 }
  ' "$1"
}

self_test() {
  scratch=$(mktemp -d)
  trap 'rm -rf "$scratch"' EXIT
  local failures=0
  expect() {  # expect pass|fail WHAT COMMAND...
    local want=$1 what=$2; shift 2
    if "$@" > "$scratch/out" 2>&1; then got=pass; else got=fail; fi
    local -A says=([pass]=passes [fail]=fails)
    if [[ $got == "$want" ]]; then
      echo "check-results self-test: ok: $what: the comparison ${says[$want]}"
      [[ $want == pass ]] || sed 's/^/  | /' "$scratch/out" | head -12
    else
      echo "check-results self-test: FAILED: $what: the comparison should ${want} but ${says[$got]}"
      sed 's/^/  /' "$scratch/out"
      failures=$((failures + 1))
    fi
  }
  cp -r docs/results "$scratch/clean"
  expect pass "a copy of docs/results" compare docs/results "$scratch/clean" "${checked[@]}"

  # One digit of a figure changed by hand.
  local target=${checked[0]}
  cp -r docs/results "$scratch/edited"
  change_one_digit docs/results/"$target".md > "$scratch/edited/$target.md" \
    || { echo "check-results self-test: found no figure to change in docs/results/$target.md"; return 1; }
  if cmp -s docs/results/"$target".md "$scratch/edited/$target.md"; then
    echo "check-results self-test: the edit changed nothing in $target.md"; return 1
  fi
  echo "check-results self-test: edited $target.md:"
  diff docs/results/"$target".md "$scratch/edited/$target.md" | sed 's/^/  /' || true
  expect fail "one digit of $target.md changed" compare docs/results "$scratch/edited" "${checked[@]}"

  # The seconds are outside the compared part: changing them is not a difference.
  cp -r docs/results "$scratch/timed"
  sed -i '/^Seconds /s/[0-9]/9/g' "$scratch/timed/$target.md"
  expect pass "the seconds of $target.md changed" compare docs/results "$scratch/timed" "${checked[@]}"

  # A table missing from the regenerated folder fails.
  cp -r docs/results "$scratch/short"; rm "$scratch/short/$target.md"
  expect fail "$target.md missing" compare docs/results "$scratch/short" "${checked[@]}"

  # docs/results.md edited by hand fails; as assembled it passes.
  expect pass "docs/results.md as committed" page_is_assembled .
  mkdir -p "$scratch/tree/docs"
  cp -r docs/results docs/results.md "$scratch/tree/docs/"
  change_one_digit docs/results.md > "$scratch/tree/docs/results.md"
  cmp -s docs/results.md "$scratch/tree/docs/results.md" \
    && { echo "check-results self-test: the edit changed nothing in docs/results.md"; return 1; }
  expect fail "docs/results.md with a figure changed" page_is_assembled "$scratch/tree"
  if [[ $failures -gt 0 ]]; then
    echo "check-results self-test: $failures case(s) failed"; return 1
  fi
  echo "check-results self-test: all cases as expected"
}

case ${1:-} in
  --self-test) self_test; exit $? ;;
  "") ;;
  -h|--help) awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"; exit 0 ;;
  *) echo "check-results: unknown option '$1' (--self-test, --help)" >&2; exit 2 ;;
esac

scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
start=$(date +%s)
bash scripts/reproduce.sh --out "$scratch" "${checked[@]}" 2> "$scratch/log" \
  || { cat "$scratch/log" >&2; exit 1; }
status=0
compare docs/results "$scratch" "${checked[@]}" || status=1
page_is_assembled . || {
  echo "check-results: docs/results.md differs from what scripts/reproduce.sh --assemble writes"; status=1; }
if [[ $status -ne 0 ]]; then
  echo "check-results: the figures above differ from the committed ones (docs/results/)." \
       "Rerun scripts/reproduce.sh NAME and scripts/reproduce.sh --assemble if the change is meant."
  exit 1
fi
echo "check-results: ${checked[*]} as committed in docs/results/ ($(( $(date +%s) - start )) s)"

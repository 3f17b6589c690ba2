#!/usr/bin/env bash
# Reruns the results tables of README.md, models/README.md and docs/ from the commands written
# beside them, and writes each as Markdown to docs/results/NAME.md: the commands, the machine, and
# the table as `grevit eval` prints it. The part between the "compared" markers is what
# scripts/check-results.sh diffs; the seconds per policy (noise from run to run) are kept out of it.
#
#   scripts/reproduce.sh NAME...          rerun these tables into docs/results/ (and reassemble
#                                         docs/results.md)
#   scripts/reproduce.sh --out DIR NAME   write DIR/NAME.md instead
#   scripts/reproduce.sh --list           the names, a rough time each on 2 cores, what they are
#   scripts/reproduce.sh --checked        the names scripts/check-results.sh reruns
#   scripts/reproduce.sh --assemble       write docs/results.md from docs/results/*.md
#                                         (--results DIR and --page FILE to read and write elsewhere)
#
# The program is build/examples/grevit (GREVIT=PATH to use another); the commands run from the
# repository root, exactly as written in the documents (build/examples/grevit replaced by $GREVIT).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"

# --- The tables -------------------------------------------------------------------------------
# One entry per table: its name, a rough time on 2 cores (the longer figure: shared with other
# work), where the table
# is, and its commands (one per line, as the document writes them; a loop in the document is
# written out one command per value).
NAMES=()
declare -A TITLE TIME SOURCE COMMANDS
table() {  # table NAME "rough time" "title" "source" "command lines"
  NAMES+=("$1"); TIME[$1]=$2; TITLE[$1]=$3; SOURCE[$1]=$4; COMMANDS[$1]=$5
}
# The tables scripts/check-results.sh reruns in CI (seconds each).
CHECKED=(heuristics-bin10 greedy-bin10-first100 robot)

G=build/examples/grevit
M10=models/grevit-bin10.safetensors
MTAC=models/grevit-tac-bin10.safetensors
MROBOT=models/grevit-robot8.safetensors
MWARE=models/grevit-warehouse12.safetensors

table heuristics-bin10 "1 s" \
  "Heuristics on the bin-10 test sets (the paper's Table I)" \
  "README.md, Results, \"Heuristics\"" \
  "$G eval --policy cp,ep,ems,hm,dbl,hm-full,dbl-full --data all --bin 10,10,10"

table greedy-bin10-first100 "10 s" \
  "The greedy critic on the first 100 sequences of each bin-10 set" \
  "docs/planning.md, \"Test sets\" (the greedy column); README.md, \"GREViT with lookahead\" (the note under its table)" \
  "$G eval --policy grevit --model $M10 --data all --bin 10,10,10 --count 100"

table greedy-bins "2 to 10 min" \
  "grevit-bin10 greedy on every shipped bin, with hm and hm-full (the paper's Tables I and II)" \
  "README.md, Results, \"GREViT\"; models/README.md, \"grevit-bin10\"" \
  "$(for S in 10 9 8 7; do
       echo "$G eval --policy grevit --model $M10 --data all --bin $S,$S,$S --threads 2"
       echo "$G eval --policy hm,hm-full --data all --bin $S,$S,$S"
     done)"

table tac-bins "2 to 6 min" \
  "The paper's TAC (grevit-tac-bin10) greedy on every shipped bin" \
  "README.md, Results, \"The paper's TAC\"; models/README.md, \"grevit-tac-bin10\"" \
  "$(for S in 10 9 8 7; do
       echo "$G eval --policy grevit --model $MTAC --data all --bin $S,$S,$S --threads 2"
     done)"

table mcts-lookahead "11 min" \
  "MCTS on the critic with K blocks previewed, first 100 sequences of each bin-10 set (the paper's Table III)" \
  "README.md, Results, \"GREViT with lookahead\"" \
  "$(for K in 3 5 8; do
       echo "$G eval --policy grevit --model $M10 --data all --bin 10,10,10 --threads 2 --lookahead $K --count 100"
     done)"

table rollout-lookahead "15 min" \
  "The rollout planner (--futures 32) with K blocks previewed, bin 10" \
  "README.md, Results, \"GREViT with the rollout planner\"" \
  "$G eval --policy grevit --model $M10 --data all --bin 10,10,10 --threads 2 --futures 32 --lookahead 1
$G eval --policy grevit --model $M10 --data all --bin 10,10,10 --threads 2 --futures 32 --lookahead 3 --count 200
$G eval --policy grevit --model $M10 --data all --bin 10,10,10 --threads 2 --futures 32 --lookahead 5 --count 200
$G eval --policy grevit --model $M10 --data all --bin 10,10,10 --threads 2 --futures 32 --lookahead 8"

table rollout-smaller-bins "10 min" \
  "The rollout planner (--futures 32, no preview) on the smaller bins (the paper's Table II setting)" \
  "README.md, Results, \"Smaller bins with the bin-10 critic\" (its greedy columns: greedy-bins)" \
  "$(for S in 9 8 7; do
       echo "$G eval --policy grevit --model $M10 --data all --bin $S,$S,$S --threads 2 --futures 32"
     done)"

table orientations "20 s" \
  "One and two orientations on the bin-10 sets: HM and the greedy critic" \
  "README.md, \"Any boxes\", \"One and two orientations\"" \
  "$(for N in 1 2; do
       echo "$G eval --policy hm,hm-full --data all --bin 10,10,10 --orientations $N"
       echo "$G eval --policy grevit --model $M10 --data all --bin 10,10,10 --orientations $N"
     done)"

table orientations-rollout "3 min" \
  "One and two orientations on the bin-10 sets: the rollout planner (--futures 32)" \
  "README.md, \"Any boxes\", \"One and two orientations\" (its rollout planner rows, which README.md says were measured with an earlier critic: these commands play the shipped one)" \
  "$(for N in 1 2; do
       echo "$G eval --policy grevit --model $M10 --data all --bin 10,10,10 --orientations $N --futures 32"
     done)"

table robot "5 s" \
  "The paper's robot setting: 8x8x8, two orientations, 200 sequences" \
  "README.md, \"Any boxes\", \"The paper's robot setting\"; models/README.md, \"grevit-robot8\"" \
  "$G eval --policy hm,hm-full --sequences data/robot_8x8x8.csv --bin 8,8,8 --orientations 2
$G eval --policy grevit --model $MROBOT --bin 8,8,8 --orientations 2 --sequences data/robot_8x8x8.csv
$G eval --policy grevit --model $MROBOT --bin 8,8,8 --orientations 2 --futures 32 --sequences data/robot_8x8x8.csv"

table warehouse "30 s" \
  "A warehouse catalogue, 12x12x12: the heuristics and grevit-warehouse12 greedy" \
  "README.md, \"Any boxes\", \"A warehouse\"" \
  "$G eval --policy all --sequences data/warehouse_12x12x12.csv --bin 12,12,12
$G eval --policy grevit --model $MWARE --sequences data/warehouse_12x12x12.csv --bin 12,12,12 --threads 2"

table warehouse-rollout "1 min" \
  "A warehouse catalogue, 12x12x12: grevit-warehouse12 in the rollout planner, first 50 sequences" \
  "README.md, \"Any boxes\", \"A warehouse\"" \
  "$G eval --policy grevit --model $MWARE --sequences data/warehouse_12x12x12.csv --bin 12,12,12 --threads 2 --futures 32 --count 50"

table pct-heuristics "30 s" \
  "PCT's three settings: the heuristics on the 2,000 test sequences of each" \
  "docs/stability.md, \"PCT's three settings\"" \
  "$G eval --policy cp,ep,ems,hm,dbl,hm-full,dbl-full --sequences data/pct_s1_10x10x10.csv --bin 10,10,10 --orientations 2 --stability pct
$G eval --policy cp,ep,ems,hm,dbl,hm-full,dbl-full --sequences data/pct_s2_10x10x10.csv --bin 10,10,10 --orientations 6 --stability none
$G eval --policy cp,ep,ems,hm,dbl,hm-full,dbl-full --sequences data/pct_s3_10x10x10.csv --bin 10,10,10 --orientations 2 --stability pct"

# The model, test set, bin and rule of PCT's setting $1 (1, 2 or 3), as grevit eval flags.
pct_setting() {
  local rule="--orientations 2 --stability pct"
  [ "$1" = 2 ] && rule="--orientations 6 --stability none"
  echo "--model models/grevit-pct-s$1.safetensors --sequences data/pct_s$1_10x10x10.csv --bin 10,10,10 $rule"
}

table pct-models "12 min" \
  "PCT's three settings: grevit-pct-s1, grevit-pct-s2 and grevit-pct-s3 greedy on the 2,000 test sequences (the eight floor symmetries each model records, then the plain critic)" \
  "README.md, \"PCT's three settings\"; docs/stability.md; models/README.md, \"PCT's settings\"" \
  "$(for S in 1 2 3; do
       echo "$G eval --policy grevit $(pct_setting $S) --threads 2"
       echo "$G eval --policy grevit $(pct_setting $S) --threads 2 --critic-symmetries 1"
     done)"

table pct-planners "10 min" \
  "PCT's three settings: the no-preview planners (grevit-plan, the rollout planner) on the first 100 test sequences" \
  "README.md, \"PCT's three settings\" (no preview); docs/results-explained.md, \"PCT's three settings\"" \
  "$(for S in 1 2 3; do
       echo "$G eval --policy grevit,grevit-plan $(pct_setting $S) --count 100 --threads 2"
       echo "$G eval --policy grevit $(pct_setting $S) --count 100 --threads 2 --futures 32"
     done)"

table pct-mcts "15 min" \
  "PCT's setting 1: MCTS on grevit-pct-s1 with 5 and 10 items previewed, first 100 test sequences" \
  "README.md, \"PCT's three settings\" (the MCTS row); docs/results-explained.md, \"PCT's three settings\"" \
  "$(for K in 5 10; do
       echo "$G eval --policy grevit $(pct_setting 1) --lookahead $K --count 100 --threads 2"
     done)"

table pct-plan-preview "5 min" \
  "PCT's setting 1: grevit-plan on grevit-pct-s1 with 5 and 10 items previewed, first 100 test sequences (beside pct-mcts)" \
  "README.md, \"PCT's three settings\"; docs/results-explained.md, \"PCT's three settings\"" \
  "$(for K in 5 10; do
       echo "$G eval --policy grevit-plan $(pct_setting 1) --lookahead $K --count 100 --threads 2"
     done)"

table grevit-plan-bin10 "4 min" \
  "grevit-plan (expectimax over the next block), first 100 sequences of each bin-10 set" \
  "docs/planning.md, \"Test sets\" (its greedy column: greedy-bin10-first100)" \
  "$G eval --policy grevit-plan --model $M10 --data all --bin 10,10,10 --count 100 --threads 2"

table grevit-plan-bin10-all "9 min" \
  "grevit-plan and the greedy critic on every sequence of the bin-10 test sets (500 each)" \
  "docs/planning.md, \"Test sets\"" \
  "$G eval --policy grevit,grevit-plan --model $M10 --data all --bin 10,10,10 --threads 2"

table grevit-plan-smaller-bins "1 min" \
  "grevit-plan and the greedy critic on the smaller bins' Random sets, first 40 sequences" \
  "docs/planning.md, \"Test sets\"" \
  "$(for S in 9 8 7; do
       echo "$G eval --policy grevit,grevit-plan --model $M10 --data random --bin $S,$S,$S --count 40 --threads 2"
     done)"

table grevit-plan-lookahead "18 min" \
  "grevit-plan with K blocks previewed, first 100 sequences of each bin-10 set (beside mcts-lookahead)" \
  "README.md, Results; docs/planning.md, \"grevit-plan with a preview\"" \
  "$(for K in 3 5 8; do
       echo "$G eval --policy grevit-plan --model $M10 --data all --bin 10,10,10 --threads 2 --lookahead $K --count 100"
     done)"

table grevit-plan-robot "15 s" \
  "grevit-plan and the greedy critic on the robot setting (grevit-robot8)" \
  "docs/planning.md, \"Test sets\"" \
  "$G eval --policy grevit,grevit-plan --model $MROBOT --bin 8,8,8 --orientations 2 --sequences data/robot_8x8x8.csv --threads 2"

# Tables of the documents that reproduce.sh does not rerun, and why; docs/results.md lists them
# under "Not yet regenerated" with their commands.
not_regenerated() {
  cat <<'EOF'
* **README.md, Results, "In short"**: a summary whose rows are cells of the tables above (and of
  the paper); it is regenerated by regenerating those.
* **README.md, "How the settings were chosen"** (the rollout planner's K, F, M on validation
  sequences, ten rows, about 40 minutes on 2 threads):
  `build/examples/grevit gen --data D --bin 10,10,10 --count 200 --seed 900 / 901 / 902 --out val_D.csv` for D in
  random, cut1, cut2, then `build/examples/grevit eval --policy grevit --model models/grevit-bin10.safetensors
  --sequences val_D.csv --bin 10,10,10 --threads 2 --futures F --lookahead K --top-actions M`.
* **docs/planning.md, "Settings, chosen on validation sequences"** (grevit-plan's M, F, q_mix,
  symmetries, depth): `build/examples/grevit gen --data random --bin 10,10,10 --count 100 --seed 900 --out
  val_random.csv`, then `build/examples/grevit eval --policy grevit-plan --model models/grevit-bin10.safetensors
  --sequences val_random.csv --bin 10,10,10 --count 50 --top-actions M --futures F --q-mix W --symmetries S`.
* **README.md, the robot table's `dbl-full` row and its bin-10 models row** (0.735; 0.834 / 0.826):
  the commands written beside the table play `hm,hm-full` and `grevit-robot8` only; the rows'
  commands would be `--policy dbl-full` and `--model models/grevit-bin10.safetensors` (or
  `grevit-tac-bin10`) on the same set and flags.
* **models/README.md, "How the file was chosen"** (critics of the training stages on 1,200
  validation sequences): two of its rows are checkpoints that are not committed (stage 2's steps
  40,000 and 200,000); the others: `build/examples/grevit gen --data D --bin B,B,B --count 200 --seed 900 /
  901 / 902 --out val.csv`, then `build/examples/grevit eval --policy grevit --model M --sequences val.csv --bin B,B,B`.
* **models/README.md, the earlier radius-1 rollout critic and the TAC pilots**: the former's model
  is in the git history only; the latter are training runs (`grevit train`), not evaluations.
* **docs/training.md, "grevit-anybin"** and **README.md, "Bins of any size"** (the any-bin critic
  and `hm-full` on the any-bin and scaled any-bin sets): about three hours on one thread, most of it
  the 100-cell bin (about 20 s per sequence); the commands are written beside the tables.
* **README.md, "Speed"**: benchmark timings (`bench/`), machine-dependent by nature.
EOF
}

# --- Running a table --------------------------------------------------------------------------
usage() {
  awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0" >&2
}

list_tables() {
  printf '%-26s %-12s %s\n' NAME TIME "TABLE (times: rough, on 2 cores)"
  local n mark
  for n in "${NAMES[@]}"; do
    mark=""; [[ " ${CHECKED[*]} " == *" $n "* ]] && mark=" [checked in CI]"
    printf '%-26s %-12s %s%s\n' "$n" "${TIME[$n]}" "${TITLE[$n]}" "$mark"
  done
}

known() { [[ -n "${TITLE[$1]+x}" ]]; }

machine_line() {
  local cpu
  cpu=$(grep -m1 '^model name' /proc/cpuinfo 2>/dev/null | sed 's/^[^:]*: *//') || true
  [[ -n "$cpu" ]] || cpu="unknown CPU"
  echo "$cpu, $(nproc) cores"
}

# Reads `grevit eval`'s stdout and writes it with every "time (s)" column taken out of its
# tables, and a blank line before each table so Markdown renders it. The removed times go, one
# "policy time" pair per line, to the file named by the first argument.
strip_times() {
  awk -v times="$1" '
    function cells(line, arr,    n) { n = split(line, arr, "|"); return n }
    function trim(s) { gsub(/^[ \t]+|[ \t]+$/, "", s); return s }
    /^\|/ {
      n = cells($0, c)
      if (!in_table) {
        in_table = 1; drop = 0
        for (i = 2; i < n; i++) if (trim(c[i]) == "time (s)") drop = i
        if (prev_text) print ""
      } else if (drop && trim(c[2]) !~ /^-+$/) {
        print trim(c[2]) " " trim(c[drop]) >> times
      }
      out = ""
      for (i = 1; i <= n; i++) if (i != drop) out = out c[i] (i < n ? "|" : "")
      print out
      prev_text = 0
      next
    }
    { in_table = 0; prev_text = ($0 != ""); print }
  '
}

run_table() {  # run_table NAME OUTDIR
  local name=$1 outdir=$2 grevit=${GREVIT:-build/examples/grevit}
  if [[ ! -x "$grevit" ]]; then
    echo "reproduce.sh: $grevit is not an executable program; build it first:" \
         "cmake --build build -j2 --target grevit (or set GREVIT=PATH)" >&2
    exit 1
  fi
  mkdir -p "$outdir"
  local tmp; tmp=$(mktemp -d)
  local out="$outdir/$name.md" part="$tmp/page.md"
  local commit; commit=$(git -C "$root" rev-parse --short HEAD 2>/dev/null || echo unknown)
  if [[ -n "$(git -C "$root" status --porcelain --untracked-files=no -- . ':!docs/results' ':!docs/results.md' 2>/dev/null)" ]]; then
    commit="$commit with uncommitted changes"
  fi
  {
    echo "# ${TITLE[$name]}"
    echo
    echo "Table: ${SOURCE[$name]}. Regenerated by \`scripts/reproduce.sh $name\` (rough time ${TIME[$name]})."
    echo
    echo "Version: commit $commit. Machine: $(machine_line)."
  } > "$part"
  local line start end i=0
  while IFS= read -r line; do
    [[ -n "$line" ]] || continue
    i=$((i + 1))
    local args; read -ra args <<< "$line"
    args[0]=$grevit
    echo "reproduce.sh: $name [$i] $line" >&2
    start=$(date +%s.%N)
    if ! "${args[@]}" > "$tmp/stdout" 2> "$tmp/stderr"; then
      echo "reproduce.sh: $name: this command failed:" >&2
      echo "  $line" >&2
      cat "$tmp/stderr" >&2
      rm -rf "$tmp"
      exit 1
    fi
    end=$(date +%s.%N)
    # The progress lines (every 10 s of a long evaluation) are timing, not a message.
    grep -Ev '^grevit eval: .*: [0-9]+/[0-9]+ sequences, [0-9]+ s$' "$tmp/stderr" > "$tmp/messages" || true
    : > "$tmp/times"
    {
      echo
      echo '```sh'
      echo "$line"
      echo '```'
      echo
      echo "<!-- compared: begin -->"
      strip_times "$tmp/times" < "$tmp/stdout"
      echo "<!-- compared: end -->"
      echo
      printf 'Seconds (not compared: they vary from run to run): '
      awk '{ printf "%s%s %s", (NR > 1 ? ", " : ""), $1, $2 }' "$tmp/times"
      awk -v s="$start" -v e="$end" 'BEGIN { printf "; the command %.1f s in all.\n", e - s }'
      if [[ -s "$tmp/messages" ]]; then
        echo
        echo "Its messages on stderr:"
        echo
        echo '```'
        cat "$tmp/messages"
        echo '```'
      fi
    } >> "$part"
  done <<< "${COMMANDS[$name]}"
  mv "$part" "$out"
  rm -rf "$tmp"
  echo "reproduce.sh: wrote $out" >&2
}

# --- docs/results.md --------------------------------------------------------------------------
assemble() {  # assemble RESULTS_DIR PAGE
  local dir=$1 page=$2 n present=() missing=()
  for n in "${NAMES[@]}"; do
    if [[ -f "$dir/$n.md" ]]; then present+=("$n"); else missing+=("$n"); fi
  done
  local rel; rel=$(realpath --relative-to="$(dirname "$page")" "$dir" 2>/dev/null || echo "$dir")
  {
    echo "# Results"
    echo
    echo "Every table here is copied from \`$rel/NAME.md\`, which \`scripts/reproduce.sh NAME\` wrote by"
    echo "running the command(s) shown with it; this page is written by \`scripts/reproduce.sh --assemble\`"
    echo "(do not edit it by hand). \`scripts/reproduce.sh --list\` names the tables with a rough time each;"
    echo "\`scripts/check-results.sh\` (in CI) reruns the cheap ones and fails on any difference in the"
    echo "compared part (everything but the seconds). Each table gives the version (commit) and the"
    echo "machine it was made on."
    echo
    for n in "${present[@]}"; do
      echo "* [${TITLE[$n]}](#$n) (\`$n\`)"
    done
    echo "* [Not yet regenerated](#not-yet-regenerated)"  # always there: the tables without an entry
    for n in "${present[@]}"; do
      echo
      echo "<a id=\"$n\"></a>"
      echo
      echo "## ${TITLE[$n]}"
      echo
      echo "From [\`$rel/$n.md\`]($rel/$n.md):"
      # The file verbatim below its own title.
      tail -n +2 "$dir/$n.md"
    done
    echo
    echo "<a id=\"not-yet-regenerated\"></a>"
    echo
    echo "## Not yet regenerated"
    echo
    echo "The figures of these tables are in the documents named, from earlier versions; they have"
    echo "not been rerun by \`scripts/reproduce.sh\` on any version, so none of them is shown here."
    if [[ ${#missing[@]} -gt 0 ]]; then
      echo "Each has an entry in \`scripts/reproduce.sh\` (\`scripts/reproduce.sh NAME\` reruns it):"
      echo
      for n in "${missing[@]}"; do
        echo "* **\`$n\`** (${TIME[$n]}): ${TITLE[$n]}; ${SOURCE[$n]}."
        echo
        echo '  ```sh'
        while IFS= read -r line; do [[ -z "$line" ]] || echo "  $line"; done <<< "${COMMANDS[$n]}"
        echo '  ```'
      done
    fi
    echo
    echo "Tables that \`scripts/reproduce.sh\` has no entry for:"
    echo
    not_regenerated
  } > "$page.tmp"
  mv "$page.tmp" "$page"
  echo "reproduce.sh: wrote $page (${#present[@]} tables, ${#missing[@]} not yet regenerated)" >&2
}

# --- Command line -----------------------------------------------------------------------------
outdir=docs/results
results=docs/results
page=docs/results.md
mode=run
names=()
while [[ $# -gt 0 ]]; do
  case $1 in
    --list) mode=list ;;
    --checked) mode=checked ;;
    --assemble) mode=assemble ;;
    --out) [[ $# -ge 2 ]] || { echo "reproduce.sh: --out needs a folder" >&2; exit 2; }; outdir=$2; shift ;;
    --results) [[ $# -ge 2 ]] || { echo "reproduce.sh: --results needs a folder" >&2; exit 2; }; results=$2; shift ;;
    --page) [[ $# -ge 2 ]] || { echo "reproduce.sh: --page needs a file" >&2; exit 2; }; page=$2; shift ;;
    -h|--help) usage; exit 0 ;;
    -*) echo "reproduce.sh: unknown option '$1'" >&2; usage; exit 2 ;;
    *) names+=("$1") ;;
  esac
  shift
done

case $mode in
  list) list_tables; exit 0 ;;
  checked) printf '%s\n' "${CHECKED[@]}"; exit 0 ;;
  assemble)
    [[ -d "$results" ]] || { echo "reproduce.sh: no folder '$results' to assemble from" >&2; exit 1; }
    assemble "$results" "$page"; exit 0 ;;
esac

if [[ ${#names[@]} -eq 0 ]]; then
  echo "reproduce.sh: name a table (or --list, --assemble):" >&2
  list_tables >&2
  exit 2
fi
for n in "${names[@]}"; do
  if ! known "$n"; then
    echo "reproduce.sh: unknown table '$n'; the tables are:" >&2
    list_tables >&2
    exit 2
  fi
done
for n in "${names[@]}"; do run_table "$n" "$outdir"; done
# docs/results.md follows the folder it is assembled from.
if [[ "$(realpath -m "$outdir")" == "$(realpath -m "$results")" ]]; then assemble "$results" "$page"; fi

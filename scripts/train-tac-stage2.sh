#!/usr/bin/env bash
# Stage 2 of grevit-tac-bin10 (docs/training.md): `scripts/train-tac.sh --stage 2`, which holds
# the recipe and its options (--out DIR [--init FILE] [--steps N] [--resume] [--threads T]).
exec bash "$(dirname "$0")/train-tac.sh" --stage 2 "$@"

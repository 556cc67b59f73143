#!/usr/bin/env bash
# One chunk of perception training warm-started from the shipped bundle on the GPU (by default critic-only
# with the obstacle-motion features, docs/perception.md, session 16; FLAGS picks another run), then the
# held-out evaluation; run on the device machine from a copy of the working tree.
# Everything lands in $OUT/pm: checkpoint.pt (copy it to runs_in/pm/ to resume in the next call),
# bundle.pt (the shipped policy carried over), eval.json, logs.
#   BUDGET  training minutes of this call (default 6)
#   ENVS    parallel environments (default 4096)
#   MB      samples per gradient step (default 8192)
#   INIT    the bundle that starts the run (default models/indy7_paper.pt)
#   FLAGS   the run's training flags (default "--critic-only --critic-motion"; session 17's decoder with
#           the visibility input: "--heads-only --visibility-input --occ-self-weight 2.5 --lr 5e-4
#           --gamma 0.98 --occ-pos-weight-max 0.7 --occ-occluded-pos-weight 4")
set -uo pipefail
W=workcells/indy7_paper.yaml
OUT=${OUT:?set OUT}
mkdir -p "$OUT/pm"
RESUME=()
if [ -f runs_in/pm/checkpoint.pt ]; then cp runs_in/pm/checkpoint.pt "$OUT/pm/"; RESUME=(--resume); fi
t0=$(date +%s)
# shellcheck disable=SC2086
python -m app train perception --workcell $W --init-from "${INIT:-models/indy7_paper.pt}" ${FLAGS:---critic-only --critic-motion} \
  --num-envs "${ENVS:-4096}" --minibatch "${MB:-8192}" --device cuda --budget-minutes "${BUDGET:-6}" \
  --out "$OUT/pm" --no-eval "${RESUME[@]}" 2>"$OUT/pm/train.err" | grep -v PROGRESS | grep -v ARTIFACT > "$OUT/pm/train.json"
echo "train rc $? wall $(( $(date +%s) - t0 )) s"
python - "$OUT/pm/train.json" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))
print({k: d.get(k) for k in ("iterations", "samples", "elapsed_s", "runs")}, d.get("losses"))
PY
t1=$(date +%s)
python -m app eval perception --workcell $W --bundle "$OUT/pm/bundle.pt" --device cuda --plot "$OUT/pm/calibration.png" \
  --json > "$OUT/pm/eval.json" 2>"$OUT/pm/eval.err"
echo "eval rc $? wall $(( $(date +%s) - t1 )) s"
cat "$OUT/pm/eval.json"
rm -rf "$OUT/pm/tb"

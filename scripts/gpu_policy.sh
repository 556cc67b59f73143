#!/usr/bin/env bash
# One chunk of P3O policy training for the default workcell on the GPU, then its evaluation; run on the
# device machine from a copy of the working tree (docs/policy.md, session 26). Everything lands in $OUT/p:
# policy_ckpt.pt (copy it to runs_in/p/ to resume in the next call), bundle.pt, eval.json, logs.
#   BUDGET       training minutes of this call (default 6)
#   INIT         bundle whose policy starts the run when there is no checkpoint (default models/indy7_paper.pt)
#   BUNDLE       bundle whose perception is frozen (default models/indy7_paper.pt)
#   EPS          evaluation episodes per mode (default 250)
#   CALL_S       seconds the whole call may take; the evaluation gets what training left (default 570)
#   TRAIN_EXTRA  extra train flags (e.g. "--rollout-switch --cost-limits 8e-6,2.6e-5,0.01,0.01")
set -uo pipefail
W=workcells/indy7_paper.yaml
OUT=${OUT:?set OUT}
mkdir -p "$OUT/p"
if [ -f runs_in/p/policy_ckpt.pt ]; then cp runs_in/p/policy_ckpt.pt "$OUT/p/"; INIT_ARG=(); else INIT_ARG=(--init-from "${INIT:-models/indy7_paper.pt}"); fi
t0=$(date +%s)
# shellcheck disable=SC2086
python -m app train policy --workcell $W --bundle "${BUNDLE:-models/indy7_paper.pt}" "${INIT_ARG[@]}" \
  ${TRAIN_EXTRA:-} --device cuda --budget-minutes "${BUDGET:-6}" --run-dir "$OUT/p" --out "$OUT/p/bundle.pt" \
  2>"$OUT/p/train.err" | grep -v PROGRESS | tail -3
echo "train wall $(( $(date +%s) - t0 )) s"
t1=$(date +%s)
timeout $(( ${CALL_S:-570} - t1 + t0 )) python -m app eval policy --workcell $W --bundle "$OUT/p/bundle.pt" \
  --episodes "${EPS:-250}" --device cuda --json > "$OUT/p/eval.json" 2>"$OUT/p/eval.err"
echo "eval rc $? wall $(( $(date +%s) - t1 )) s"
python - "$OUT/p/eval.json" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))
for k in ("ours", "rl_only", "ik_only"):
    s = d if k == "ours" else d.get(k)
    if s:
        p, e = s["protective"], s["engage"]
        print(k, p["success"], p["collision"], p["tool_violation"], e["success"], e["collision"])
print("episodes", d.get("episodes"))
PY
rm -rf "$OUT/p/tb"

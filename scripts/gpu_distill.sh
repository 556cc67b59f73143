#!/usr/bin/env bash
# One chunk of GPU distillation for the default workcell, then its evaluation; run on the device
# machine from a copy of the working tree (docs/policy.md, session 11). Everything lands in $OUT/d:
# policy_ckpt.pt (copy it to runs_in/d/ to resume in the next call), bundle.pt, eval.json, logs.
#   BUDGET   training minutes of this call (default 6)
#   INPUTS   policy inputs (default ik_step,clearance,closing)
#   INIT     bundle whose policy starts the run when there is no checkpoint (default models/indy7_paper.pt)
#   EPS      evaluation episodes per mode (default 250)
#   NEAR     the teacher's near-target d0 R,D (default 0.15,0.03; "none": one d0 everywhere)
#   CALL_S   seconds the whole call may take; the evaluation gets what training left (default 570)
#   EVAL_EXTRA  extra eval flags (default: --perceived-teacher with the training teacher's d0)
#   TRAIN_EXTRA extra train flags (e.g. "--rollout-guard 0": the rollouts run the guarded switch)
set -uo pipefail
W=workcells/indy7_paper.yaml
OUT=${OUT:?set OUT}
mkdir -p "$OUT/d"
NEAR_ARG=(--teacher-near-target "${NEAR:-0.15,0.03}"); [ "${NEAR:-}" = none ] && NEAR_ARG=()
if [ -f runs_in/d/policy_ckpt.pt ]; then cp runs_in/d/policy_ckpt.pt "$OUT/d/"; INIT_ARG=(); else INIT_ARG=(--init-from "${INIT:-models/indy7_paper.pt}"); fi
t0=$(date +%s)
# shellcheck disable=SC2086
python -m app train policy --workcell $W --bundle models/indy7_paper.pt "${INIT_ARG[@]}" \
  --policy-inputs "${INPUTS:-ik_step,clearance,closing}" --imitation teacher --distill --evasion-weight 5 \
  --teacher-scene perceived --teacher-clearance 0.1 --teacher-closing-tau 0.5 --teacher-softmin 1.0 \
  "${NEAR_ARG[@]}" ${TRAIN_EXTRA:-} --device cuda --budget-minutes "${BUDGET:-6}" --run-dir "$OUT/d" 2>"$OUT/d/train.err" | grep -v PROGRESS | tail -3
echo "train wall $(( $(date +%s) - t0 )) s"
t1=$(date +%s)
# shellcheck disable=SC2086
timeout $(( ${CALL_S:-570} - t1 + t0 )) python -m app eval policy --workcell $W --bundle "$OUT/d/bundle.pt" \
  --episodes "${EPS:-250}" --device cuda ${EVAL_EXTRA:---perceived-teacher --teacher-clearance 0.1 ${NEAR_ARG[*]}} --json \
  > "$OUT/d/eval.json" 2>"$OUT/d/eval.err"
echo "eval rc $? wall $(( $(date +%s) - t1 )) s"
python - "$OUT/d/eval.json" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))
for k in ("ours", "rl_only", "ik_only", "guarded", "perceived_teacher"):
    s = d if k == "ours" else d.get(k)
    if s:
        p, e = s["protective"], s["engage"]
        print(k, p["success"], p["collision"], p["tool_violation"], e["success"], e["collision"])
print("episodes", d.get("episodes"))
PY

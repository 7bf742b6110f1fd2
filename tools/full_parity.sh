#!/usr/bin/env bash
# Full-size parity (opt-in; needs a Python with torch, timm, numpy and pillow):
# a random ResNet-50 + width-512 CAP in the released .pt layout, a 3-frame window of 256x192
# frames, the PyTorch reference's outputs, and `capstan policy predict` on the same files;
# prints the worst absolute difference per stage and fails above 1e-4 or on different codes.
#
#   PYTHON=/path/to/venv/bin/python tools/full_parity.sh [OUT_DIR]
set -euo pipefail
PY=${PYTHON:-python3}
OUT=${1:-target/full-parity}
cd "$(dirname "$0")/.."
"$PY" tools/reference_policy.py full "$OUT"
for engine in gemm candle; do
  cargo run --release --quiet -- policy predict --weights "$OUT/full.pt" --input "$OUT/input.json" \
    --engine "$engine" --json "$OUT/capstan-$engine.json"
  "$PY" - "$OUT" "$engine" <<'PYEOF'
import json, sys
out, engine = sys.argv[1], sys.argv[2]
want = json.load(open(f"{out}/expected.json"))
got = json.load(open(f"{out}/capstan-{engine}.json"))
worst = lambda a, b: max(abs(x - y) for x, y in zip(a, b))
feat = max(worst(a, b) for a, b in zip(got["features"], want["features"]))
gpt = worst(got["gpt_output_last"], want["gpt_output"][-1])
act = worst(got["action"], want["action"])
codes = got["codes"] == want["codes"]
print(f"full size ({engine}): worst |diff| features {feat:.2e}, GPT output (newest step) {gpt:.2e}, "
      f"action {act:.2e}; codes {'equal' if codes else 'DIFFER'} {got['codes']} (margins {want['code_margins']})")
sys.exit(0 if codes and max(feat, gpt, act) < 1e-4 else 1)
PYEOF
done

#!/usr/bin/env bash
# A trained model in the PyTorch reference (opt-in; needs a Python with torch, timm, numpy,
# pillow and safetensors): for windows cut from a labelled dataset, `capstan policy predict` and
# `tools/reference_policy.py predict` on the same checkpoint; prints the codes and the worst
# absolute action difference per window and fails above 1e-4 or on different codes.
#
#   PYTHON=/path/to/venv/bin/python tools/trained_parity.sh MODEL.safetensors DATASET [WINDOWS]
set -euo pipefail
PY=${PYTHON:-python3}
MODEL=$1
DATA=$2
COUNT=${3:-5}
OUT=target/trained-parity
cd "$(dirname "$0")/.."
mkdir -p "$OUT"
status=0
for demo in $(head -n "$COUNT" "$DATA/episodes.jsonl" | "$PY" -c 'import json,sys; [print(json.loads(l)["name"]) for l in sys.stdin]'); do
  # The window ending at the demonstration's third frame, images copied beside the window file.
  "$PY" - "$DATA/$demo" "$OUT" <<'PYEOF'
import json, shutil, sys
demo, out = sys.argv[1], sys.argv[2]
lines = [json.loads(l) for l in open(f"{demo}/frames.jsonl")][:3]
frames = []
for i, l in enumerate(lines):
    shutil.copy(f"{demo}/{l['rgb']}", f"{out}/frame{i}.png")
    frames.append({"image": f"frame{i}.png", "anchor_cap": l["anchor_cap_m"]})
json.dump({"frames": frames}, open(f"{out}/window.json", "w"))
PYEOF
  cargo run --release --quiet -- policy predict --weights "$MODEL" --input "$OUT/window.json" --json "$OUT/capstan.json" >/dev/null
  "$PY" tools/reference_policy.py predict "$MODEL" "$OUT/window.json" --json "$OUT/torch.json" >/dev/null
  "$PY" - "$OUT" "$demo" <<'PYEOF' || status=1
import json, sys
out, demo = sys.argv[1], sys.argv[2]
a, b = json.load(open(f"{out}/capstan.json")), json.load(open(f"{out}/torch.json"))
worst = max(abs(x - y) for x, y in zip(a["action"], b["action"]))
same = a["codes"] == b["codes"]
print(f"{demo}: codes {a['codes']} {'equal' if same else 'DIFFER from ' + str(b['codes'])}, worst |action diff| {worst:.2e}")
sys.exit(0 if same and worst < 1e-4 else 1)
PYEOF
done
exit $status

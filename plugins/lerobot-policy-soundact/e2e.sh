#!/usr/bin/env bash
# End to end through LeRobot itself (outside CI: LeRobot lives in its own environment, docs/lerobot.md):
#   1. the demo's simulated demonstrations (soundact sim collect), exported to LeRobot v3 with PNG frames and WAVs
#   2. lerobot-train --policy.type soundact on that folder, the CPU profile of `ours`, STEPS steps
#   3. soundact train of the same spec on the same store for the same steps, batch size and precision (reference)
#   4. both checkpoints scored on EVAL_EPISODES fresh simulator episodes (bench/eval_wide.py: SR, PSR, 95 % intervals)
#   5. the per-step training time of each side
# Every stage is skipped when its output exists, so an interrupted run continues. Toy size (a minute or two per stage):
#   EPISODES=2 STEPS=10 EVAL_EPISODES=1 EXTRA_OVERLAY=tiny plugins/lerobot-policy-soundact/e2e.sh
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
SOUNDACT_VENV=${SOUNDACT_VENV:-$ROOT/.venv}            # soundact's environment: the simulator, soundact train/eval
LEROBOT_VENV=${LEROBOT_VENV:-$HOME/lerobot-venv}        # LeRobot's, with soundact and this plugin installed --no-deps
WORK=${WORK:-$ROOT/runs/lerobot_e2e}
EPISODES=${EPISODES:-80}
STEPS=${STEPS:-1000}                                   # the demo trains 1008
EVAL_EPISODES=${EVAL_EPISODES:-40}
IMAGE_SIZE=${IMAGE_SIZE:-64}                            # what the demo collects and the CPU profile sees
PRECISION=${PRECISION:-fp32}                            # both sides alike (soundact's auto also times the step)
EXTRA_OVERLAY=${EXTRA_OVERLAY:-}                        # e.g. tiny, for a toy run
THREADS=${THREADS:-2}
export OMP_NUM_THREADS=$THREADS MUJOCO_GL=${MUJOCO_GL:-egl}

SA="$SOUNDACT_VENV/bin"
LR="$LEROBOT_VENV/bin"
for tool in "$SA/soundact" "$LR/lerobot-train"; do
  [ -x "$tool" ] || { echo "e2e: $tool not found (set SOUNDACT_VENV / LEROBOT_VENV; docs/lerobot.md)" >&2; exit 2; }
done
"$LR/python" -c "import lerobot_policy_soundact.modeling_soundact" 2>/dev/null || {
  echo "e2e: lerobot_policy_soundact is not importable in $LEROBOT_VENV (pip install --no-deps -e $ROOT/plugins/lerobot-policy-soundact)" >&2
  exit 2; }

OVERLAYS="cpu${EXTRA_OVERLAY:+,$EXTRA_OVERLAY},training.precision=$PRECISION"
SETS=(--set "training.precision=$PRECISION" --set training.val_episodes=0)
PROFILES=(--profile cpu)
[ -n "$EXTRA_OVERLAY" ] && PROFILES+=(--profile "$EXTRA_OVERLAY")
BATCH=$("$SA/python" -c "import sys; from soundact.specs import load_spec; print(load_spec('ours', *sys.argv[1].split(',')).training.batch_size)" "$OVERLAYS")
mkdir -p "$WORK"
echo "e2e: $WORK, $EPISODES episodes, $STEPS steps at batch $BATCH, spec ours + [$OVERLAYS]"

# 1. data (collect continues an existing store up to EPISODES)
"$SA/soundact" sim collect --out "$WORK/demos.zarr" --episodes "$EPISODES" --image-size "$IMAGE_SIZE" --no-progress
[ -f "$WORK/demos_lerobot/meta/info.json" ] \
  || "$SA/soundact" data export-lerobot "$WORK/demos.zarr" "$WORK/demos_lerobot" --images

# 2. LeRobot
LR_CKPT="$WORK/lerobot/checkpoints/last/pretrained_model"
if [ ! -f "$LR_CKPT/model.safetensors" ]; then
  rm -rf "$WORK/lerobot"
  "$LR/lerobot-train" --policy.type=soundact --policy.spec=ours "--policy.overlays=[$OVERLAYS]" \
    --policy.device=cpu --policy.push_to_hub=false --dataset.repo_id=local/soundact_demos \
    --dataset.root="$WORK/demos_lerobot" --output_dir="$WORK/lerobot" --steps="$STEPS" --batch_size="$BATCH" \
    --num_workers=0 --log_freq=10 --save_freq="$STEPS" --wandb.enable=false 2>&1 | tee "$WORK/lerobot.log"
fi

# 3. soundact
if [ ! -f "$WORK/soundact/model.safetensors" ] || [ -f "$WORK/soundact/train_state.pt" -a ! -f "$WORK/soundact/loss.png" ]; then
  "$SA/soundact" train ours "${PROFILES[@]}" "${SETS[@]}" --epochs 1000000 --data "$WORK/demos.zarr" \
    --out "$WORK/soundact" --max-steps "$STEPS" --no-progress --no-tensorboard 2>&1 | tee "$WORK/soundact.log"
fi

# 4. success on fresh episodes, both checkpoints the same way
for side in lerobot soundact; do
  ckpt=$([ $side = lerobot ] && echo "$LR_CKPT" || echo "$WORK/soundact")
  [ -s "$WORK/eval-$side.txt" ] || "$SA/python" "$ROOT/bench/eval_wide.py" "$ckpt" --episodes "$EVAL_EPISODES" \
    | tee "$WORK/eval-$side.txt"
done

# 5. per-step time: LeRobot's logged update + data-loading seconds, soundact's metrics.csv clock; the first logged
#    window (start-up, first batches) is left out where there are more
"$SA/python" - "$WORK" <<'EOF'
import csv, re, sys
from pathlib import Path
w = Path(sys.argv[1])
lr = [float(a) + float(b) for a, b in re.findall(r"updt_s:([\d.]+) data_s:([\d.]+)", (w / "lerobot.log").read_text())]
lr = lr[1:] if len(lr) > 1 else lr
rows = [(int(r["step"]), float(r["seconds"])) for r in csv.DictReader(open(w / "soundact" / "metrics.csv"))]
if len(rows) > 1:
    sa, span = (rows[-1][1] - rows[0][1]) / (rows[-1][0] - rows[0][0]), f"steps {rows[0][0]}-{rows[-1][0]}"
else:
    sa, span = rows[0][1] / rows[0][0], f"steps 1-{rows[0][0]}, start-up included"
lr_step = sum(lr) / len(lr) if lr else float("nan")
print(f"per step: LeRobot {lr_step:.3f} s (update + data, mean of {len(lr)} logged windows), soundact {sa:.3f} s "
      f"(metrics.csv, {span}); LeRobot / soundact {lr_step / sa:.2f}")
for side in ("lerobot", "soundact"):
    print(f"{side}: " + " | ".join(line.strip() for line in (w / f"eval-{side}.txt").read_text().splitlines()[:2]))
EOF

#!/usr/bin/env bash
# Run ON THE GPU MACHINE, after bench/gpu/prepare.sh filled .gpu/ (copy it along with the checkout):
#   bash bench/gpu/check.sh            (OUT=folder for the results, default bench/gpu-out)
# The machine needs Python with torch, torchaudio, torchvision and timm; the rest comes from .gpu/whl, so it needs
# no package index. Four checks, each under its own time limit (9 minutes in all at most, about 5 expected), so
# one that hangs leaves the others their time:
#   1. paper-size `ours` trained for 300 steps on CUDA, precision auto (bf16 on a GPU with bf16 tensor cores);
#   2. where such a step goes: the GPU's busy share and the top operators (bench/gpu/train_profile.py);
#   3. that run's action chunk at batch 1 (bench/gpu/chunk_latency.py);
#   4. soundact bench --device cuda --no-sim (compiled rows included).
# It writes 8 files: env.txt, train.log, train-metrics.csv, train-spec.yaml, train-profile.txt, chunk.json,
# performance-cuda.md and .csv. Commit them under bench/gpu/<date>-<gpu>/.
# A dry run on a CPU machine checks the script itself:
#   DRY_RUN=1 bash bench/gpu/check.sh   (the project's .venv or PY=python, cpu, 3 steps at batch 4, bench --quick)
set -uo pipefail
cd "$(dirname "$0")/../.."
out=${OUT:-bench/gpu-out}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
if [ -n "${DRY_RUN:-}" ]; then
    py=${PY:-.venv/bin/python} device=cpu steps=3 extra_train=(--batch-size 4) extra_bench=(--quick)
    extra_profile=(--batch 2 --steps 1)
    nvidia-smi() { echo "no GPU: a dry run on $(nproc) CPU cores"; }
else
    py=python3 device=cuda steps=300 extra_train=() extra_bench=() extra_profile=()
    python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site \
        .gpu/whl/*.whl || { echo "installing the carried wheels failed"; exit 1; }
    export PYTHONPATH=$PWD/src:/tmp/site  # the wheel for its entry points; the code from this tree, even if newer
fi
{ date -u; nvidia-smi --query-gpu=name,memory.total,driver_version,clocks.max.sm --format=csv; nproc;
  $py -c "import torch, soundact; print('torch', torch.__version__, 'cuda', torch.version.cuda, torch.cuda.is_available() and torch.cuda.get_device_name(0)); print('soundact', soundact.__version__)"; } 2>&1 | tee "$out/env.txt"

echo "== 1. training: ours (paper size), $steps steps, precision auto on $device"
start=$(date +%s)
rm -rf /tmp/gpu-run
timeout 150 $py -m soundact train ours --data .gpu/episodes --out /tmp/gpu-run --device $device --max-steps $steps \
    "${extra_train[@]}" --workers 4 --no-progress --no-tensorboard > "$out/train.log" 2>&1
echo "exit $? after $(( $(date +%s) - start )) s" | tee -a "$out/train.log"
tail -5 "$out/train.log"
cp /tmp/gpu-run/metrics.csv "$out/train-metrics.csv" 2>/dev/null
cp /tmp/gpu-run/spec.yaml "$out/train-spec.yaml" 2>/dev/null  # the resolved spec: what `auto` became

echo "== 2. where a training step goes"
timeout 60 $py bench/gpu/train_profile.py --device $device "${extra_profile[@]}" --out "$out/train-profile.txt" \
    2>&1 | grep -E "^(ours|wall time|device kernels)|Error"  # grep reads to the end: no broken pipe
echo "exit ${PIPESTATUS[0]}"

echo "== 3. the trained policy's chunk at batch 1 (a fresh one if training left no checkpoint)"
timeout 60 $py bench/gpu/chunk_latency.py /tmp/gpu-run --device $device --out "$out/chunk.json" 2>&1 | tail -20
echo "exit ${PIPESTATUS[0]}"

echo "== 4. soundact bench on $device"
timeout 270 $py -m soundact bench --device $device --no-sim --repeats 5 "${extra_bench[@]}" \
    --out "$out/performance-cuda.md" > /tmp/bench.log 2>&1
rc=$?
echo "exit $rc"
rm -f "$out/performance-cuda.json"  # the floors again, as in the report: the 8 files are all the machine may return
# the report holds the figures; the log, with its progress lines, is shown when it failed
if [ $rc -eq 0 ]; then grep -E "^\| (ours|lerobot)" "$out/performance-cuda.md" | head -60; else tail -40 /tmp/bench.log; fi

#!/usr/bin/env bash
# Run ON THE GPU MACHINE, from the repository root, after bench/gpu/prepare.sh filled .gpu/ here:
#   device run: command="bash bench/gpu/check.sh", carry=[".gpu"], timeout_s=570
# Three checks, each under its own time limit so one that hangs leaves the others their time:
#   1. paper-size `ours` trained for 300 steps in bf16 (precision auto) on CUDA: steps/s, the loss going down;
#   2. that run's action chunk at batch 1, eager and compiled (bench/gpu/chunk_latency.py);
#   3. soundact bench --device cuda --no-sim.
# Everything lands in $OUT (or bench/gpu-out without the device tool), 8 files (the device tool's limit); commit
# them under bench/gpu/ with the date and the GPU's name.
# A dry run on a CPU machine, to check the script itself:
#   DRY_RUN=1 bash bench/gpu/check.sh   (the project's .venv, cpu, 3 steps at batch 4, bench --quick)
set -uo pipefail
out=${OUT:-bench/gpu-out}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
if [ -n "${DRY_RUN:-}" ]; then
    py=.venv/bin/python device=cpu steps=3 extra_train=(--batch-size 4) extra_bench=(--quick)
    nvidia-smi() { echo "no GPU: a dry run on $(nproc) CPU cores"; }
else
    py=python3 device=cuda steps=300 extra_train=() extra_bench=()
    python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site .gpu/whl/*.whl \
        || { echo "installing the carried wheels failed"; exit 1; }
    export PYTHONPATH=$PWD/src:/tmp/site  # the wheel for its entry points; the code from this tree, even if newer
fi
{ date -u; nvidia-smi --query-gpu=name,memory.total,driver_version,clocks.max.sm --format=csv; nproc;
  $py -c "import torch, soundact; print('torch', torch.__version__, 'cuda', torch.version.cuda, torch.cuda.is_available() and torch.cuda.get_device_name(0)); print('soundact', soundact.__version__)"; } 2>&1 | tee "$out/env.txt"

echo "== 1. training: ours (paper size), $steps steps, precision auto (bf16 on a GPU that has it) on $device"
start=$(date +%s)
rm -rf /tmp/gpu-run
timeout 200 $py -m soundact train ours --data .gpu/episodes --out /tmp/gpu-run --device $device --max-steps $steps \
    "${extra_train[@]}" --workers 4 --no-progress --no-tensorboard > "$out/train.log" 2>&1
echo "exit $? after $(( $(date +%s) - start )) s" | tee -a "$out/train.log"
tail -5 "$out/train.log"
cp /tmp/gpu-run/metrics.csv "$out/train-metrics.csv" 2>/dev/null
cp /tmp/gpu-run/spec.yaml "$out/train-spec.yaml" 2>/dev/null  # the resolved spec: what `auto` became

echo "== 2. the trained policy's chunk at batch 1"
timeout 120 $py bench/gpu/chunk_latency.py /tmp/gpu-run --device $device --out "$out/chunk.json" 2>&1 | tail -30
echo "exit ${PIPESTATUS[0]}"

echo "== 3. soundact bench on CUDA"
timeout 220 $py -m soundact bench --device $device --no-sim --repeats 10 "${extra_bench[@]}" \
    --out "$out/performance-cuda.md" --no-progress > /tmp/bench.log 2>&1
rc=$?
echo "exit $rc"
# the report itself holds the figures (and takes 3 of the 8 files); the log is only shown when it failed
if [ $rc -eq 0 ]; then grep -E "^\| (ours|lerobot)" "$out/performance-cuda.md" | head -60; else tail -40 /tmp/bench.log; fi

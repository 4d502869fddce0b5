#!/usr/bin/env bash
# The GPU figures, in one go (about 8 minutes of GPU time, compile included): env throughput
# at 1, 256 and 4,096 envs; training throughput of the default case, of more envs, and of 8
# seeds vmapped against the sequential host loop (what seed_mode=auto should pick); device
# scaling where several GPUs are visible; the default run's wall time. Results go to
# benchmarks/results/gpu/. Run from the repository root after `pip install -e .` with a
# CUDA jax (`pip install -e . "jax[cuda12]"`).
set -euo pipefail
cd "$(dirname "$0")/.."
out=benchmarks/results/gpu
mkdir -p "$out"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$out/gpu.txt"
python benchmarks/env_throughput.py --envs 1 256 4096 --uavs 4 --out "$out/env_throughput.json"
python benchmarks/train_throughput.py --updates 2 --repeats 2 --out "$out/train_throughput.json" \
    --only num_envs=256 num_envs=4096 num_seeds=8 num_seeds=8,seed_mode=vmap
gpus=$(python -c "import jax; print(jax.local_device_count())")
if [ "$gpus" -gt 1 ]; then
    python benchmarks/scaling.py --devices 1 "$gpus" --envs-per-device 256 4096 \
        --out "$out/scaling.json"
fi
# The default run, whole (2M env steps); stopped with a checkpoint if it overruns 5 minutes.
start=$(date +%s)
timeout --signal=INT 300 python -m jaxuav.train --out "$out/default-run" --no-progress \
    | tail -3 || true
echo "default run wall time: $(( $(date +%s) - start )) s" | tee "$out/default_run.txt"

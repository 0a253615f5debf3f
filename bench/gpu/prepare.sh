#!/usr/bin/env bash
# Run on a CPU machine with the project's .venv and a package index, before the GPU machine is used:
# fills .gpu/ (git-ignored) with what bench/gpu/check.sh needs on the GPU machine, which reaches no index:
#   .gpu/whl/      soundact's wheel and the wheels of its dependencies that machine's image lacks (CPython 3.12)
#   .gpu/episodes  a small paper-size (224 px) demonstration set from the simulator
# Then copy the checkout with .gpu/ to the GPU machine and run bash bench/gpu/check.sh there (bench/gpu/README.md).
set -euo pipefail
cd "$(dirname "$0")/../.."
py=.venv/bin/python
rm -rf .gpu/whl && mkdir -p .gpu/whl
"$py" -m pip wheel -q --no-deps --no-build-isolation -w .gpu/whl .
# The GPU image (Python 3.12, torch, torchaudio, torchvision, timm, numpy, scipy, safetensors, pyyaml, tqdm,
# matplotlib, pillow, huggingface-hub ...) lacks these; the versions are the ones soundact's tests ran with.
# MuJoCo and gymnasium are left out: training and the bench's --no-sim rows never import them.
platforms=()
for n in 1 2014 2_17 2_24 2_27 2_28 2_31 2_34; do
    case $n in 1|2014) platforms+=(--platform "manylinux${n}_x86_64") ;; *) platforms+=(--platform "manylinux_${n}_x86_64") ;; esac
done
"$py" -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp "${platforms[@]}" \
    -d .gpu/whl annotated-types==0.8.0 diffusers==0.43.0 donfig==0.8.1.post1 google-crc32c==1.9.1 \
    numcodecs==0.16.6 pydantic==2.14.4 pydantic-core==2.50.5 typing-inspection==0.4.5 typing-extensions==4.16.0 \
    soundfile==0.14.0 cffi==2.1.1 pycparser==3.12 zarr==3.1.6
# (typing-extensions: pydantic-core needs a newer one than the image may have; importlib-metadata, which diffusers
# declares, is left out: on Python 3.12 diffusers uses the standard library's)
if [ ! -d .gpu/episodes ]; then  # collected aside and moved, so an interrupted collect is never taken for a whole one
    rm -rf .gpu/episodes.partial
    MUJOCO_GL=${MUJOCO_GL:-egl} .venv/bin/soundact sim collect --out .gpu/episodes.partial --episodes 8 \
        --image-size 224 --no-progress
    mv .gpu/episodes.partial .gpu/episodes
fi
du -sh .gpu/whl .gpu/episodes
echo "ready: run bash bench/gpu/check.sh on the GPU machine, with .gpu/ copied along"

#!/bin/bash
# The wheels scripts/gpu_checks.sh needs on the device machine and its image lacks (Python 3.12, x86-64;
# the image has torch, numpy, pytest, tqdm, imageio, packaging, onnx, tensorboard), into .whl/ (about
# 15 MB; ignored through .git/info/exclude). Versions: those of this checkout's environment.
set -eu
cd "$(dirname "$0")/.."
grep -qx "/.whl/" "$(git rev-parse --git-common-dir)/info/exclude" 2>/dev/null \
  || echo "/.whl/" >> "$(git rev-parse --git-common-dir)/info/exclude"
rm -rf .whl
python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
  --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 \
  --platform manylinux2014_x86_64 -d .whl \
  gymnasium==1.4.0 farama-notifications==0.0.6 mujoco==4.1.0 mujoco-core==4.1.0 glfw==2.11.1 pyopengl==4.0.0 \
  rsl-rl-lib==5.4.2 tensordict==0.15.7 pyvers==0.2.3 GitPython==3.2.1 gitdb==4.0.12 smmap==5.0.3
du -sh .whl

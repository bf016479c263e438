#!/usr/bin/env bash
# System packages the build needs: FFmpeg's libraries (AV1 decode via libdav1d, AV1/H.264/HEVC
# encode via libsvtav1/libx264/libx265) and libclang for ffmpeg-sys-next's bindgen.
# Installs them with apt-get when missing; does nothing when they are present.
set -euo pipefail
need=()
pkg-config --exists libavcodec libavformat libavutil libswscale 2>/dev/null || need+=(libavcodec-dev libavformat-dev libavutil-dev libswscale-dev)
command -v pkg-config >/dev/null || need+=(pkg-config)
ls /usr/lib/llvm-*/lib/libclang*.so* >/dev/null 2>&1 || ls /usr/lib/x86_64-linux-gnu/libclang*.so* >/dev/null 2>&1 || need+=(libclang-dev)
if [ ${#need[@]} -gt 0 ]; then
  sudo=""
  [ "$(id -u)" -eq 0 ] || sudo="sudo"
  echo "installing: ${need[*]}" >&2
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${need[@]}" pkg-config >&2
fi

# Python with h5py for the HDF5 interoperability test (files written by h5py read here, and ours
# read by h5py). Kept outside the clone.
py="${R2E_PY_VENV:-$HOME/.cache/r2e2r-py}"
if ! "$py/bin/python" -c "import h5py, numpy" >/dev/null 2>&1; then
  echo "creating $py with h5py" >&2
  python3 -m venv "$py" >&2
  "$py/bin/pip" install -q h5py numpy >&2
fi

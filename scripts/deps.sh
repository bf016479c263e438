#!/usr/bin/env bash
# System packages the build and the tests need, installed with apt-get only when missing:
#   - FFmpeg's development libraries (found by ffmpeg-sys-next through pkg-config:
#     libavcodec, libavformat, libavutil, libswscale), with the codecs the project uses at run
#     time (libdav1d decode; libsvtav1, libx264, libx265 encode; Debian's libavcodec links all four),
#   - libclang for ffmpeg-sys-next's bindgen: a file bindgen loads (libclang.so, libclang-N.so,
#     libclang.so.N or libclang-N.so.N; libclang-cpp.so.N is another library and does not count)
#     and clang's own headers (lib/clang/<v>/include/stddef.h) that bindgen parses with,
#   - pkg-config, and Python's venv module,
# then a Python venv outside the clone with h5py and NumPy (the interoperability tests).
#
# and, with --lerobot, the real LeRobot clients in two more venvs outside the clone, for the
# tests that load what we write: lerobot 0.4.4 (the v3.0 format) with the lerobot-doctor dataset
# checker, and lerobot 0.3.3 (v2.1); ~8 GB each with torch.
#
#   bash scripts/deps.sh            install what is missing
#   bash scripts/deps.sh --lerobot  also the LeRobot venv (what scripts/test.sh uses)
#   bash scripts/deps.sh --vulkan   also Mesa's lavapipe (a Vulkan driver on the CPU) and the Vulkan
#                                   loader, for the wgpu parity tests (scripts/wgpu_parity.sh)
#   bash scripts/deps.sh --tch      also tcmalloc (libtcmalloc-minimal4), which tch builds link in place
#                                   of glibc's malloc where it is present (models/build.rs)
#   bash scripts/deps.sh --slurm    also Slurm (slurm-wlm: slurmctld, slurmd, the clients) and munge, for
#                                   the single-node cluster of the scheduler test (scripts/slurm)
#   bash scripts/deps.sh --dry-run  print the packages that would be installed (one line), install nothing
#
# R2E_DEPS_ROOT=DIR makes every check look under DIR instead of / (library folders, pkg-config
# folders, headers): the test suite runs --dry-run against fake roots.
set -euo pipefail
dry=0
lerobot=0
vulkan=0
tch=0
slurm=0
for a in "$@"; do
  case "$a" in
    --dry-run) dry=1 ;;
    --lerobot) lerobot=1 ;;
    --vulkan) vulkan=1 ;;
    --tch) tch=1 ;;
    --slurm) slurm=1 ;;
    *) echo "deps.sh: unknown option $a (--dry-run, --lerobot, --vulkan, --tch, --slurm)" >&2; exit 2 ;;
  esac
done
root="${R2E_DEPS_ROOT:-}"

# The folders clang-sys searches on Linux, under the root.
lib_dirs() {
  local d
  for d in "$root"/usr/local/llvm*/lib* "$root"/usr/local/lib*/*/* "$root"/usr/local/lib*/* "$root"/usr/local/lib* \
    "$root"/usr/lib*/*/* "$root"/usr/lib*/* "$root"/usr/lib*; do
    [ -d "$d" ] && echo "$d"
  done
  if [ -z "$root" ] && [ -n "${LIBCLANG_PATH:-}" ]; then echo "$LIBCLANG_PATH"; fi
}

# A libclang that bindgen loads: the four name patterns it tries, libclang-cpp excluded.
have_libclang() {
  local d f n
  while read -r d; do
    for f in "$d"/libclang.so "$d"/libclang.so.* "$d"/libclang-*.so "$d"/libclang-*.so.*; do
      [ -e "$f" ] || continue
      n=$(basename "$f")
      case "$n" in libclang-cpp*) continue ;; esac
      return 0
    done
  done < <(lib_dirs)
  return 1
}

have_clang_headers() {
  local f
  for f in "$root"/usr/lib/llvm-*/lib/clang/*/include/stddef.h "$root"/usr/lib/clang/*/include/stddef.h \
    "$root"/usr/local/lib/clang/*/include/stddef.h; do
    [ -e "$f" ] && return 0
  done
  return 1
}

have_pkgconfig_modules() {
  command -v pkg-config >/dev/null || return 1
  if [ -n "$root" ]; then
    PKG_CONFIG_SYSROOT_DIR="$root" PKG_CONFIG_LIBDIR="$root/usr/lib/x86_64-linux-gnu/pkgconfig:$root/usr/lib/pkgconfig:$root/usr/share/pkgconfig" \
      pkg-config --exists libavcodec libavformat libavutil libswscale 2>/dev/null
  else
    pkg-config --exists libavcodec libavformat libavutil libswscale 2>/dev/null
  fi
}

need=()
if [ -n "$root" ]; then
  [ -e "$root/usr/bin/pkg-config" ] || need+=(pkg-config)
else
  command -v pkg-config >/dev/null || need+=(pkg-config)
fi
have_pkgconfig_modules || need+=(libavcodec-dev libavformat-dev libavutil-dev libswscale-dev)
{ have_libclang && have_clang_headers; } || need+=(libclang-dev)
if [ "$vulkan" -eq 1 ]; then
  # lavapipe's ICD manifest (mesa-vulkan-drivers) and the loader wgpu opens (libvulkan1).
  compgen -G "$root/usr/share/vulkan/icd.d/lvp_icd*.json" >/dev/null || need+=(mesa-vulkan-drivers)
  compgen -G "$root/usr/lib/*/libvulkan.so.1" >/dev/null || compgen -G "$root/usr/lib/libvulkan.so.1" >/dev/null ||
    need+=(libvulkan1)
fi
if [ "$tch" -eq 1 ]; then
  # The library models/build.rs links into tch builds (in Debian's folders, which it searches).
  compgen -G "$root/usr/lib/*/libtcmalloc_minimal.so.4" >/dev/null ||
    compgen -G "$root/usr/lib/libtcmalloc_minimal.so.4" >/dev/null || need+=(libtcmalloc-minimal4)
fi
if [ "$slurm" -eq 1 ]; then
  # The daemons and clients (slurm-wlm pulls slurmctld, slurmd and slurm-client) and munged.
  for b in slurmctld slurmd sbatch; do
    [ -x "$root/usr/sbin/$b" ] || [ -x "$root/usr/bin/$b" ] || { need+=(slurm-wlm); break; }
  done
  [ -x "$root/usr/sbin/munged" ] || need+=(munge)
fi
if [ -z "$root" ]; then
  python3 -c "import venv, ensurepip" >/dev/null 2>&1 || need+=(python3-venv)
fi

if [ "$dry" -eq 1 ]; then
  echo "${need[*]}"
  exit 0
fi

if [ ${#need[@]} -gt 0 ]; then
  sudo=""
  [ "$(id -u)" -eq 0 ] || sudo="sudo"
  echo "deps.sh: installing ${need[*]}" >&2
  $sudo apt-get update -qq >&2
  # apt's own chatter (package lists, debconf's note without apt-utils) stays out of the way.
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null 2> >(grep -v '^debconf:' >&2)
  have_libclang || { echo "deps.sh: libclang-dev installed but no libclang.so that bindgen loads was found" >&2; exit 1; }
fi

# Python with h5py and NumPy for the interoperability tests (files written by h5py and NumPy read
# here, and ours read by them). Kept outside the clone.
py="${R2E_PY_VENV:-$HOME/.cache/r2e2r-py}"
if ! "$py/bin/python" -c "import h5py, numpy" >/dev/null 2>&1; then
  echo "deps.sh: creating $py with h5py and numpy" >&2
  python3 -m venv "$py" >&2
  "$py/bin/pip" install -q h5py numpy >&2
fi

# LeRobot 0.4.4 (the latest for Python 3.11; v3.0 datasets). Its own video decoder (torchcodec)
# does not load against Debian's FFmpeg; the tests read through LeRobot's PyAV backend.
if [ "$lerobot" -eq 1 ]; then
  lr="${R2E_LEROBOT3_VENV:-$HOME/.cache/r2e2r-lerobot3}"
  if ! "$lr/bin/python" -c "import lerobot.datasets.lerobot_dataset, av" >/dev/null 2>&1; then
    echo "deps.sh: creating $lr with lerobot==0.4.4 (several GB; once)" >&2
    python3 -m venv "$lr" >&2
    "$lr/bin/pip" install -q "lerobot==0.4.4" >&2
  fi
  # lerobot 0.3.3 (the v2.1 format that openpi and GR00T load) needs its own venv.
  lr2="${R2E_LEROBOT2_VENV:-$HOME/.cache/r2e2r-lerobot2}"
  if ! "$lr2/bin/python" -c "import lerobot.datasets.lerobot_dataset, av" >/dev/null 2>&1; then
    echo "deps.sh: creating $lr2 with lerobot==0.3.3 (several GB; once)" >&2
    python3 -m venv "$lr2" >&2
    "$lr2/bin/pip" install -q "lerobot==0.3.3" >&2
  fi
  # lerobot-doctor: the dataset checker the tests run on what `infer run` writes.
  if [ ! -x "$lr/bin/lerobot-doctor" ]; then
    echo "deps.sh: adding lerobot-doctor==0.2.0 to $lr" >&2
    "$lr/bin/pip" install -q "lerobot-doctor==0.2.0" >&2
  fi
fi

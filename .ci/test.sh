#!/usr/bin/env bash
# The test suite on a fresh machine: installs what the tests need (Mesa's lavapipe Vulkan driver for
# rendering without a GPU, the Khronos glTF-Validator from npm pinned by tests/gltf/package-lock.json),
# then runs every test of the workspace.
set -euo pipefail
cd "$(dirname "$0")/.."
if ! ldconfig -p 2>/dev/null | grep -q 'libvulkan_lvp\|libvulkan.so.1' || ! ls /usr/share/vulkan/icd.d/lvp_icd*.json >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ]; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends mesa-vulkan-drivers libvulkan1 >/dev/null
  else
    echo "rendering tests need Mesa's Vulkan driver: sudo apt-get install mesa-vulkan-drivers libvulkan1" >&2
  fi
fi
if ! command -v node >/dev/null 2>&1; then
  echo "node is required for the glTF validation tests (apt-get install nodejs npm)" >&2
  exit 1
fi
# EGL and Vulkan loaders want a private runtime directory.
if [ -z "${XDG_RUNTIME_DIR:-}" ] || [ ! -d "${XDG_RUNTIME_DIR}" ]; then
  export XDG_RUNTIME_DIR="$(mktemp -d)"
  chmod 700 "$XDG_RUNTIME_DIR"
fi
npm ci --prefix tests/gltf --no-audit --no-fund --loglevel=error
cargo test --workspace

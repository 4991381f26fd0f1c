#!/usr/bin/env bash
# Idempotent setup: local virtual environment, the suite installed editable with
# its dev extras, and (on a GPU-less Debian 12 machine, as root) Mesa's lavapipe
# Vulkan driver from bookworm-backports, which SAPIEN needs to render.
# Usage: scripts/setup.sh            (safe to run again; does nothing once done)
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${VENV:-.venv}"
PY="${PYTHON:-python3.11}"
command -v "$PY" >/dev/null 2>&1 || PY=python3
STAMP="$VENV/.setup-stamp"
WANT="$(cat pyproject.toml scripts/setup.sh | sha256sum | cut -d' ' -f1)"

log() { printf '[setup] %s\n' "$*" >&2; }

if [[ ! -x "$VENV/bin/python" ]]; then
  log "creating virtual environment $VENV with $("$PY" --version)"
  "$PY" -m venv "$VENV"
fi
if [[ ! -f "$STAMP" || "$(cat "$STAMP")" != "$WANT" ]]; then
  log "installing torch==2.13.0 (CPU wheel) first, then the suite with [dev] extras"
  "$VENV/bin/python" -m pip install -q --upgrade pip
  # A bare `torch` requirement would pull a multi-GB CUDA build; pin the CPU wheel first.
  "$VENV/bin/python" -m pip install -q "torch==2.13.0"
  "$VENV/bin/python" -m pip install -q -e ".[dev]"
  echo "$WANT" > "$STAMP"
fi

vulkan_ok() {
  "$VENV/bin/python" - <<'PY' >/dev/null 2>&1
import sapien
sapien.render.RenderSystem()
PY
}

if ! vulkan_ok; then
  log "SAPIEN finds no Vulkan rendering device"
  if [[ "$(id -u)" == 0 ]] && grep -q 'VERSION_CODENAME=bookworm' /etc/os-release 2>/dev/null; then
    log "installing Mesa lavapipe (software Vulkan, Mesa >= 24.3) from bookworm-backports"
    if ! grep -rqs 'bookworm-backports' /etc/apt/sources.list /etc/apt/sources.list.d/; then
      cat > /etc/apt/sources.list.d/bookworm-backports.sources <<'SRC'
Types: deb
URIs: http://deb.debian.org/debian
Suites: bookworm-backports
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
SRC
    fi
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq -t bookworm-backports mesa-vulkan-drivers libvulkan1 >/dev/null
  else
    cat >&2 <<'MSG'
[setup] ERROR: no Vulkan device for SAPIEN, and this script can only fix that as root on Debian 12.
  With an NVIDIA GPU: install the NVIDIA driver (it ships the Vulkan ICD) and libvulkan1.
  Without a GPU: install Mesa's lavapipe from Mesa 24.3 or newer (package mesa-vulkan-drivers;
  SAPIEN needs VK_KHR_external_semaphore_fd, which older Mesa lacks), then rerun this script.
MSG
    exit 1
  fi
  vulkan_ok || { log "ERROR: still no Vulkan device after installing Mesa lavapipe"; exit 1; }
fi
# Headless Chromium, for the report's browser test (tests/test_report.py), from Debian's packages.
if ! command -v chromium >/dev/null 2>&1; then
  if [[ "$(id -u)" == 0 ]] && grep -q 'VERSION_CODENAME=bookworm' /etc/os-release 2>/dev/null; then
    log "installing chromium (Debian's package) for the report's browser test"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq chromium >/dev/null
  else
    log "no chromium: the report's browser test will be skipped (install Debian's chromium)"
  fi
fi
log "ready: $("$VENV/bin/python" -c 'import sapien; print(sapien.render.get_device_summary().strip().splitlines()[0] if sapien.render.get_device_summary().strip() else "")')"

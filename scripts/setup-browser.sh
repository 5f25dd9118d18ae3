#!/usr/bin/env bash
# Installs what the workbench's browser tests need beyond .venv: Debian's chromium package
# (Playwright drives it through executable_path; no browser download). Safe to run again.
# Needs root or sudo for apt-get; elsewhere it says what to install and exits non-zero.
set -euo pipefail
if command -v chromium >/dev/null 2>&1; then
  exit 0
fi
SUDO=""
if [ "$(id -u)" != 0 ]; then
  if command -v sudo >/dev/null 2>&1; then SUDO=sudo; else
    echo "[setup] the browser tests need Debian's chromium: apt-get install chromium" >&2
    exit 1
  fi
fi
echo "[setup] installing Debian's chromium for the browser tests"
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends chromium \
  >/dev/null
command -v chromium >/dev/null

#!/usr/bin/env bash
# What tests/foxglove/test_foxglove_browser.py needs: Debian's chromium (headless, WebGL2 through
# SwiftShader), node and npm, and the npm packages pinned in tests/browser/package-lock.json
# (Foxglove Studio's web bundle @foxglove/studio-base 1.48.0, React 17, puppeteer-core without its
# own browser download, @foxglove/ws-protocol 0.8.0). Idempotent: a second run checks and exits.
set -euo pipefail
cd "$(dirname "$0")/.."
SUDO=""
if [ "$(id -u)" != 0 ]; then SUDO="sudo"; fi
apt_install() {
  echo "setup_browser: apt-get install $*"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "$@" >/dev/null
}
if ! command -v chromium >/dev/null; then apt_install chromium; fi
if ! command -v node >/dev/null || ! command -v npm >/dev/null; then apt_install nodejs npm; fi
stamp=tests/browser/node_modules/.installed-package-lock.json
if ! cmp -s tests/browser/package-lock.json "$stamp"; then
  echo "setup_browser: npm ci in tests/browser"
  (cd tests/browser && PUPPETEER_SKIP_DOWNLOAD=1 npm ci --no-audit --no-fund --loglevel=error)
  cp tests/browser/package-lock.json "$stamp"
fi
echo "setup_browser: done ($(chromium --version 2>/dev/null | head -1); node $(node --version))"

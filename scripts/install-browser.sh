#!/usr/bin/env bash
# Install what the browser tests need: Debian's chromium + chromium-driver and Selenium (idempotent).
#
# Usage: bash scripts/install-browser.sh [PYTHON]
#   PYTHON defaults to $VIRTUAL_ENV/bin/python, else ./.venv/bin/python, else python3.
# Never downloads a browser build of its own: the browser and driver come from Debian's packages.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
py="${1:-}"
if [[ -z "$py" ]]; then
  if [[ -n "${VIRTUAL_ENV:-}" && -x "$VIRTUAL_ENV/bin/python" ]]; then
    py="$VIRTUAL_ENV/bin/python"
  elif [[ -x "$here/.venv/bin/python" ]]; then
    py="$here/.venv/bin/python"
  else
    py="python3"
  fi
fi

if [[ -x /usr/bin/chromium && -x /usr/bin/chromedriver ]]; then
  echo "install-browser: chromium present: $(/usr/bin/chromium --version 2>/dev/null || echo '?')"
else
  if [[ "$(id -u)" != "0" ]]; then
    sudo_cmd="sudo"
  else
    sudo_cmd=""
  fi
  export DEBIAN_FRONTEND=noninteractive
  pkgs=(chromium chromium-driver fonts-dejavu-core)
  # Try without refreshing the lists first (fast when they are current), then refresh once.
  if ! $sudo_cmd apt-get install -y -q --no-install-recommends "${pkgs[@]}"; then
    $sudo_cmd apt-get update -q
    $sudo_cmd apt-get install -y -q --no-install-recommends "${pkgs[@]}"
  fi
  echo "install-browser: installed $(/usr/bin/chromium --version 2>/dev/null || echo chromium)"
fi

if "$py" -c "import selenium" 2>/dev/null; then
  echo "install-browser: selenium present: $("$py" -c 'import selenium; print(selenium.__version__)')"
else
  "$py" -m pip install -q "selenium>=4.20"
  echo "install-browser: installed selenium $("$py" -c 'import selenium; print(selenium.__version__)')"
fi

#!/usr/bin/env bash
# Set up everything the project needs, idempotently: Debian packages, then the .venv.
set -euo pipefail
cd "$(dirname "$0")/.."

# --- system packages -------------------------------------------------------
missing=()
while read -r pkg; do
  [[ -z "$pkg" || "$pkg" == \#* ]] && continue
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done < scripts/system-packages.txt
if ((${#missing[@]})); then
  if [[ $(id -u) -eq 0 ]]; then apt=(apt-get)
  elif command -v sudo >/dev/null && sudo -n true 2>/dev/null; then apt=(sudo apt-get)
  else
    echo "setup: missing system packages: ${missing[*]}" >&2
    echo "setup: install them as root: apt-get install ${missing[*]}" >&2
    exit 1
  fi
  echo "setup: installing system packages: ${missing[*]}"
  DEBIAN_FRONTEND=noninteractive "${apt[@]}" update -qq
  DEBIAN_FRONTEND=noninteractive "${apt[@]}" install -y -qq --no-install-recommends "${missing[@]}"
fi

# --- Python environment ----------------------------------------------------
PYTHON=${PYTHON:-python3}
if [[ ! -x .venv/bin/python ]]; then
  echo "setup: creating .venv"
  "$PYTHON" -m venv .venv
fi
stamp=.venv/.assemblage-installed
want=$(sha256sum pyproject.toml | cut -d' ' -f1)
if [[ ! -f $stamp || "$(cat "$stamp")" != "$want" ]]; then
  echo "setup: installing Python packages into .venv"
  .venv/bin/python -m pip install -q --upgrade pip
  # Blender (bpy 4.5, the extra `blender`: .blend export, Cycles and their tests) has wheels for
  # Python 3.11 only; elsewhere the rest is installed and its tests are skipped with the reason.
  extras=test,bench
  if .venv/bin/python -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
    extras=$extras,blender
  else
    echo "setup: Blender's bpy 4.5 needs Python 3.11, not $(.venv/bin/python -c 'import platform; print(platform.python_version())'):" \
      "the extra 'blender' (.blend export, --renderer cycles) is left out; use PYTHON=python3.11 make setup" >&2
  fi
  .venv/bin/python -m pip install -q -e ".[$extras]"
  echo "$want" > "$stamp"
fi

# --- Node.js tools: the Khronos glTF-Validator of the export tests ------------
# Debian's nodejs + npm only when node or npm is missing: a Node.js already there (NodeSource's
# bundles npm and conflicts with Debian's npm package) is used as it is.
if ! command -v node >/dev/null || ! command -v npm >/dev/null; then
  if [[ $(id -u) -eq 0 ]]; then apt=(apt-get)
  elif command -v sudo >/dev/null && sudo -n true 2>/dev/null; then apt=(sudo apt-get)
  else
    echo "setup: Node.js is missing; install it as root: apt-get install nodejs npm" >&2
    exit 1
  fi
  echo "setup: installing system packages: nodejs npm"
  DEBIAN_FRONTEND=noninteractive "${apt[@]}" update -qq
  DEBIAN_FRONTEND=noninteractive "${apt[@]}" install -y -qq --no-install-recommends nodejs npm
fi
tools_stamp=tools/node_modules/.assemblage-installed
tools_want=$(sha256sum tools/package-lock.json | cut -d' ' -f1)
if [[ ! -f $tools_stamp || "$(cat "$tools_stamp")" != "$tools_want" ]]; then
  echo "setup: installing Node.js tools into tools/node_modules"
  npm ci --prefix tools --no-audit --no-fund --loglevel=error
  echo "$tools_want" > "$tools_stamp"
fi

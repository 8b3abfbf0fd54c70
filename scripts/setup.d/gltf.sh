#!/usr/bin/env bash
# The npm packages of tools/gltf-check (Khronos glTF validator, three.js, puppeteer-core), exactly as locked in
# its package-lock.json, for tests/gltf_take.rs. Installs Debian's nodejs and npm first when there is no npm
# (a Node.js from elsewhere, e.g. NodeSource, is used as it is). Idempotent: skips npm ci when node_modules
# already matches the lockfile.
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
dir="$root/tools/gltf-check"
if ! command -v npm >/dev/null 2>&1; then
  if [ "$(id -u)" -ne 0 ]; then SUDO=sudo; else SUDO=; fi
  echo "setup gltf: installing nodejs and npm"
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get -o DPkg::Lock::Timeout=600 update -q
  $SUDO apt-get -o DPkg::Lock::Timeout=600 install -y -q --no-install-recommends nodejs npm
fi
installed="$dir/node_modules/.package-lock.json"
if [ -f "$installed" ] && [ "$installed" -nt "$dir/package-lock.json" ] \
  && [ -d "$dir/node_modules/gltf-validator" ] && [ -d "$dir/node_modules/three" ] \
  && [ -d "$dir/node_modules/puppeteer-core" ]; then
  echo "setup gltf: tools/gltf-check/node_modules up to date"
  exit 0
fi
echo "setup gltf: npm ci in tools/gltf-check"
# puppeteer-core downloads no browser (the tests use Debian's chromium).
(cd "$dir" && npm ci --no-audit --no-fund)

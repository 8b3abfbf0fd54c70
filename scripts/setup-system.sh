#!/usr/bin/env bash
# Installs the Debian packages listed in scripts/apt-packages.txt (and any scripts/apt-packages.d/*.txt).
# Enables the contrib and non-free components first (the mbrola voices live there). Idempotent.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
if [ "$(id -u)" -ne 0 ]; then SUDO=sudo; else SUDO=; fi

wanted=$(cat "$here"/apt-packages.txt "$here"/apt-packages.d/*.txt 2>/dev/null | sed 's/#.*//' | tr -s ' \t' '\n' | grep -v '^$' | sort -u)
missing=()
for p in $wanted; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -eq 0 ]; then
  echo "setup-system: all ${#wanted} Debian packages present"
  exit 0
fi

# contrib + non-free (deb822 sources on Debian 12+, classic sources.list otherwise)
if [ -f /etc/apt/sources.list.d/debian.sources ]; then
  if ! grep -q 'non-free' /etc/apt/sources.list.d/debian.sources; then
    $SUDO sed -i -E 's/^Components: main$/Components: main contrib non-free/; s/^Components: main non-free-firmware$/Components: main contrib non-free non-free-firmware/' /etc/apt/sources.list.d/debian.sources
  fi
elif [ -f /etc/apt/sources.list ] && ! grep -q 'contrib' /etc/apt/sources.list; then
  $SUDO sed -i -E 's/^(deb .* main)$/\1 contrib non-free/' /etc/apt/sources.list
fi
echo "setup-system: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
# apt may be busy (another setup running): wait for the lock instead of failing.
$SUDO apt-get -o DPkg::Lock::Timeout=600 update -q
$SUDO apt-get -o DPkg::Lock::Timeout=600 install -y -q --no-install-recommends "${missing[@]}"

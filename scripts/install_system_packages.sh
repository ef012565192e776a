#!/usr/bin/env bash
# Installs the Debian packages the build needs, only those missing (Debian 12: Embree 3; Debian 13: Embree 4).
set -euo pipefail
packages=(libembree-dev libtbb-dev cmake g++ nodejs)  # nodejs: tests/farm runs the Flamenco job type
missing=()
for p in "${packages[@]}" "$@"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
[ ${#missing[@]} -eq 0 ] && exit 0
echo "installing system packages: ${missing[*]}"
sudo=""; [ "$(id -u)" -eq 0 ] || sudo="sudo"
$sudo apt-get update -qq
DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}"

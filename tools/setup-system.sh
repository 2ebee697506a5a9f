#!/usr/bin/env bash
# System packages that two tests need, from Debian's archive (run as root; CI calls it):
#   chromium, chromium-driver   the MLflow UI test drives the real UI in a headless browser
#   slurm-wlm, munge, slurmdbd, mariadb-server   the cluster test runs a one-node SLURM cluster
# Idempotent: installs only what is missing. Without root it says what to install and stops.
set -euo pipefail
packages=(chromium chromium-driver slurm-wlm slurmdbd munge mariadb-server)
missing=()
for package in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$package" 2>/dev/null | grep -q "install ok installed" ||
    missing+=("$package")
done
[ ${#missing[@]} -eq 0 ] && exit 0
if [ "$(id -u)" -ne 0 ]; then
  echo "setup-system: missing ${missing[*]}; install them with:" >&2
  echo "  sudo apt-get install -y ${missing[*]}" >&2
  exit 1
fi
echo "setup-system: installing ${missing[*]}" >&2
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
# no service starts at install time: the tests start what they need themselves
printf '#!/bin/sh\nexit 101\n' > /usr/sbin/policy-rc.d
chmod +x /usr/sbin/policy-rc.d
trap 'rm -f /usr/sbin/policy-rc.d' EXIT
apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
echo "setup-system: done" >&2

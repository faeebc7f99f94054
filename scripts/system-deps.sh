#!/usr/bin/env bash
# Installs the system libraries the Python wheels need but do not ship. open3d's wheel links
# libusb-1.0 (libusb-1.0.so.0). As root on Debian/Ubuntu we install it; otherwise we say what to run.
set -euo pipefail
need=()
if ! /sbin/ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then need+=(libusb-1.0-0); fi
if ! /sbin/ldconfig -p 2>/dev/null | grep -q 'libgomp.so.1'; then need+=(libgomp1); fi
[ ${#need[@]} -eq 0 ] && exit 0
if command -v apt-get >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ]; then
    echo "installing system libraries: ${need[*]}"
    apt-get update -qq >/dev/null
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" >/dev/null
    exit 0
  fi
  if command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
    sudo apt-get update -qq >/dev/null
    sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" >/dev/null
    exit 0
  fi
  echo "silmocap needs system libraries ${need[*]}: run  sudo apt-get install ${need[*]}  then make setup again" >&2
  exit 1
fi
echo "silmocap needs system libraries ${need[*]} (libusb-1.0 for open3d): install them with your system's package manager (e.g. dnf install libusb1, brew install libusb), then make setup again" >&2
exit 1

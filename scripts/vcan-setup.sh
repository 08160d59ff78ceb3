#!/usr/bin/env bash
# Create SocketCAN virtual interfaces for a bench on a Linux host (needs root).
# Idempotent: an interface that already exists is only brought up.
set -euo pipefail

usage() {
    cat <<USAGE
usage: sudo $(basename "$0") [-h] [NAME ...]

Create and bring up SocketCAN vcan interfaces (default: vcan0 vcan1 vcan2).
Loads the vcan kernel module first. Running it again is harmless.

Then point a bench or the controller at one:  -i socketcan -c vcan0
USAGE
}

if [[ ${1:-} == "-h" || ${1:-} == "--help" ]]; then
    usage
    exit 0
fi

names=("$@")
if [[ ${#names[@]} -eq 0 ]]; then
    names=(vcan0 vcan1 vcan2)
fi

for name in "${names[@]}"; do
    if [[ ! $name =~ ^[A-Za-z0-9_.-]{1,15}$ ]]; then
        echo "$(basename "$0"): invalid interface name '$name' (1-15 of A-Z a-z 0-9 _ . -)" >&2
        exit 2
    fi
done

if [[ $(id -u) -ne 0 ]]; then
    echo "$(basename "$0"): must run as root (try: sudo $0 ${names[*]})" >&2
    exit 1
fi

if ! modprobe vcan; then
    echo "$(basename "$0"): cannot load the vcan kernel module; this kernel has no vcan support." >&2
    echo "Use the loopback bridge instead: hil bridge, then -i remote -c ws://127.0.0.1:PORT/" >&2
    exit 1
fi

for name in "${names[@]}"; do
    if [[ -e /sys/class/net/$name ]]; then
        # ARPHRD_CAN = 280: vcan (or a real CAN controller); anything else is not ours.
        if [[ $(cat "/sys/class/net/$name/type") != "280" ]]; then
            echo "$(basename "$0"): $name exists and is not a CAN interface; leaving it alone" >&2
            exit 1
        fi
        echo "$name: exists"
    else
        ip link add dev "$name" type vcan
        echo "$name: created"
    fi
    ip link set up "$name"
    echo "$name: up"
done

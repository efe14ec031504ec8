"""Run inside a private network namespace (``unshare -n``): give it a veth pair as its only
non-loopback interface, start one command, and count the RTPS packets that leave through the
veth while it runs. Prints one JSON line: {"frames": N, "rtps": N, "rtps_multicast": N, ...}.

Nothing here touches the machine's real interfaces: the namespace has none of them, and the
veth pair lives and dies with the namespace.

Usage: python capture_rtps.py SECONDS -- COMMAND [ARG...]
(the command gets this process's environment as it is: the caller decides on
ROS_AUTOMATIC_DISCOVERY_RANGE).
"""

from __future__ import annotations

import json
import os
import select
import signal
import socket
import subprocess
import sys
import time

VETH, PEER = 'idrrl0', 'idrrl1'
ETH_P_ALL = 0x0003
RTPS_MAGIC = b'RTPS'


def _ip(*args: str) -> None:
    subprocess.run(['ip', *args], check=True, capture_output=True, timeout=10)


def setup() -> None:
    # Asked over netlink (ip), not /sys/class/net: sysfs shows the mount's namespace.
    links = subprocess.run(['ip', '-o', 'link', 'show'], check=True, capture_output=True,
                           text=True, timeout=10).stdout.splitlines()
    names = [line.split(':')[1].strip().split('@')[0] for line in links if ':' in line]
    others = sorted(n for n in names if n != 'lo')
    if others:
        sys.exit(f'capture_rtps: refusing to run: this namespace has interfaces besides lo '
                 f'({", ".join(others)}): run it under unshare -n')
    _ip('link', 'set', 'lo', 'up')
    _ip('link', 'add', VETH, 'type', 'veth', 'peer', 'name', PEER)
    _ip('addr', 'add', '10.213.0.1/24', 'dev', VETH)
    _ip('addr', 'add', '10.213.0.2/24', 'dev', PEER)
    _ip('link', 'set', VETH, 'up')
    _ip('link', 'set', PEER, 'up')
    # A default and a multicast route through the veth: what a machine's LAN interface has.
    _ip('route', 'add', 'default', 'dev', VETH)
    _ip('route', 'add', '224.0.0.0/4', 'dev', VETH)


def _udp_payload(frame: bytes) -> tuple[bytes, bool] | None:
    """The UDP payload of an Ethernet/IPv4 frame and whether it went to a multicast group."""
    if len(frame) < 14 + 20 + 8 or frame[12:14] != b'\x08\x00':
        return None
    ip = frame[14:]
    ihl = (ip[0] & 0x0F) * 4
    if ip[9] != 17:  # UDP
        return None
    multicast = 224 <= ip[16] <= 239
    return ip[ihl + 8:], multicast


def main(argv: list[str]) -> int:
    seconds = float(argv[0])
    cmd = argv[argv.index('--') + 1:]
    setup()
    sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
    sock.bind((VETH, 0))
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    counts = {'frames': 0, 'rtps': 0, 'rtps_multicast': 0, 'udp': 0}
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        ready, _, _ = select.select([sock], [], [], 0.2)
        if not ready:
            if proc.poll() is not None:
                break
            continue
        frame = sock.recv(65535)
        counts['frames'] += 1
        udp = _udp_payload(frame)
        if udp is None:
            continue
        counts['udp'] += 1
        payload, multicast = udp
        if payload[:4] == RTPS_MAGIC:
            counts['rtps'] += 1
            counts['rtps_multicast'] += int(multicast)
    alive = proc.poll() is None
    if alive:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    err = proc.stderr.read().decode(errors='replace') if proc.stderr else ''
    counts['alive_at_end'] = alive
    counts['returncode'] = proc.returncode
    counts['stderr_tail'] = err[-600:]
    print(json.dumps(counts), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))

"""The simulated graph's DDS sockets listen on the loopback interface only (the loopback-only Fast
DDS profile, iht_bringup/config/fastdds_loopback.xml, which the supervisor and the launch files
load by default), read from /proc for every node process while the graph runs.

What remains on other addresses is the send side of the UDPv4 transport that rmw_fastrtps_cpp
8.4 appends under ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST whatever the profile says: unconnected
UDP sockets on ephemeral ports that Fast DDS only sends from (its receive side cannot bind: the
profile's transport holds the ports). The test lists them and requires that nothing else is there:
no socket on a DDS port (or any fixed port) and no TCP listener off loopback."""
import ipaddress
import os
import socket
import struct
import subprocess
import time

import pytest

from iht_bringup.graph import dds_env, sim_graph
from iht_bringup.graph_monitor import GraphMonitor
from iht_bringup.sim_graph import Supervisor
from tactile_iht import constants as C

pytestmark = pytest.mark.slow


def _ephemeral() -> range:
    lo, hi = map(int, open("/proc/sys/net/ipv4/ip_local_port_range").read().split())
    return range(lo, hi + 1)


def _addr(hex_ip: str) -> str:
    raw = bytes.fromhex(hex_ip)
    if len(raw) == 4:
        return socket.inet_ntop(socket.AF_INET, raw[::-1])
    return socket.inet_ntop(socket.AF_INET6, b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4)))


def sockets(pid: int) -> list[tuple[str, str, int, str]]:
    """(protocol, local address, port, state) of every IP socket the process holds."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            link = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    out = []
    for proto in ("udp", "udp6", "tcp", "tcp6"):
        for line in open(f"/proc/{pid}/net/{proto}").read().splitlines()[1:]:
            f = line.split()
            if f[9] in inodes:
                ip, port = f[1].split(":")
                out.append((proto, _addr(ip), int(port, 16), f[3]))
    return out


def rx_queue(pid: int, port: int) -> int:
    """Bytes waiting unread in the process's UDP socket on `port`."""
    for proto in ("udp", "udp6"):
        for line in open(f"/proc/{pid}/net/{proto}").read().splitlines()[1:]:
            f = line.split()
            if int(f[1].split(":")[1], 16) == port:
                return int(f[4].split(":")[1], 16)
    raise LookupError(port)


def off_loopback(socks) -> tuple[list, list]:
    """(sockets off loopback that may listen: fixed ports or TCP listeners; the send-only kind)."""
    eph = _ephemeral()
    bad, send_only = [], []
    for s in socks:
        proto, addr, port, state = s
        if ipaddress.ip_address(addr).is_loopback:
            continue
        if proto.startswith("udp") and port in eph:
            send_only.append(s)
        elif proto.startswith("tcp") and state != "0A":   # not LISTEN: a connection this process made
            send_only.append(s)
        else:
            bad.append(s)
    return bad, send_only


def _node_sockets(env_extra: dict) -> list:
    env = dict(os.environ, **env_extra)
    for v in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE"):
        if v not in env_extra:
            env.pop(v, None)
    p = subprocess.Popen(["python", "-c", "import rclpy, time\nrclpy.init(); n = rclpy.create_node('probe')\n"
                          "print('up', flush=True); time.sleep(30)"], env=env, stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "up"
        time.sleep(1.0)
        return sockets(p.pid)
    finally:
        p.kill()
        p.wait()


def test_the_check_sees_what_the_default_transports_open():
    """Without the profile a node's DDS ports listen on 0.0.0.0; with it, on 127.0.0.1."""
    plain = _node_sockets(dds_env(False, {}))
    bad, _ = off_loopback(plain)
    assert any(s[1] == "0.0.0.0" for s in bad), plain
    looped = _node_sockets(dds_env(True, {}))
    bad, _ = off_loopback(looped)
    assert not bad, looped
    assert any(s[1] == "127.0.0.1" and s[2] not in _ephemeral() for s in looped), looped


def test_no_graph_socket_listens_off_loopback(tmp_path, monkeypatch):
    for v in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE"):
        monkeypatch.delenv(v, raising=False)
    procs = sim_graph("raw", sim={"real_time_factor": 0.5}, policy={"ramp_s": 0.5, "settle_s": 0.1})
    mon = GraphMonitor("test_dds_loopback_monitor").start()
    sup = Supervisor(procs, tmp_path / "logs")
    assert sup.env["FASTRTPS_DEFAULT_PROFILES_FILE"].endswith("iht_bringup/config/fastdds_loopback.xml")
    try:
        sup.start()
        t_end = time.monotonic() + 90
        while mon.count(C.TOPIC_POLICY_ACTION) < 5:   # every node matched and talking
            assert time.monotonic() < t_end, "the policy never acted"
            sup.check()
            time.sleep(0.2)
        found = {r.proc.name: sockets(r.popen.pid) for r in sup.running}
        # The send-only claim, checked: a datagram sent (over loopback) to each such socket bound
        # to 0.0.0.0 is never read.
        probes = [(r.popen.pid, s[2]) for r in sup.running for s in off_loopback(found[r.proc.name])[1]
                  if s[1] == "0.0.0.0"]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for _, port in probes:
                tx.sendto(b"not rtps", ("127.0.0.1", port))
        time.sleep(1.0)
        unread = [rx_queue(pid, port) for pid, port in probes]
    finally:
        codes = sup.stop(timeout_s=30.0)
        mon.stop()
    assert set(codes.values()) == {0}, codes
    assert probes and all(n > 0 for n in unread), list(zip(probes, unread))
    for name, socks in found.items():
        bad, send_only = off_loopback(socks)
        assert socks and not bad, f"{name}: sockets off loopback {bad} (all: {socks})"
        print(f"{name}: {len(socks)} sockets, send-only off loopback (rmw_fastrtps' appended UDPv4): {send_only}")

"""Two hosts: network namespaces joined by a veth pair; the sim on one, the detector on the other.

Default discovery (SUBNET, multicast) must find the peer across the link, features must flow, and
no packet may go to any address but the two hosts and the DDS discovery multicast group.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys

import pytest

from graph_helpers import ROOT, OutputWatcher, fresh_domain

pytestmark = pytest.mark.netns

HOST_A, HOST_B, SPDP_GROUP = "10.231.7.1", "10.231.7.2", "239.255.0.1"


def _can_make_namespaces() -> str | None:
    if os.geteuid() != 0:
        return "making network namespaces needs root"
    if shutil.which("ip") is None:
        return "iproute2 (the ip command) is not installed"
    probe = f"vs_probe_{os.getpid()}"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if made.returncode != 0:
        return f"ip netns add is not permitted here: {made.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


@pytest.fixture
def two_hosts():
    reason = _can_make_namespaces()
    if reason:
        pytest.skip(reason)
    tag = f"{os.getpid() % 10000}"
    a, b = f"vs_a_{tag}", f"vs_b_{tag}"
    ifa, ifb = f"vsa{tag}", f"vsb{tag}"
    steps = [
        ["ip", "netns", "add", a], ["ip", "netns", "add", b],
        ["ip", "link", "add", ifa, "type", "veth", "peer", "name", ifb],
        ["ip", "link", "set", ifa, "netns", a], ["ip", "link", "set", ifb, "netns", b],
        ["ip", "-n", a, "addr", "add", f"{HOST_A}/24", "dev", ifa],
        ["ip", "-n", b, "addr", "add", f"{HOST_B}/24", "dev", ifb],
    ]
    try:
        for step in steps:
            subprocess.run(step, check=True, capture_output=True)
        for ns, iface in ((a, ifa), (b, ifb)):
            # no IPv6 chatter (router solicitations, MLD): the capture then holds only what DDS sends
            subprocess.run(["ip", "netns", "exec", ns, "sysctl", "-q", "-w",
                            f"net.ipv6.conf.{iface}.disable_ipv6=1"], capture_output=True)
            subprocess.run(["ip", "-n", ns, "link", "set", "lo", "up"], check=True)
            subprocess.run(["ip", "-n", ns, "link", "set", iface, "up"], check=True)
        yield a, b, ifa
    finally:
        subprocess.run(["ip", "netns", "del", a], capture_output=True)
        subprocess.run(["ip", "netns", "del", b], capture_output=True)


@pytest.mark.parametrize("runtime_a, runtime_b", [("dds", "rclpy"), ("rclpy", "dds")],
                         ids=["sim_embedded-detector_rclpy", "sim_rclpy-detector_embedded"])
def test_features_flow_between_two_hosts_and_nowhere_else(two_hosts, runtime_a, runtime_b):
    """A ROS 2 host and a host without ROS 2: the sim on one runtime, the detector (and the echo) on the other."""
    a, b, ifa = two_hosts
    env = dict(os.environ, ROS_DOMAIN_ID=str(fresh_domain()), PYTHONUNBUFFERED="1")
    env.pop("ROS_AUTOMATIC_DISCOVERY_RANGE", None)  # the default: SUBNET
    env.pop("ROS_LOCALHOST_ONLY", None)
    params = str(ROOT / "config" / "blobs_sim.yaml")
    py = sys.executable

    runtime = {a: runtime_a, b: runtime_b}

    def in_ns(ns: str, *cmd: str) -> subprocess.Popen:
        return subprocess.Popen(["ip", "netns", "exec", ns, *cmd], stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, env=dict(env, VS_RUNTIME=runtime[ns]))

    sniff = in_ns(a, py, str(ROOT / "tests" / "netns_sniff.py"), ifa, "20")
    sniff_out = OutputWatcher(sniff)
    assert sniff_out.wait_for(lambda l: l == "sniffing", 10), sniff_out.text()
    procs = [
        in_ns(a, py, "-m", "vs_tools.cli", "run", "vs_sim", "sim", "--ros-args", "-r", "__ns:=/marco",
              "--params-file", params),
        in_ns(b, py, "-m", "vs_tools.cli", "run", "vs_perception", "blob_detector", "--ros-args",
              "-r", "__ns:=/marco", "--params-file", params),
    ]
    echo = subprocess.run(["ip", "netns", "exec", b, py, "-m", "vs_tools.cli", "topic", "echo",
                           "/marco/features", "-n", "5", "--spin-time", "15", "--duration", "15"],
                          capture_output=True, text=True, env=dict(env, VS_RUNTIME=runtime_b), timeout=60)
    for p in procs:
        p.send_signal(subprocess.signal.SIGINT)
    for p in procs:
        try:
            p.wait(timeout=15)
        except subprocess.TimeoutExpired:
            p.kill()
    sniff.wait(timeout=30)
    frames = echo.stdout.count("---")
    assert frames >= 5, echo.stdout + echo.stderr
    assert echo.stdout.count("x:") >= 4 * 5, "features must carry the 4 blob centres:\n" + echo.stdout
    seen = [tuple(line.split()[1:]) for line in sniff_out.lines if line.startswith("ip ")]
    assert seen, sniff_out.text()
    allowed = {HOST_A, HOST_B}
    for proto, src, dst in seen:
        assert src in allowed, f"packet from {src}: {seen}"
        if proto == "igmp":
            # the kernel announcing that a host joined the discovery group: link-local, to the IGMPv3 routers
            assert dst == "224.0.0.22", f"IGMP to {dst}: {seen}"
            continue
        if proto == "icmp":
            # "port unreachable" from a host whose DDS process has just ended: between the two hosts only
            assert dst in allowed, f"ICMP to {dst}: {seen}"
            continue
        assert proto == "udp", f"{proto} packet {src} -> {dst}: {seen}"
        assert dst in allowed | {SPDP_GROUP}, f"packet to {dst}: {seen}"
    assert ("udp", HOST_A, HOST_B) in seen and ("udp", HOST_B, HOST_A) in seen, seen
    assert not [line for line in sniff_out.lines if line.startswith("other ")], sniff_out.text()

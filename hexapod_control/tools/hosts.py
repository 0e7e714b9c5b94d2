r"""Two hosts on one machine: Linux network namespaces joined by veth links.

The graph split as on a real machine: plant_node (the drives) on one host,
ik_node, fk_node and feedforward_node (the controller) on another, DDS over
a network link between them.  Here the hosts are network namespaces
(needs root: ``ip netns add``), for the tests and the benchmarks::

    controller ──── link ──── drives        (the link a partition cuts)
          \\                    /
           leg ── observer ── leg            (the root namespace)

* ``link``: a veth pair between the controller's and the drives' namespace
  (its own /30 subnet), the only path between them;
* the two ``legs``: a veth pair from each namespace to the root namespace,
  where the observer runs (a test's probe, the demo's sequencer and its
  recorder, the benchmark's monitor): it sees both hosts also while the
  link is down.  The root namespace does not route between its legs
  (``ip_forward`` is not touched; each namespace only has routes to its own
  subnets), so controller and drives talk over the link or not at all.

Each namespace has its loopback up and a multicast route (224.0.0.0/4) on
the link, for the SPDP discovery; Fast DDS sends multicast on every
interface anyway.  ``cut()`` sets the link down (``ip link set down`` at
both ends: ``tc netem`` is not needed), ``restore()`` up again (and puts
the multicast route back: the kernel drops the routes of a device that goes
down).

What the processes need (``ENV``): ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``
(discovery beyond loopback) and ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``: Fast
DDS's shared-memory transport works between any processes of one machine
(``/dev/shm`` is shared between network namespaces) and would carry their
messages past the link wherever Fast DDS takes two participants for one
host; with UDPv4 only a partition cuts for sure, whatever Fast DDS decides.
Every process of the graph and the observer uses the same environment.

An observer must make the hosts before its process creates its first DDS
participant: Fast DDS scans the network interfaces once per process, and a
participant created later in the same process does not use the new legs.

``prefix(host)`` is the command prefix that starts a process on a host
(``ip netns exec <ns>``: it execs the command, so the pid and the signals
are the process's own); ``node_prefix(exe)`` the one of a node's host
(HOST_OF), ``demo_args()`` the demo's options that put each node there.
Names are unique per process (``hx<pid>...``); ``close()`` deletes the
namespaces (the veths with them) and is idempotent (call it from a
finalizer).  ``unavailable()`` says why this machine cannot
(not root, no ``ip``, ``ip netns add`` refused) or None.
"""
from __future__ import annotations

import ipaddress
import itertools
import os
import shutil
import subprocess
from typing import Dict, List, Optional

__all__ = ['HOSTS', 'HOST_OF', 'Hosts', 'HostsError', 'unavailable', 'ENV']

#: the two hosts: the controller (ik, fk, feedforward) and the drives (plant_node)
HOSTS = ('controller', 'drives')
#: where each node of the graph runs
HOST_OF = {'plant_node': 'drives', 'ik_node': 'controller', 'fk_node': 'controller',
           'feedforward_node': 'controller'}
#: the environment of every process of a two-host graph (see the module docstring)
ENV = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET', 'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4'}
_counter = itertools.count()


class HostsError(RuntimeError):
    """The namespaces or links could not be made (the message has ip's answer)."""


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run(['ip', *args], capture_output=True, text=True, timeout=20)
    if check and r.returncode != 0:
        raise HostsError(f'ip {" ".join(args)}: {(r.stderr or r.stdout).strip()}')
    return r


def unavailable() -> Optional[str]:
    """Why two hosts cannot be made here (one line), or None."""
    if shutil.which('ip') is None:
        return 'no ip command (iproute2)'
    if hasattr(os, 'geteuid') and os.geteuid() != 0:
        return 'network namespaces need root (ip netns add)'
    name = f'hx{os.getpid()}probe{next(_counter)}'
    r = _ip('netns', 'add', name, check=False)
    if r.returncode != 0:
        return f'ip netns add refused: {(r.stderr or r.stdout).strip()}'
    _ip('netns', 'del', name, check=False)
    return None


def _free_block() -> ipaddress.IPv4Network:
    """A /28 of 10.0.0.0/8 that no address of the root namespace uses."""
    used = []
    for line in _ip('-4', '-o', 'addr', 'show').stdout.splitlines():
        parts = line.split()
        if 'inet' in parts:
            used.append(ipaddress.ip_interface(parts[parts.index('inet') + 1]).network)
    for line in _ip('-4', 'route', 'show').stdout.splitlines():
        head = line.split()[0]
        if head[0].isdigit():
            used.append(ipaddress.ip_network(head, strict=False))
    start = (os.getpid() * 7 + next(_counter) * 131) % (1 << 20)
    for i in range(1 << 20):
        n = (start + i) % (1 << 20)
        block = ipaddress.ip_network((0x0A000000 + (n << 4), 28))
        if not any(block.overlaps(u) for u in used):
            return block
    raise HostsError('no free /28 in 10.0.0.0/8')


class Hosts:
    """The controller and drives namespaces, the link between them and the
    observer's legs (see the module docstring).  ``Hosts().up()``.
    """

    def __init__(self, tag: str = ''):
        k = next(_counter)
        base = f'hx{os.getpid()}{tag}{k}'
        self.ns = {h: f'{base}{h[0]}' for h in HOSTS}          # hx<pid><tag><k>c / d
        # interface names: at most 15 characters
        short = f'{os.getpid() % 100000}{k % 10}'
        self.link = {'controller': f'hl{short}c', 'drives': f'hl{short}d'}
        self.leg = {'controller': (f'hg{short}c', f'hr{short}c'),     # (in the ns, in root)
                    'drives': (f'hg{short}d', f'hr{short}d')}
        self.addr: Dict[str, str] = {}                          # host -> its address on the link
        self.leg_addr: Dict[str, str] = {}                      # host -> its address on its leg
        self.root_addr: Dict[str, str] = {}                     # host -> root's end of its leg
        self._made = False
        self.is_cut = False

    # -- making and removing
    def up(self) -> 'Hosts':
        """Make the namespaces and links (HostsError if ip refuses; then nothing remains)."""
        try:
            self._make()
        except BaseException:
            self.close()
            raise
        return self

    def _make(self):
        block = _free_block()
        subnets = list(block.subnets(new_prefix=30))          # link, leg c, leg d, (spare)
        self._made = True
        for h in HOSTS:
            _ip('netns', 'add', self.ns[h])
            _ip('-n', self.ns[h], 'link', 'set', 'lo', 'up')
        c, d = HOSTS
        _ip('link', 'add', self.link[c], 'type', 'veth', 'peer', 'name', self.link[d])
        link_hosts = list(subnets[0].hosts())
        for h, a in zip(HOSTS, link_hosts):
            _ip('link', 'set', self.link[h], 'netns', self.ns[h])
            self.addr[h] = str(a)
            _ip('-n', self.ns[h], 'addr', 'add', f'{a}/30', 'dev', self.link[h])
            _ip('-n', self.ns[h], 'link', 'set', self.link[h], 'up')
        for h, net in zip(HOSTS, subnets[1:3]):
            inside, root = self.leg[h]
            a_root, a_ns = list(net.hosts())
            _ip('link', 'add', inside, 'type', 'veth', 'peer', 'name', root)
            _ip('link', 'set', inside, 'netns', self.ns[h])
            _ip('-n', self.ns[h], 'addr', 'add', f'{a_ns}/30', 'dev', inside)
            _ip('-n', self.ns[h], 'link', 'set', inside, 'up')
            _ip('addr', 'add', f'{a_root}/30', 'dev', root)
            _ip('link', 'set', root, 'up')
            self.leg_addr[h], self.root_addr[h] = str(a_ns), str(a_root)
        for h in HOSTS:
            self._multicast_route(h)

    def _multicast_route(self, h: str):
        _ip('-n', self.ns[h], 'route', 'replace', '224.0.0.0/4', 'dev', self.link[h])

    def close(self) -> None:
        """Delete the namespaces (their veths go with them) and the root's leg ends."""
        if not self._made:
            return
        for h in HOSTS:
            _ip('netns', 'del', self.ns[h], check=False)
            _ip('link', 'del', self.leg[h][1], check=False)   # gone with its peer, normally
        self._made = False

    def __enter__(self):
        return self.up()

    def __exit__(self, *exc):
        self.close()

    # -- using them
    def prefix(self, host: str) -> List[str]:
        """The command prefix that runs a program on ``host`` ('controller' or 'drives')."""
        return ['ip', 'netns', 'exec', self.ns[host]]

    def node_prefix(self, exe: str) -> List[str]:
        """The command prefix that runs node ``exe`` on its host (HOST_OF)."""
        return self.prefix(HOST_OF[exe])

    def demo_args(self) -> List[str]:
        """The demo's ``--exec-prefix`` options that put every node on its host."""
        out = []
        for exe in HOST_OF:
            out += ['--exec-prefix', f'{exe}={" ".join(self.node_prefix(exe))}']
        return out

    def cut(self) -> None:
        """The link down at both ends: controller and drives no longer hear each other."""
        for h in HOSTS:
            _ip('-n', self.ns[h], 'link', 'set', self.link[h], 'down')
        self.is_cut = True

    def restore(self) -> None:
        """The link up again (and its multicast routes back)."""
        for h in HOSTS:
            _ip('-n', self.ns[h], 'link', 'set', self.link[h], 'up')
        for h in HOSTS:
            self._multicast_route(h)
        self.is_cut = False

    def describe(self) -> str:
        """One line: the namespaces and addresses."""
        return (f'controller {self.ns["controller"]} ({self.addr.get("controller")}), drives '
                f'{self.ns["drives"]} ({self.addr.get("drives")}), link {self.link["controller"]}'
                f'-{self.link["drives"]}; observer legs {self.root_addr}')

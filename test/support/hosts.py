"""Two hosts on one machine: network namespaces joined by a veth pair, and faults on the link.

:class:`Hosts` makes the namespaces ``<name>a`` (the mocap host) and ``<name>b`` (the control
host), each with its loopback and one end of a veth pair (10.231.0.1/24 and .2/24) and a
multicast route on it, so that DDS discovery (SPDP multicast, ``ROS_AUTOMATIC_DISCOVERY_RANGE=
SUBNET``) and data (unicast UDPv4) both cross the link. The nodes keep Fast DDS off shared
memory (:func:`cbf_safety.ros.spinning.udp_transport`), so nothing takes a shortcut through
``/dev/shm``, which the namespaces share: with the link down, no sample crosses.

Faults, as on a real cable: :meth:`Hosts.drop` loses a share of the packets arriving at
each host (nftables' ``numgen random``; this kernel has no ``netem``), :meth:`Hosts.cut`
takes the link down and :meth:`Hosts.restore` brings it back.

Needs root (or CAP_NET_ADMIN), iproute2 and nftables. :func:`unavailable` says why a machine
cannot make namespaces (a test skips on that only); a missing tool is an error, not a skip.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import uuid

SUBNET = '10.231.0.{}/24'
MULTICAST = '224.0.0.0/4'


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(args, capture_output=True, text=True, timeout=10.0)


def unavailable() -> str | None:
    """Why this machine cannot make network namespaces, or None when it can.

    Missing ``ip`` or ``nft`` is not such a reason: the project's set-up installs them
    (``make test``), and a test without them must fail, not hide.
    """
    if shutil.which('ip') is None:
        return None  # Hosts() raises with the install hint
    probe = f'cbfprobe{uuid.uuid4().hex[:6]}'
    made = _run('ip', 'netns', 'add', probe)
    if made.returncode != 0:
        return (f'network namespaces are not permitted here (ip netns add: '
                f'{made.stderr.strip() or made.returncode}; needs root or CAP_NET_ADMIN)')
    _run('ip', 'netns', 'delete', probe)
    return None


class Hosts:
    """Namespaces ``a`` (mocap) and ``b`` (control) on one link; a context manager."""

    def __init__(self, name: str | None = None) -> None:
        for tool, package in (('ip', 'iproute2'), ('nft', 'nftables')):
            if shutil.which(tool) is None:
                raise RuntimeError(f'{tool!r} not found: install Debian\'s {package} '
                                   f'(make test does, as root: apt-get install {package})')
        name = name or f'cbf{os.getpid() % 100000}'
        self.a, self.b = f'{name}a', f'{name}b'
        self.link = {self.a: f'{name}a0', self.b: f'{name}b0'}
        self._made: list[str] = []

    def __enter__(self) -> Hosts:
        try:
            for host in (self.a, self.b):
                self._check('ip', 'netns', 'add', host)
                self._made.append(host)
            self._check('ip', 'link', 'add', self.link[self.a], 'type', 'veth',
                        'peer', 'name', self.link[self.b])
            for k, host in enumerate((self.a, self.b), start=1):
                self._check('ip', 'link', 'set', self.link[host], 'netns', host)
                self._check('ip', '-n', host, 'addr', 'add', SUBNET.format(k),
                            'dev', self.link[host])
                self._check('ip', '-n', host, 'link', 'set', 'lo', 'up')
            self.restore()
            for host in (self.a, self.b):
                self._check('ip', 'netns', 'exec', host, 'nft', 'add', 'table', 'inet', 'cbf')
                self._check('ip', 'netns', 'exec', host, 'nft', 'add chain inet cbf input '
                            '{ type filter hook input priority 0 ; policy accept ; }')
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Delete the namespaces (and with them the veth pair and the rules)."""
        for host in self._made:
            _run('ip', 'netns', 'delete', host)
        self._made.clear()

    def prefix(self, host: str) -> tuple[str, ...]:
        """The command that runs a program on ``host`` (it execs the program)."""
        return ('ip', 'netns', 'exec', host)

    def drop(self, percent: int) -> None:
        """Lose ``percent`` % of the packets arriving at each host, at random (0: none)."""
        for host in (self.a, self.b):
            self._check('ip', 'netns', 'exec', host, 'nft', 'flush', 'chain', 'inet', 'cbf',
                        'input')
            if percent > 0:
                self._check('ip', 'netns', 'exec', host, 'nft', 'add', 'rule', 'inet', 'cbf',
                            'input', 'iifname', self.link[host], 'numgen', 'random', 'mod',
                            '100', '<', str(int(percent)), 'drop')

    def cut(self) -> None:
        """Take the link down (both ends lose carrier), as a pulled cable."""
        self._check('ip', '-n', self.a, 'link', 'set', self.link[self.a], 'down')

    def restore(self) -> None:
        """Bring the link up with its multicast routes (a link going down drops them)."""
        for host in (self.a, self.b):
            self._check('ip', '-n', host, 'link', 'set', self.link[host], 'up')
            self._check('ip', '-n', host, 'route', 'replace', MULTICAST, 'dev',
                        self.link[host])

    @staticmethod
    def _check(*args: str) -> None:
        done = _run(*args)
        if done.returncode != 0:
            raise RuntimeError(f'{" ".join(args)}: {done.stderr.strip()}')

"""Linux network namespaces as "hosts" on one machine, for the tests across hosts.

:class:`HostNetwork` makes one namespace per host, each with a veth link (``eth0`` inside,
the address of the host) to a Linux bridge in a namespace of its own (the "switch"), with
multicast snooping off so that DDS's multicast discovery reaches every port. Nothing is
added to the machine's own network namespace. Namespace names are unique per test process
(PID and a counter), and :meth:`HostNetwork.close` (also the context manager's exit) deletes
them all, which deletes their links; stop the processes run in them first.

``ip netns`` needs root (CAP_SYS_ADMIN): :func:`unavailable` says why it cannot be used here,
for the tests' skip reason.

:meth:`HostNetwork.cut` / :meth:`HostNetwork.heal` take a host's link down and up at the
bridge (a partition: the host keeps its address, its packets go nowhere).
:meth:`HostNetwork.sever` / :meth:`HostNetwork.mend` break and restore the unicast path
between two hosts only (a partial partition: each still reaches every other host).
"""
import itertools
import os
import shutil
import subprocess

_counter = itertools.count()
#: The prefix length of the hosts' subnet (the addresses come from the deployment file).
PREFIX_LEN = 24


def _ip(*args, check=True):
    result = subprocess.run(['ip', *args], capture_output=True, text=True, timeout=30)
    if check and result.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)} failed: {result.stderr.strip()}")
    return result


def _tc(ns, *args):
    result = subprocess.run(['ip', 'netns', 'exec', ns, 'tc', *args], capture_output=True,
                            text=True, timeout=30)
    if result.returncode != 0:
        raise RuntimeError(f"tc {' '.join(args)} in {ns} failed: {result.stderr.strip()}")


def unavailable() -> str | None:
    """Why network namespaces cannot be made here, or None when they can (tried once)."""
    if shutil.which('ip') is None:
        return 'the ip command (iproute2) is not installed'
    if os.geteuid() != 0:
        return 'ip netns needs root (CAP_SYS_ADMIN); the tests across hosts run as root'
    probe = f'tlprobe{os.getpid()}'
    made = _ip('netns', 'add', probe, check=False)
    if made.returncode != 0:
        return f'ip netns add failed: {made.stderr.strip()}'
    _ip('netns', 'del', probe, check=False)
    return None


class HostNetwork:
    """Namespaces for ``hosts`` ({name: IPv4 address}) on one bridged subnet.

    ``multicast=False`` drops every IPv4 multicast packet a host sends on its link (tc on
    ``eth0``: a u32 filter sends 224.0.0.0/4 to a class whose queue holds nothing), so DDS's
    multicast discovery cannot reach another host: what still connects them is unicast
    (static peers, a discovery server). A missing route would not do: Fast DDS sends
    multicast on a chosen interface, which needs no route (tried).
    """

    def __init__(self, hosts: dict, multicast: bool = True):
        tag = f'tl{os.getpid()}x{next(_counter)}'
        self.switch = f'{tag}sw'
        self.namespaces = {name: f'{tag}h{i}' for i, name in enumerate(hosts)}
        self.addresses = dict(hosts)
        self.multicast = multicast
        self._ports = {name: f'p{i}' for i, name in enumerate(hosts)}
        self._made = []
        try:
            self._build()
        except BaseException:
            self.close()
            raise

    def _add_namespace(self, name):
        _ip('netns', 'add', name)
        self._made.append(name)
        _ip('-n', name, 'link', 'set', 'lo', 'up')

    def _build(self):
        self._add_namespace(self.switch)
        _ip('-n', self.switch, 'link', 'add', 'br0', 'type', 'bridge', 'mcast_snooping', '0')
        _ip('-n', self.switch, 'link', 'set', 'br0', 'up')
        for host, ns in self.namespaces.items():
            self._add_namespace(ns)
            port = self._ports[host]
            _ip('link', 'add', 'eth0', 'netns', ns, 'type', 'veth', 'peer', 'name', port,
                'netns', self.switch)
            _ip('-n', self.switch, 'link', 'set', port, 'master', 'br0', 'up')
            _ip('-n', ns, 'addr', 'add', f'{self.addresses[host]}/{PREFIX_LEN}', 'dev', 'eth0')
            _ip('-n', ns, 'link', 'set', 'eth0', 'up')
            _ip('-n', ns, 'route', 'add', 'default', 'dev', 'eth0')
            if not self.multicast:
                # Only classifiers and queues are needed (this kernel has no tc actions).
                _tc(ns, 'qdisc', 'add', 'dev', 'eth0', 'root', 'handle', '1:', 'htb',
                    'default', '1')
                for leaf in ('1:1', '1:2'):
                    _tc(ns, 'class', 'add', 'dev', 'eth0', 'parent', '1:', 'classid', leaf,
                        'htb', 'rate', '10gbit')
                _tc(ns, 'qdisc', 'add', 'dev', 'eth0', 'parent', '1:2', 'handle', '20:',
                    'pfifo', 'limit', '0')
                _tc(ns, 'filter', 'add', 'dev', 'eth0', 'parent', '1:', 'protocol', 'ip',
                    'u32', 'match', 'ip', 'dst', '224.0.0.0/4', 'flowid', '1:2')

    def command(self, host: str, cmd) -> list:
        """``cmd`` run in the namespace of ``host`` (``ip netns exec`` execs it: same PID)."""
        return ['ip', 'netns', 'exec', self.namespaces[host], *map(str, cmd)]

    def cut(self, host: str) -> None:
        """Take the link of ``host`` down at the bridge: it reaches no other host."""
        _ip('-n', self.switch, 'link', 'set', self._ports[host], 'down')

    def heal(self, host: str) -> None:
        """Bring the link of ``host`` back up."""
        _ip('-n', self.switch, 'link', 'set', self._ports[host], 'up')

    def sever(self, a: str, b: str) -> None:
        """Drop the unicast packets between hosts ``a`` and ``b`` (a blackhole route to the
        other's address in each): DDS sends its data unicast, so no message of one reaches
        the other, while both still reach the rest (multicast discovery goes on)."""
        self._blackholes(a, b, 'add')

    def mend(self, a: str, b: str) -> None:
        """Undo :meth:`sever`."""
        self._blackholes(a, b, 'del')

    def _blackholes(self, a: str, b: str, verb: str) -> None:
        for here, there in ((a, b), (b, a)):
            _ip('-n', self.namespaces[here], 'route', verb, 'blackhole',
                f'{self.addresses[there]}/32')

    def close(self) -> None:
        """Delete every namespace made (and with them their links); safe to call twice."""
        while self._made:
            _ip('netns', 'del', self._made.pop(), check=False)

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        self.close()


def network_for(deployment, multicast: bool = True) -> 'HostNetwork':
    """A :class:`HostNetwork` with the hosts and addresses of ``deployment`` (loaded file)."""
    missing = [h.name for h in deployment.hosts if h.address is None]
    if missing:
        raise ValueError(f'hosts without an address in {deployment.name}: {missing}')
    return HostNetwork({h.name: h.address for h in deployment.hosts}, multicast)


def start_hosts(network, deployment, path, out_dir, env, domain_id, coordinator_args=()):
    """Start ``scripts/run_host.py PATH --host H`` in the namespace of every host.

    Returns {host: ManagedProcess}; each host's outputs in OUT_DIR/<host>, its console in
    OUT_DIR/<host>.log. ``coordinator_args`` go to the coordinator's run_host.py only (e.g.
    ``--record DIR``). Stop them with :func:`stop_hosts` in a finally.
    """
    import sys

    from tank_launch.processes import ManagedProcess
    from system_helpers import SCRIPTS

    processes = {}
    try:
        for host in deployment.hosts:
            cmd = [sys.executable, SCRIPTS / 'run_host.py', path, '--host', host.name,
                   '--out', out_dir / host.name, '--domain-id', domain_id, '--no-plot']
            if host.coordinator:
                cmd += list(coordinator_args)
            processes[host.name] = ManagedProcess(
                host.name, network.command(host.name, cmd), env,
                out_dir / f'{host.name}.log').start()
    except BaseException:
        stop_hosts(processes)
        raise
    return processes


def stop_hosts(processes, timeout_s=30.0) -> dict:
    """SIGTERM every run_host.py still running (each stops its nodes); their exit codes."""
    from tank_launch.processes import stop_all
    codes = stop_all(list(processes.values()), timeout_s=timeout_s)
    return dict(zip(processes, codes))

"""The line across hosts: deploy/ files run by scripts/run_host.py in network namespaces.

Each host of a deployment file is a Linux network namespace with the file's address, on one
bridged subnet (tests/netns_helpers.py); every host runs ``run_host.py FILE --host NAME`` in
its namespace, so the nodes of different hosts reach each other only over the veth links,
through DDS discovery on that network: multicast, the Fast DDS discovery server, or static
peers (the last two with every multicast packet between the hosts dropped).

Truth: the in-process simulator (scripts/simulate.py) of the same structure, scenario and
duration. Equality to 1e-9 on every column of every sample means the distributed line on
several hosts computed what the pure core computes in one process: every station got every
sample's levels and its neighbours' demands, across the links, in the protocol's order.

Needs root for ``ip netns``; where it is missing the tests skip, saying why (``pytest -rs``).
"""
import json

import pytest
import yaml

from netns_helpers import network_for, start_hosts, stop_hosts, unavailable
from tank_launch.deployment import load_deployment
from ros2_lite.api.domain import unique_domain_id
from system_helpers import assert_records_equal, env, PATIENT_LOCKSTEP_RUN_S, \
    PATIENT_LOCKSTEP_SAMPLE_S, PATIENT_LOCKSTEP_WAIT_S, read_record, ROOT, run_script

WHY_NOT = unavailable()
pytestmark = [pytest.mark.slow, pytest.mark.netns,
              pytest.mark.skipif(WHY_NOT is not None,
                                 reason=f'network namespaces unavailable: {WHY_NOT}')]
#: Wall seconds for a whole lockstep run across hosts (60 simulated minutes normally take
#: well under 30 s; a loaded 2-core machine is slower).
RUN_LIMIT_S = 240.0


def run_across_hosts(tmp_path, name, discovery=None, path=None, duration_min=None,
                     patient=False):
    """Run deploy/NAME.yaml, one namespace per host; the coordinator's record and outputs.

    ``discovery`` replaces the file's discovery section, ``duration_min`` the plant's run
    length; ``path``: a file other than deploy/NAME.yaml; ``patient``: the coordinator's
    run (from its nodes up) may take system_helpers.PATIENT_LOCKSTEP_RUN_S of wall time,
    and the test waits PATIENT_LOCKSTEP_WAIT_S for it, start-up included. Unless discovery
    is by multicast, every multicast packet between the hosts is dropped: the line can only
    come together by unicast (the discovery server, static peers), so a run that passes
    shows that works.
    """
    path = path or ROOT / 'deploy' / f'{name}.yaml'
    if discovery is not None or duration_min is not None:
        data = yaml.safe_load(path.read_text())
        if discovery is not None:
            data['discovery'] = discovery
        if duration_min is not None:
            plant, = [n for h in data['hosts'] for n in h['nodes']
                      if n.get('executable') == 'plant_node']
            plant['parameters']['duration_min'] = duration_min
        path = tmp_path / f'{name}_edited.yaml'
        path.write_text(yaml.safe_dump(data))
    deployment = load_deployment(path)
    coordinator = deployment.coordinator.name
    out = tmp_path / 'hosts'
    out.mkdir()
    multicast = (deployment.discovery.server_host is None
                 and not deployment.discovery.static_peers)
    with network_for(deployment, multicast) as network:
        processes = start_hosts(
            network, deployment, path, out, env(), unique_domain_id(),
            coordinator_args=('--timeout', PATIENT_LOCKSTEP_RUN_S) if patient else ())
        try:
            code = processes[coordinator].wait(
                PATIENT_LOCKSTEP_WAIT_S if patient else RUN_LIMIT_S)
            others = {h: p.poll() for h, p in processes.items() if h != coordinator}
        finally:
            stop_hosts(processes)
    console = {h: (out / f'{h}.log').read_text() for h in processes}
    assert code == 0, f'coordinator {coordinator} exited with {code}:\n{console[coordinator]}'
    # The other hosts ran their nodes the whole run (a host whose run_host.py ended early
    # would have ended its nodes).
    assert all(c is None for c in others.values()), (
        f'a host ended before the run did: {others}\n{console}')
    return deployment, out, console


def line_of(deployment):
    """The simulate.py arguments of the deployment's run (from its supervisor and plant)."""
    supervisor = deployment.nodes_by_executable('supervisor_node')[0].parameters
    plant = deployment.nodes_by_executable('plant_node')[0].parameters
    return ['--structure', supervisor['structure'], '--scenario', supervisor['scenario'],
            '--duration', plant['duration_min'], '--tanks', plant['n_tanks'], '--no-plot']


#: ROS_STATIC_PEERS instead of multicast: each host names both addresses.
STATIC_PEERS = {'range': 'subnet', 'static_peers': ['10.77.0.1', '10.77.0.2']}


@pytest.mark.parametrize('name, discovery', [
    ('two_hosts', None), ('discovery_server', None), ('two_hosts', STATIC_PEERS)],
    ids=['multicast', 'discovery_server', 'static_peers'])
def test_lockstep_across_hosts_equals_in_process(tmp_path, name, discovery):
    # 20 min: the q3 plug at 10 min and its transient (the files say 60).
    deployment, out, console = run_across_hosts(tmp_path, name, discovery, duration_min=20.0)
    coordinator = deployment.coordinator.name
    run_script('simulate.py', *line_of(deployment), '--out', tmp_path / 'sim')
    system = read_record(out / coordinator / 'timeseries.csv')
    sim = read_record(tmp_path / 'sim' / 'timeseries.csv')
    assert len(system) == 120, '20 min of 10 s samples'
    assert_records_equal(system, sim, atol=1e-9, what=f'deploy/{name}.yaml across hosts')
    # Each host ran its own nodes (and the server host the discovery server), none restarted.
    for host in deployment.hosts:
        status = json.loads((out / host.name / 'processes.json').read_text())
        expected = {n.name for n in host.nodes}
        if deployment.discovery.server_host == host.name:
            expected.add('discovery_server')
        assert set(status) == expected, f'{host.name}: {status}'
        assert all(s['restarts'] == 0 for s in status.values()), f'{host.name}: {status}'
    # No process exited. (The coordinator's health may log a node ERROR for zero samples
    # when a sample's levels overtake a station's answer to the one before on the network:
    # the record above shows that no sample went without its answers.)
    structure = deployment.nodes_by_executable('supervisor_node')[0].parameters['structure']
    faults = json.loads((out / coordinator / 'metrics.json').read_text())[structure]['faults']
    assert not [f for f in faults if f['exited']], f'{faults}\n{console[coordinator]}'


def test_max_tanks_line_across_hosts_with_the_discovery_server(tmp_path):
    """50 tanks (the parameters' maximum) on three hosts, found only via the server.

    An equality test, not a liveness one: it gets system_helpers' patient lockstep limits
    (scripts/test.sh runs it at the lowest CPU priority beside the real-time runs, where
    a clean-clone CI run took 101 s to bring its 53 nodes up and 27 s a simulated minute,
    past the 240 s of RUN_LIMIT_S)."""
    from tank_msgs_py.param_table import LINE_PARAMETERS
    n_tanks = int(next(p for p in LINE_PARAMETERS if p.name == 'n_tanks').range[1])
    data = yaml.safe_load((ROOT / 'deploy' / 'discovery_server.yaml').read_text())
    data['parameters']['n_tanks'] = n_tanks
    plant = data['hosts'][0]['nodes'][0]['parameters']
    plant['duration_min'] = 5.0
    plant['lockstep_timeout_s'] = PATIENT_LOCKSTEP_SAMPLE_S
    half = n_tanks // 2
    station = data['hosts'][1]['nodes'][0]
    for host, tanks in zip(data['hosts'][1:], (range(1, half + 1),
                                               range(half + 1, n_tanks + 1))):
        host['nodes'] = [dict(station, name=f'src_tank_{i}',
                              parameters=dict(station['parameters'], tank=i)) for i in tanks]
    path = tmp_path / 'discovery_server_max.yaml'
    path.write_text(yaml.safe_dump(data))
    deployment, out, _console = run_across_hosts(tmp_path, 'discovery_server_max', path=path,
                                                 patient=True)
    run_script('simulate.py', *line_of(deployment), '--out', tmp_path / 'sim')
    system = read_record(out / deployment.coordinator.name / 'timeseries.csv')
    sim = read_record(tmp_path / 'sim' / 'timeseries.csv')
    assert len(system) == 30 and len(system.levels[0]) == n_tanks
    assert_records_equal(system, sim, atol=1e-9, what=f'{n_tanks} tanks across three hosts')

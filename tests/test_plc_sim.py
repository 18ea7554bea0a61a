"""The PLC simulator as an OPC UA server (issue 18; docs/plant_io.md): its address space for
clients the project did not write (asyncua's uals and uaread), its security (each refusal
leaves the setpoints as they were), its watchdog and its state across a restart.

The simulator runs as `ros2 run tank_plant plc_sim` (a child in its own process group, on a
free port); the clients here are asyncua's, with certificates of their own.
"""
import ast
import math
import subprocess
import sys

from asyncua import ua
from numpy.testing import assert_allclose
import pytest

from plc_helpers import (client_certificate, OPERATOR, plc_sim, read_values, session,
                         setpoint_names, VIEWER, VIEWER_PASSWORD)
from ros2_lite.api.graph import wait_for
from system_helpers import ROOT
from tank_plant import plc_pki
from tank_plant.plc_server import NAMESPACE

#: Its tests share a module-scoped fixture: one xdist worker builds it (conftest.py).
pytestmark = pytest.mark.xdist_group('test_plc_sim')

N_FLOWS = 4
LEVELS = [f'TankLine.Tank{i}.Level' for i in (1, 2, 3)]


@pytest.fixture(scope='module')
def plc(tmp_path_factory):
    """One simulator for the security tests (a long watchdog: no safe state meanwhile), with
    a trusted test client."""
    sim = plc_sim(tmp_path_factory.mktemp('plc'), '--watchdog-s', '1000', '--speed', '60')
    cert, key = client_certificate(sim.dir / 'client')
    sim.trust(cert)
    with sim:
        sim.client = (cert, key)
        yield sim


def setpoints(plc):
    async def body(client, ns):
        return await read_values(client, ns, setpoint_names(N_FLOWS))
    return session(plc.endpoint, *plc.client, body)


def write(values, first=0):
    """A session body writing ``values`` to the setpoints from flow ``first`` on: numbers as
    Doubles, a ua.Variant as it is (another type)."""
    async def body(client, ns):
        nodes = [client.get_node(f'ns={ns};s=TankLine.Flow{j}.Setpoint')
                 for j in range(first, first + len(values))]
        await client.write_values(nodes, [ua.DataValue(
            v if isinstance(v, ua.Variant) else ua.Variant(float(v), ua.VariantType.Double))
            for v in values])
    return body


def test_an_operator_reads_the_levels_and_writes_setpoints(plc):
    async def body(client, ns):
        return await read_values(client, ns, LEVELS + ['TankLine.SimTime',
                                                       'TankLine.Status.TankCount'])
    *levels, sim_time, tanks = session(plc.endpoint, *plc.client, body)
    assert_allclose(levels, [4.0] * 3, atol=0.5, err_msg='levels near the nominal 4 m')
    assert sim_time > 0 and tanks == 3
    session(plc.endpoint, *plc.client, write([4400.0, 4450.0]))
    assert setpoints(plc)[:2] == [4400.0, 4450.0]


@pytest.mark.parametrize('refusal', ['anonymous', 'wrong password', 'unknown user',
                                     'untrusted certificate'])
def test_a_refused_session_changes_no_setpoint(plc, refusal, tmp_path):
    before = setpoints(plc)
    cert, key = plc.client
    user, password = OPERATOR, 'not the password'
    expected = ua.uaerrors.BadUserAccessDenied
    if refusal == 'anonymous':
        user, password, expected = None, None, ua.uaerrors.BadIdentityTokenRejected
    elif refusal == 'unknown user':
        user = 'mallory'
    elif refusal == 'untrusted certificate':
        cert, key = client_certificate(tmp_path / 'stranger')
        password, expected = 'irrelevant', ua.uaerrors.BadCertificateUntrusted
    with pytest.raises(expected):
        session(plc.endpoint, cert, key, write([1234.0] * N_FLOWS), user=user,
                password=password)
    assert setpoints(plc) == before, f'{refusal}: the setpoints changed'


def test_an_untrusted_certificate_is_kept_and_trusted_from_the_next_attempt(plc, tmp_path):
    cert, key = client_certificate(tmp_path / 'newcomer')
    with pytest.raises(ua.uaerrors.BadCertificateUntrusted):
        session(plc.endpoint, cert, key, write([4500.0]))
    der = cert.read_bytes()
    rejected = plc_pki.rejected_dir(plc.pki) / f'{plc_pki.thumbprint(der)}.der'
    assert rejected.read_bytes() == der, 'the refused certificate is in rejected/'
    plc.trust(rejected, 'newcomer.der')          # the operator vets it and moves it over
    session(plc.endpoint, cert, key, write([4500.0]))   # no restart of the PLC
    assert setpoints(plc)[0] == 4500.0


def test_a_viewer_reads_but_its_writes_are_refused(plc):
    before = setpoints(plc)

    async def read(client, ns):
        return await read_values(client, ns, LEVELS)
    assert len(session(plc.endpoint, *plc.client, read, user=VIEWER,
                       password=VIEWER_PASSWORD)) == 3
    with pytest.raises(ua.uaerrors.BadUserAccessDenied):
        session(plc.endpoint, *plc.client, write([1000.0] * N_FLOWS), user=VIEWER,
                password=VIEWER_PASSWORD)
    assert setpoints(plc) == before
    assert 'session of eye (viewer)' in plc.log()


@pytest.mark.parametrize('value, status', [(9500.0, ua.uaerrors.BadOutOfRange),
                                           (-5.0, ua.uaerrors.BadOutOfRange),
                                           (math.nan, ua.uaerrors.BadOutOfRange)])
def test_an_out_of_range_setpoint_is_refused_by_value(plc, value, status):
    before, logged = setpoints(plc), plc.log().count('refused setpoint write to ns=')
    with pytest.raises(status):
        session(plc.endpoint, *plc.client, write([value]))
    assert setpoints(plc) == before
    assert plc.log().count('refused setpoint write to ns=') > logged, 'this write refused'


@pytest.mark.parametrize('value', [ua.Variant('4500', ua.VariantType.String),
                                   ua.Variant(True, ua.VariantType.Boolean)])
def test_a_setpoint_of_another_type_is_refused_by_type(plc, value):
    before, logged = setpoints(plc), plc.log().count('not a number')
    with pytest.raises(ua.uaerrors.BadTypeMismatch):
        session(plc.endpoint, *plc.client, write([value]))
    assert setpoints(plc) == before
    assert plc.log().count('not a number') > logged, 'this write refused, as no number'


# --- clients the project did not write: asyncua's command-line tools -----------------------

def tool(plc, name, *args, cli_cert):
    """Run asyncua's tool ``name``; its stdout. With a request timeout of 30 s: the tools'
    default is 1 s, and a browse of depth 3 (uals) took longer than that once in a clean-clone
    run here, beside the real-time runs (it printed nothing and exited 1)."""
    cert, key = cli_cert
    cmd = [str(ROOT / '.venv' / 'bin' / name) if (ROOT / '.venv' / 'bin' / name).exists()
           else name, '-u', plc.endpoint, '--timeout', '30', '--security',
           f'Basic256Sha256,SignAndEncrypt,{cert},{key}', '--user', VIEWER, '--password',
           VIEWER_PASSWORD, *args]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, f'{name} {args}: {result.stdout}\n{result.stderr}'
    return result.stdout


@pytest.fixture(scope='module')
def cli_cert(plc):
    # asyncua's tools introduce themselves as urn:freeopcua:client: their certificate says so.
    cert, key = client_certificate(plc.dir / 'cli', uri='urn:freeopcua:client')
    plc.trust(cert, 'asyncua_tools.der')
    return cert, key


def namespace_index(plc, cli_cert):
    out = tool(plc, 'uaread', '-n', 'i=2255', cli_cert=cli_cert)   # Server.NamespaceArray
    uris = ast.literal_eval(out.strip())        # a Python list literal of strings
    return uris.index(NAMESPACE)


def test_uals_browses_the_line(plc, cli_cert):
    ns = namespace_index(plc, cli_cert)
    out = tool(plc, 'uals', '-n', f'ns={ns};s=TankLine', '-d', '3', '-l', cli_cert=cli_cert)
    for name in ('Tank1', 'Tank3', 'Level', 'Flow0', 'Flow3', 'Setpoint', 'Delivered',
                 'SimTime', 'EngineeringUnits', 'EURange'):
        assert name in out, f'uals shows no {name}:\n{out}'


def test_uaread_reads_a_level_with_its_units(plc, cli_cert):
    ns = namespace_index(plc, cli_cert)
    level = tool(plc, 'uaread', '-n', f'ns={ns};s=TankLine.Tank2.Level', cli_cert=cli_cert)
    assert 0.0 < float(level) < 8.0
    units = tool(plc, 'uaread', '-n', f'ns={ns};s=TankLine.Tank2.Level.EngineeringUnits',
                 cli_cert=cli_cert)
    assert "Text='m'" in units and 'UnitId=5067858' in units, units   # UNECE MTR: metre
    rng = tool(plc, 'uaread', '-n', f'ns={ns};s=TankLine.Tank2.Level.EURange',
               cli_cert=cli_cert)
    assert 'Low=0.0' in rng and 'High=8.0' in rng, rng
    flow_units = tool(plc, 'uaread', '-n', f'ns={ns};s=TankLine.Flow1.Delivered.'
                      'EngineeringUnits', cli_cert=cli_cert)
    assert "Text='kg/min'" in flow_units, flow_units


# --- its own process: watchdog, safe state, state across a restart -------------------------

def test_the_watchdog_safe_state_and_the_state_across_a_restart(tmp_path):
    sim = plc_sim(tmp_path, '--watchdog-s', '0.5', '--speed', '60', '--state',
                  tmp_path / 'state.json')
    cert, key = client_certificate(tmp_path / 'client')
    sim.trust(cert)
    with sim:
        session(sim.endpoint, cert, key, write([5000.0, 4500.0, 4500.0, 4500.0]))
        assert sim.process.wait_for_output('watchdog: no setpoint write', 30.0), sim.log()

        async def status(client, ns):
            return await read_values(client, ns, ['TankLine.Status.Mode', 'TankLine.SimTime']
                                     + setpoint_names(N_FLOWS) + LEVELS)
        mode, t1, *rest = session(sim.endpoint, cert, key, status, user=VIEWER,
                                  password=VIEWER_PASSWORD)
        assert mode == 'safe' and rest[:N_FLOWS] == [0.0] * N_FLOWS
        held = rest[N_FLOWS:]
        assert held[0] > 4.0, 'tank 1 filled while q0 > q1'
        # Safe: every valve closed, the levels hold.
        assert wait_for(lambda: session(sim.endpoint, cert, key, status)[1] > t1 + 60.0, 10)
        assert_allclose(session(sim.endpoint, cert, key, status)[2 + N_FLOWS:], held,
                        atol=1e-12, err_msg='levels held in the safe state')
        sim.process.stop()          # SIGTERM: it saves its state
        sim.start()                 # same port, same state file
        mode2, t2, *rest2 = session(sim.endpoint, cert, key, status)
        assert mode2 == 'safe', 'a restored PLC waits in its safe state for a write'
        assert t2 >= t1 and rest2[N_FLOWS:] == pytest.approx(held, abs=1e-12), \
            'the tanks kept their levels through the restart'
        # Written and read in one session: the watchdog (0.5 s) trips again when the read
        # waits for a second session's handshake, which once took longer than that here
        # beside the real-time runs (mode 'safe' read back).

        async def write_then_status(client, ns):
            await write([4500.0] * N_FLOWS)(client, ns)
            return await status(client, ns)
        assert session(sim.endpoint, cert, key, write_then_status)[0] == 'run'


def test_hash_password_and_a_plaintext_users_file(tmp_path):
    script = ROOT / 'scripts' / 'plc_sim.py'
    made = subprocess.run([sys.executable, str(script), '--hash-password'], input='s3cret\n',
                          capture_output=True, text=True, timeout=60)
    assert made.returncode == 0 and made.stdout.startswith('scrypt$'), made.stderr
    from tank_plant.plc_users import verify_password
    assert verify_password('s3cret', made.stdout.strip())
    users = tmp_path / 'users.yaml'
    users.write_text('op: {password: s3cret, role: operator}\n')
    refused = subprocess.run([sys.executable, str(script), '--users', str(users), '--pki',
                              str(tmp_path / 'pki'), '--port', '0'], capture_output=True,
                             text=True, timeout=60)
    assert refused.returncode == 2 and 'plaintext passwords are refused' in refused.stderr
    nobody = subprocess.run([sys.executable, str(script), '--pki', str(tmp_path / 'pki'),
                             '--port', '0'], capture_output=True, text=True, timeout=60)
    assert nobody.returncode == 2 and 'nobody could connect' in nobody.stderr

"""Helpers for the tests against the PLC simulator (ros2 run tank_plant plc_sim).

:func:`plc_sim` is tank_launch.plc_sim.PlcSim in the test's ROS environment (a child in its
own process group, on a free port, with an operator and a viewer). :func:`session` opens an
OPC UA session as a client the project did not write would (asyncua's Client), with a
certificate of its own.
"""
import asyncio

from system_helpers import env
from tank_launch.plc_sim import (OPERATOR, OPERATOR_ENV, OPERATOR_PASSWORD, plant_certificate,
                                 PlcSim, VIEWER, VIEWER_PASSWORD)
from tank_plant import plc_pki
from tank_plant.plc_server import NAMESPACE

__all__ = ['client_certificate', 'OPERATOR', 'OPERATOR_ENV', 'OPERATOR_PASSWORD',
           'plant_certificate', 'plc_sim', 'read_values', 'session', 'setpoint_names', 'VIEWER',
           'VIEWER_PASSWORD']
TEST_CLIENT_URI = 'urn:tank-line:test-client'


def plc_sim(directory, *args, prefix=()):
    """A PLC simulator in ``directory`` (started by ``with`` or ``start()``)."""
    return PlcSim(directory, *args, env=env(), prefix=prefix)


def client_certificate(directory, uri=TEST_CLIENT_URI):
    """(cert, key) of a client in ``directory``/own (made once)."""
    return plc_pki.ensure_own_certificate(directory, uri, 'tank_line test client')


async def _session(endpoint, cert, key, user, password, uri, body):
    from asyncua import Client, ua
    from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256

    client = Client(endpoint, timeout=5)
    client.application_uri = uri
    if user is not None:
        client.set_user(user)
        client.set_password(password)
    await client.set_security(SecurityPolicyBasic256Sha256, str(cert), str(key),
                              mode=ua.MessageSecurityMode.SignAndEncrypt)
    await client.connect()
    try:
        ns = await client.get_namespace_index(NAMESPACE)
        return await body(client, ns)
    finally:
        await client.disconnect()


def session(endpoint, cert, key, body, user=OPERATOR, password=OPERATOR_PASSWORD,
            uri=TEST_CLIENT_URI):
    """Run ``await body(client, namespace_index)`` in a session; its result (or the
    session's refusal as the exception asyncua raises)."""
    return asyncio.run(_session(endpoint, cert, key, user, password, uri, body))


async def read_values(client, ns, names):
    """The values of ``s=NAME`` nodes of the PLC's namespace."""
    return await client.read_values([client.get_node(f'ns={ns};s={n}') for n in names])


def setpoint_names(n_flows):
    return [f'TankLine.Flow{j}.Setpoint' for j in range(n_flows)]

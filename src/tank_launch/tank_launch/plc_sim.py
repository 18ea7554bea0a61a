"""The PLC simulator as a child process (`ros2 run tank_plant plc_sim`), for runs against a
PLC: the fault matrix's PLC rows and the tests (docs/plant_io.md).

:class:`PlcSim` keeps everything of one simulator in a directory: its certificate store
(``pki/``), a users file with an operator and a viewer (passwords here, hashes in the
file), its log and its ready file. It starts on a free port and keeps that port across
:meth:`PlcSim.restart`, so a client reconnects to the same endpoint; it is stopped by its
process group (tank_launch.processes).
"""
from __future__ import annotations

import json
from pathlib import Path
import shutil
from typing import Optional, Sequence

from ros2_lite.api.ament import command_for, resolve_executable
from ros2_lite.api.graph import wait_for
from tank_launch.processes import ManagedProcess
from tank_plant import plc_pki, plc_users
from tank_plant.plc_client import CLIENT_NAME, CLIENT_URI

OPERATOR, OPERATOR_PASSWORD = 'op', 'open sesame'
VIEWER, VIEWER_PASSWORD = 'eye', 'look only'
#: The environment of a plant node that signs in as the operator.
OPERATOR_ENV = {'TANK_PLC_USER': OPERATOR, 'TANK_PLC_PASSWORD': OPERATOR_PASSWORD}


def plant_certificate(pki_dir):
    """The plant node's (cert, key) in ``pki_dir``/own, made where the node finds it."""
    return plc_pki.ensure_own_certificate(pki_dir, CLIENT_URI, CLIENT_NAME)


class PlcSim:
    """One PLC simulator in ``directory`` (module docstring); ``args`` go to plc_sim."""

    def __init__(self, directory, *args, env: dict, name: str = 'plc',
                 prefix: Sequence[str] = ()):
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.pki = self.dir / 'pki'
        self.users = self.dir / 'users.yaml'
        if not self.users.exists():
            self.users.write_text(
                f"{OPERATOR}: {{password_hash: '{plc_users.hash_password(OPERATOR_PASSWORD)}',"
                f" role: operator}}\n"
                f"{VIEWER}: {{password_hash: '{plc_users.hash_password(VIEWER_PASSWORD)}', "
                f"role: viewer}}\n")
        self.ready = self.dir / f'{name}.ready.json'
        self.args = [str(a) for a in args]
        self.env = env
        self.name = name
        #: Run it through this (e.g. ``ip netns exec NS``).
        self.prefix = list(prefix)
        self.port = 0
        self.endpoint: Optional[str] = None
        self.process: Optional[ManagedProcess] = None

    def command(self) -> list:
        return self.prefix + command_for(resolve_executable('tank_plant', 'plc_sim')) + [
            '--port', str(self.port), '--ready-file', str(self.ready), '--pki', str(self.pki),
            '--users', str(self.users), *self.args]

    def trust(self, cert_path, name: str = 'client.der') -> None:
        """Copy a client's certificate into the simulator's trusted/ folder."""
        shutil.copy(cert_path, plc_pki.trusted_dir(self.pki) / name)

    def trust_plant(self, pki_dir) -> None:
        """Make the plant node's certificate in ``pki_dir`` and trust it."""
        cert, _key = plant_certificate(pki_dir)
        self.trust(cert, 'plant_node.der')

    def start(self, timeout_s: float = 60.0) -> 'PlcSim':
        """Start it (again, on the port it had) and wait for its ready file."""
        self.ready.unlink(missing_ok=True)
        if self.process is None:
            self.process = ManagedProcess(self.name, self.command(), self.env,
                                          self.dir / f'{self.name}.log').start()
        else:
            self.process.cmd = self.command()
            self.process.restart()
        if not wait_for(lambda: self.ready.exists() or self.process.poll() is not None,
                        timeout_s) or not self.ready.exists():
            raise RuntimeError(f'plc_sim not ready in {timeout_s:g} s:\n'
                               f'{self.process.output()[-3000:]}')
        info = json.loads(self.ready.read_text())
        self.port, self.endpoint = info['port'], info['endpoint']
        return self

    def stop(self) -> Optional[int]:
        return None if self.process is None else self.process.stop()

    def log(self) -> str:
        return self.process.output() if self.process else ''

    def __enter__(self) -> 'PlcSim':
        return self.start()

    def __exit__(self, *exc_info) -> None:
        self.stop()

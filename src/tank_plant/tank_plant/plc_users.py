"""The PLC simulator's users: a YAML file of names, password hashes and roles (pure).

A users file maps each name to its password hash and role::

    alice: {password_hash: 'scrypt$16384$8$1$<salt b64>$<hash b64>', role: operator}
    bob:   {password_hash: 'scrypt$16384$8$1$...', role: viewer}

Only hashes are stored, never a password: :func:`hash_password` (``plc_sim --hash-password``)
makes one with hashlib.scrypt (memory-hard, so a stolen file is slow to brute-force) and a
random 16-byte salt; :func:`verify_password` recomputes it with the stored parameters and
compares in constant time (hmac.compare_digest). A file with a plaintext ``password`` key, an
unknown role or a malformed hash is refused as a whole (:class:`UsersError`, naming the user):
a PLC that started with a half-read user table would lock out or let in the wrong people.

Roles: a ``viewer`` reads and browses; an ``operator`` also writes the flow setpoints.
"""
from __future__ import annotations

import base64
import binascii
from dataclasses import dataclass
import hashlib
import hmac
import os
from typing import Dict, Optional

import yaml

VIEWER, OPERATOR = 'viewer', 'operator'
ROLES = (VIEWER, OPERATOR)
SCHEME = 'scrypt'
#: scrypt's cost parameters for new hashes (N, r, p): 16 MiB, ~50 ms on a laptop.
SCRYPT_N, SCRYPT_R, SCRYPT_P = 2 ** 14, 8, 1
SALT_BYTES = 16
HASH_BYTES = 32
#: Bounds on a stored hash's parameters: what a sane file holds, and no file can make a login
#: take minutes or gigabytes.
_MAX_N, _MAX_R, _MAX_P = 2 ** 20, 32, 16


class UsersError(ValueError):
    """A users file (or one of its entries) that cannot be used."""


@dataclass(frozen=True)
class PlcUser:
    name: str
    role: str
    password_hash: str

    @property
    def may_write(self) -> bool:
        """Whether the user may write setpoints (operators only)."""
        return self.role == OPERATOR


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode('ascii')


def _scrypt(password: str, salt: bytes, n: int, r: int, p: int, length: int) -> bytes:
    return hashlib.scrypt(password.encode('utf-8'), salt=salt, n=n, r=r, p=p, dklen=length,
                          maxmem=128 * r * (n + p + 2) + 1024 * 1024)


def hash_password(password: str, salt: Optional[bytes] = None) -> str:
    """``scrypt$N$r$p$<salt b64>$<hash b64>`` of ``password`` (a random salt by default)."""
    if not isinstance(password, str) or not password:
        raise ValueError('an empty password cannot be hashed')
    salt = os.urandom(SALT_BYTES) if salt is None else salt
    digest = _scrypt(password, salt, SCRYPT_N, SCRYPT_R, SCRYPT_P, HASH_BYTES)
    return f'{SCHEME}${SCRYPT_N}${SCRYPT_R}${SCRYPT_P}${_b64(salt)}${_b64(digest)}'


def parse_hash(text) -> tuple:
    """(n, r, p, salt, digest) of a stored hash; UsersError if malformed."""
    if not isinstance(text, str):
        raise UsersError(f'a password hash is a string, got {type(text).__name__}')
    parts = text.split('$')
    if len(parts) != 6 or parts[0] != SCHEME:
        raise UsersError(f'not a {SCHEME}$N$r$p$salt$hash password hash')
    try:
        n, r, p = (int(x) for x in parts[1:4])
        salt = base64.b64decode(parts[4], validate=True)
        digest = base64.b64decode(parts[5], validate=True)
    except (ValueError, binascii.Error):
        raise UsersError('malformed password hash (parameters or base64)') from None
    if not (1 < n <= _MAX_N and n & (n - 1) == 0 and 1 <= r <= _MAX_R and 1 <= p <= _MAX_P):
        raise UsersError(f'password hash parameters N={n} r={r} p={p} out of bounds')
    if len(salt) < 8 or len(digest) < 16:
        raise UsersError('password hash salt or digest too short')
    return n, r, p, salt, digest


def verify_password(password, stored_hash: str) -> bool:
    """Whether ``password`` matches ``stored_hash`` (constant-time compare); False for any
    malformed input, never an exception (a login attempt must not crash the server)."""
    if not isinstance(password, str):
        return False
    try:
        n, r, p, salt, digest = parse_hash(stored_hash)
    except UsersError:
        return False
    return hmac.compare_digest(_scrypt(password, salt, n, r, p, len(digest)), digest)


def parse_users(data, source: str = '<users>') -> Dict[str, PlcUser]:
    """The users of a loaded YAML mapping; UsersError naming the entry if anything is off."""
    if not isinstance(data, dict) or not data:
        raise UsersError(f'{source}: a users file is a non-empty mapping NAME: '
                         f'{{password_hash: ..., role: viewer|operator}}')
    users = {}
    for name, entry in data.items():
        where = f'{source}: user {name!r}'
        if not isinstance(name, str) or not name:
            raise UsersError(f'{where}: a user name is a non-empty string')
        if not isinstance(entry, dict):
            raise UsersError(f'{where}: an entry is a mapping {{password_hash, role}}')
        if 'password' in entry:
            raise UsersError(f'{where}: plaintext passwords are refused; store a hash made '
                             f'by plc_sim --hash-password as password_hash')
        unknown = set(entry) - {'password_hash', 'role'}
        if unknown:
            raise UsersError(f'{where}: unknown field(s) {sorted(unknown)}')
        role = entry.get('role')
        if role not in ROLES:
            raise UsersError(f'{where}: role must be one of {", ".join(ROLES)}, got {role!r}')
        try:
            parse_hash(entry.get('password_hash'))
        except UsersError as exc:
            raise UsersError(f'{where}: {exc}') from None
        users[name] = PlcUser(name, role, entry['password_hash'])
    return users


def load_users(path) -> Dict[str, PlcUser]:
    """The users of the YAML file ``path`` (UsersError if unreadable or malformed)."""
    try:
        with open(path) as stream:
            data = yaml.safe_load(stream)
    except OSError as exc:
        raise UsersError(f'{path}: cannot read the users file: {exc}') from None
    except yaml.YAMLError as exc:
        raise UsersError(f'{path}: not valid YAML: {exc}') from None
    return parse_users(data, str(path))


def authenticate(users: Dict[str, PlcUser], name, password) -> Optional[PlcUser]:
    """The user ``name`` if ``password`` is theirs, else None (unknown names cost a hash too,
    so the answer's time does not tell whether a name exists)."""
    user = users.get(name) if isinstance(name, str) else None
    if user is None:
        verify_password(password if isinstance(password, str) else '', _DUMMY_HASH)
        return None
    return user if verify_password(password, user.password_hash) else None


#: A fixed hash to spend the same time on for unknown names (its password is nobody's).
_DUMMY_HASH = (f'{SCHEME}${SCRYPT_N}${SCRYPT_R}${SCRYPT_P}$'
               f'{_b64(b"tank-line-nobody")}${_b64(bytes(HASH_BYTES))}')

"""Who may use the PLC simulator, and what for: asyncua's hooks of tank_plant.plc_server.

* :class:`UserTable`: asyncua's user manager over the users file (tank_plant.plc_users:
  scrypt hashes, roles viewer and operator); an anonymous session only if allowed, as a
  viewer;
* :class:`RoleRuleset`: asyncua's permission check per request: viewers read, operators also
  write, no role changes the address space;
* :func:`certificate_validator`: the client certificate's check at CreateSession against
  the PKI directory's ``trusted/`` (read at each session; a refused one goes to
  ``rejected/``).

asyncua is imported where it is used, as in plc_server; the log is the simulator's.
"""
from __future__ import annotations

import datetime
import logging

from tank_plant import plc_pki, plc_users

log = logging.getLogger('plc_sim')


def _asyncua_user_types():
    from asyncua import ua
    from asyncua.crypto.permission_rules import USER_TYPES
    viewer = {ua.NodeId(t) for t in USER_TYPES} - {
        ua.NodeId(ua.ObjectIds.WriteRequest_Encoding_DefaultBinary),
        ua.NodeId(ua.ObjectIds.CallRequest_Encoding_DefaultBinary)}
    return viewer, {ua.NodeId(t) for t in USER_TYPES}


class RoleRuleset:
    """asyncua's permission check per request: viewers read, operators also write.

    A session's user is an asyncua ``User`` whose ``name`` is the users file's (None for an
    anonymous viewer); no role may change the address space (AddNodes and the like).
    """

    def __init__(self, users):
        self.users = users
        self.viewer_types, self.operator_types = _asyncua_user_types()

    def may_write(self, user) -> bool:
        entry = self.users.get(getattr(user, 'name', None))
        return entry is not None and entry.may_write

    def check_validity(self, user, action_type_id, body) -> bool:
        allowed = self.operator_types if self.may_write(user) else self.viewer_types
        return action_type_id in allowed


class UserTable:
    """asyncua's user manager over the users file (an anonymous session: a viewer, if
    allowed); ``None`` refuses the session (BadUserAccessDenied)."""

    def __init__(self, users, allow_anonymous: bool):
        self.users = users
        self.allow_anonymous = allow_anonymous

    def get_user(self, iserver, username=None, password=None, certificate=None):
        from asyncua.crypto.permission_rules import User, UserRole
        if username is None:
            if self.allow_anonymous:
                return User(role=UserRole.User, name=None)
            log.warning('refused an anonymous session (start with --allow-anonymous)')
            return None
        user = plc_users.authenticate(self.users, username, password)
        if user is None:
            log.warning('refused user %r: unknown name or wrong password', username)
            return None
        log.info('session of %s (%s)', user.name, user.role)
        return User(role=UserRole.User, name=user.name)


def certificate_validator(pki_dir):
    """asyncua's certificate check at CreateSession: trusted/ read now; a refused
    certificate goes to rejected/ (BadCertificateUntrusted, or BadCertificateTimeInvalid)."""
    async def validate(certificate, app_description) -> None:
        from asyncua import ua
        from asyncua.server.internal_session import ServiceError
        from cryptography.hazmat.primitives.serialization import Encoding

        der = certificate.public_bytes(Encoding.DER)
        now = datetime.datetime.now(datetime.timezone.utc)
        if not certificate.not_valid_before_utc <= now <= certificate.not_valid_after_utc:
            log.warning('refused certificate %s: outside its validity', plc_pki.thumbprint(der))
            raise ServiceError(ua.StatusCodes.BadCertificateTimeInvalid)
        if der not in plc_pki.trusted_certificates(pki_dir):
            path = plc_pki.reject(pki_dir, der)
            log.warning('refused untrusted certificate of %s: %s (copy it to %s to trust it)',
                        getattr(app_description, 'ApplicationUri', '?'), path,
                        plc_pki.trusted_dir(pki_dir))
            raise ServiceError(ua.StatusCodes.BadCertificateUntrusted)
    return validate

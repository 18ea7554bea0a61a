"""The OPC UA certificate store layout shared by the PLC simulator and its clients.

A PKI directory holds::

    DIR/own/cert.der    this application's certificate (DER), made on first start
    DIR/own/key.pem     its private key (PEM, unencrypted, mode 0600)
    DIR/trusted/        peers' certificates (DER) this application trusts
    DIR/rejected/       peers' certificates it refused, as <sha1 thumbprint>.der

the layout OPC UA servers use, so trusting a client is copying its ``own/cert.der`` into the
server's ``trusted/`` (and a refused certificate is found in ``rejected/`` to be vetted and
moved). The certificate is self-signed, RSA 2048 with SHA-256 (Basic256Sha256), and its
SubjectAltName carries the application URI (OPC UA Part 6 6.2.2: a peer checks it against
the application description) and the host's DNS names and IP addresses. Uses the
cryptography package only (no asyncua), so a client and the server make theirs alike.
"""
from __future__ import annotations

import datetime
import hashlib
import ipaddress
import os
from pathlib import Path
from typing import Sequence, Tuple

OWN, TRUSTED, REJECTED = 'own', 'trusted', 'rejected'
CERT_NAME, KEY_NAME = 'cert.der', 'key.pem'
#: Validity of a made certificate [days]: long enough for a rig, short enough to be renewed.
VALID_DAYS = 5 * 365


def own_dir(pki_dir) -> Path:
    return Path(pki_dir) / OWN


def trusted_dir(pki_dir) -> Path:
    """Where the trusted peers' DER certificates are (made if absent)."""
    path = Path(pki_dir) / TRUSTED
    path.mkdir(parents=True, exist_ok=True)
    return path


def rejected_dir(pki_dir) -> Path:
    """Where refused peers' certificates are written (made if absent)."""
    path = Path(pki_dir) / REJECTED
    path.mkdir(parents=True, exist_ok=True)
    return path


def thumbprint(cert_der: bytes) -> str:
    """The certificate's SHA-1 thumbprint in hex (OPC UA's certificate identifier)."""
    return hashlib.sha1(bytes(cert_der)).hexdigest()


def _general_names(application_uri: str, hosts: Sequence[str]):
    from cryptography import x509
    names = [x509.UniformResourceIdentifier(application_uri)]
    for host in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    return names


def ensure_own_certificate(pki_dir, application_uri: str, common_name: str,
                           hosts: Sequence[str] = ('localhost', '127.0.0.1')
                           ) -> Tuple[Path, Path]:
    """(cert_path, key_path) of DIR/own/, made (self-signed) if either is missing.

    An existing pair is kept as it is (its peers trust that certificate); ``trusted/`` and
    ``rejected/`` are made too, so the layout is complete after the first start.
    """
    own = own_dir(pki_dir)
    own.mkdir(parents=True, exist_ok=True)
    trusted_dir(pki_dir)
    rejected_dir(pki_dir)
    cert_path, key_path = own / CERT_NAME, own / KEY_NAME
    if cert_path.is_file() and key_path.is_file():
        return cert_path, key_path

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import rsa
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    key = rsa.generate_private_key(public_exponent=65537, key_size=2048)
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])
    now = datetime.datetime.now(datetime.timezone.utc)
    cert = (x509.CertificateBuilder()
            .subject_name(name).issuer_name(name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
            .add_extension(x509.SubjectAlternativeName(
                _general_names(application_uri, hosts)), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(
                digital_signature=True, content_commitment=True, key_encipherment=True,
                data_encipherment=True, key_agreement=False, key_cert_sign=False,
                crl_sign=False, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                critical=False)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                           critical=False)
            .sign(key, hashes.SHA256()))
    key_pem = key.private_bytes(serialization.Encoding.PEM,
                                serialization.PrivateFormat.TraditionalOpenSSL,
                                serialization.NoEncryption())
    # Key first, each file written whole then renamed: a crash leaves no certificate without
    # its key (the next start makes both again).
    _write_atomic(key_path, key_pem, mode=0o600)
    _write_atomic(cert_path, cert.public_bytes(serialization.Encoding.DER), mode=0o644)
    return cert_path, key_path


def _write_atomic(path: Path, data: bytes, mode: int) -> None:
    tmp = path.with_name(f'.{path.name}.{os.getpid()}.tmp')
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    with os.fdopen(fd, 'wb') as stream:
        stream.write(data)
    os.replace(tmp, path)


def trusted_certificates(pki_dir) -> set:
    """The DER bytes of every certificate in DIR/trusted/ (read now: a copied-in file counts
    from the next call)."""
    out = set()
    for path in sorted(trusted_dir(pki_dir).iterdir()):
        if path.is_file() and path.suffix.lower() == '.der':
            try:
                out.add(path.read_bytes())
            except OSError:
                continue
    return out


def reject(pki_dir, cert_der: bytes) -> Path:
    """Write a refused certificate to DIR/rejected/<thumbprint>.der; return its path."""
    path = rejected_dir(pki_dir) / f'{thumbprint(cert_der)}.der'
    if not path.is_file():
        _write_atomic(path, bytes(cert_der), mode=0o644)
    return path

"""Certificates for Zenoh's mutual TLS: one CA per deployment, one certificate per role and name.

A certificate folder holds ``ca.pem`` (the CA certificate every node trusts), ``ca.key`` (the CA's
private key, needed only to issue) and, per identity, ``<name>.pem`` + ``<name>.key``. An
identity is a role (``router``, ``robot``, ``ingest``, ``fusion``, ``detector``, ``client``,
``recorder``) and a name (the router's, the robot name, the detector id, a client's name: one key
chunk, see
:func:`wastedepth.schemas.keys.check_name`); both are recorded in the certificate's subject,
``CN=<role>:<name>, OU=<role>, O=wastedepth``, because Zenoh's access control keys on the common
name alone (``cert_common_names``). The certificates of a robot's services, ``ingest`` and
``fusion`` (named for the robot), live in ``<role>-<robot>.pem`` + ``.key`` (:func:`file_stem`),
every other in ``<name>.pem`` + ``.key``.

Only a **router**'s certificate can serve TLS: it alone names hosts (its subject alternative
names, by default ``localhost`` and ``127.0.0.1``: what a node's ``verify_name_on_connect``
checks against the endpoint it connects to) and carries the server-authentication usage. Every
other certificate names no host and is for client authentication only, so a node that holds
one (a client handed out to anyone, a detector on another host) cannot pose as the router: a
service connecting to it refuses the handshake (issue 24; before, every certificate named
``127.0.0.1`` and a rogue router with the client's received a robot's camera frames).

Keys are ECDSA P-256 (fast handshakes, supported by rustls, which Zenoh uses), written in PKCS#8
PEM with mode 0600. No file is ever overwritten: an existing one is an error, or, for
:func:`ensure`, reused after checking that it is what was asked for.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from wastedepth.errors import ConfigError
from wastedepth.schemas.keys import check_name
from wastedepth.trust.tls_defaults import (  # noqa: F401
    CA_DAYS,
    CERT_DAYS,
    DEFAULT_HOSTS,
    ROBOT_SERVICES,
    ROLES,
    ROUTER,
)

CA_CERT = "ca.pem"
CA_KEY = "ca.key"
ORGANIZATION = "wastedepth"

_DNS = re.compile(
    r"^(?=.{1,253}$)[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*$"
)  # noqa: E501


class CertificateError(ConfigError):
    """A certificate folder, file or request is wrong; ``path`` names the file when there is one."""

    def __init__(self, problem: str, path: str | os.PathLike | None = None):
        self.path = None if path is None else Path(path)
        super().__init__(f"{path}: {problem}" if path is not None else problem)


@dataclass(frozen=True)
class Identity:
    """Who a certificate speaks for: a role and a name (robot name, detector id, client name)."""

    role: str
    name: str

    def __post_init__(self) -> None:
        if self.role not in ROLES:
            raise CertificateError(f"role {self.role!r}: expected one of {', '.join(ROLES)}")
        check_name(self.name, f"{self.role} name")

    @property
    def common_name(self) -> str:
        """``<role>:<name>``, the subject CN that Zenoh's ACL matches (names hold no ``:``)."""
        return f"{self.role}:{self.name}"

    @classmethod
    def from_common_name(cls, cn: str) -> Identity:
        role, sep, name = cn.partition(":")
        if not sep:
            raise CertificateError(f"common name {cn!r}: expected <role>:<name>")
        return cls(role, name)


@dataclass(frozen=True)
class CertFiles:
    """The files a TLS session needs: the CA certificate, its own certificate and private key."""

    ca: Path
    cert: Path
    key: Path
    identity: Identity


# --------------------------------------------------------------------------- building blocks


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def _san(host: str) -> x509.GeneralName:
    """A subject alternative name: an IP address, or a DNS name; CertificateError otherwise."""
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        pass
    if not _DNS.match(host):
        raise CertificateError(f"host {host!r}: expected an IP address or a DNS name")
    return x509.DNSName(host)


def _write_new(path: Path, data: bytes, mode: int) -> None:
    """Create ``path`` with ``mode`` and write ``data``; never replaces an existing file."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    except FileExistsError:
        raise CertificateError("exists; not overwritten (remove it first)", path) from None
    except OSError as e:
        raise CertificateError(f"cannot create: {e.strerror}", path) from None
    with os.fdopen(fd, "wb") as f:
        os.fchmod(f.fileno(), mode)  # exact mode whatever the umask
        f.write(data)


def _refuse_existing(*paths: Path) -> None:
    for p in paths:
        if p.exists():
            raise CertificateError("exists; not overwritten (remove it first)", p)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def load_cert(path: str | os.PathLike) -> x509.Certificate:
    """A PEM certificate; CertificateError naming the file when it is missing or not one."""
    try:
        return x509.load_pem_x509_certificate(Path(path).read_bytes())
    except OSError as e:
        raise CertificateError(f"cannot read: {e.strerror}", path) from None
    except ValueError:
        raise CertificateError("not a PEM certificate", path) from None


def _load_key(path: Path) -> ec.EllipticCurvePrivateKey:
    try:
        key = serialization.load_pem_private_key(path.read_bytes(), password=None)
    except OSError as e:
        raise CertificateError(f"cannot read: {e.strerror}", path) from None
    except (ValueError, TypeError):
        raise CertificateError("not an unencrypted PEM private key", path) from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise CertificateError("not an EC private key", path)
    return key


# --------------------------------------------------------------------------- CA and certificates


def init_ca(folder: str | os.PathLike, days: int = CA_DAYS) -> Path:
    """Create a CA in ``folder`` (made if missing): ``ca.pem`` and ``ca.key`` (0600).

    Returns the path of ``ca.pem``. Refuses (CertificateError) when either file exists.
    """
    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    cert_path, key_path = d / CA_CERT, d / CA_KEY
    _refuse_existing(cert_path, key_path)
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, ORGANIZATION),
            x509.NameAttribute(NameOID.COMMON_NAME, f"{ORGANIZATION} CA"),
        ]
    )
    now = _now()
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=False,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    _write_new(key_path, _key_pem(key), 0o600)
    _write_new(cert_path, cert.public_bytes(serialization.Encoding.PEM), 0o644)
    return cert_path


def file_stem(role: str, name: str) -> str:
    """The file name (without ``.pem``/``.key``) of ``role``/``name``'s certificate: ``<name>``,
    or ``<role>-<name>`` for a robot's services (:data:`ROBOT_SERVICES`: ingest and fusion are
    named for their robot, as is the robot's own certificate)."""
    return f"{role}-{name}" if role in ROBOT_SERVICES else name


def cert_paths(folder: str | os.PathLike, name: str, role: str | None = None) -> tuple[Path, Path]:
    """Where the certificate and key of ``name`` (of ``role``, see :func:`file_stem`) live in
    ``folder``: ``<stem>.pem``, ``<stem>.key``."""
    check_name(name)
    stem = file_stem(role, name) if role else name
    if stem == "ca":
        raise CertificateError("name 'ca' is the CA's own; choose another")
    d = Path(folder)
    return d / f"{stem}.pem", d / f"{stem}.key"


def _hosts_for(role: str, hosts: Iterable[str] | None) -> list[str]:
    """The hosts a certificate of ``role`` names: a router's (default ``DEFAULT_HOSTS``, at least
    one), none for any other role (CertificateError if some are given)."""
    hosts = None if hosts is None else list(hosts)
    if role != ROUTER:
        if hosts:
            raise CertificateError(
                f"--host: only a router's certificate names hosts (a {role}'s serves no TLS, so "
                "that no one holding it can pose as the router)"
            )
        return []
    hosts = list(DEFAULT_HOSTS if hosts is None else hosts)
    if not hosts:
        raise CertificateError("at least one --host is needed")
    return hosts


def issue(
    folder: str | os.PathLike,
    role: str,
    name: str,
    hosts: Iterable[str] | None = None,
    days: int = CERT_DAYS,
) -> CertFiles:
    """Issue ``<stem>.pem`` and ``<stem>.key`` (0600, :func:`file_stem`) for ``role`` with the
    folder's CA.

    A router's certificate names ``hosts`` (default ``DEFAULT_HOSTS``) and serves both ends of
    a link (server and client authentication: a router may link to another); any other role's
    names no host and is for client authentication only. Refuses when either file exists.
    """
    ident = Identity(role, name)
    d = Path(folder)
    hosts = _hosts_for(role, hosts)
    sans = [_san(h) for h in hosts]
    usages = [ExtendedKeyUsageOID.CLIENT_AUTH]
    if role == ROUTER:
        usages.insert(0, ExtendedKeyUsageOID.SERVER_AUTH)
    ca_cert = load_cert(d / CA_CERT)
    ca_key = _load_key(d / CA_KEY)
    cert_path, key_path = cert_paths(d, name, role)
    _refuse_existing(cert_path, key_path)
    key = ec.generate_private_key(ec.SECP256R1())
    now = _now()
    builder = (
        x509.CertificateBuilder()
        .subject_name(
            x509.Name(
                [
                    x509.NameAttribute(NameOID.ORGANIZATION_NAME, ORGANIZATION),
                    x509.NameAttribute(NameOID.ORGANIZATIONAL_UNIT_NAME, role),
                    x509.NameAttribute(NameOID.COMMON_NAME, ident.common_name),
                ]
            )
        )
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(min(now + dt.timedelta(days=days), ca_cert.not_valid_after_utc))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=False,
                crl_sign=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.ExtendedKeyUsage(usages), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
            critical=False,
        )
    )
    if sans:
        builder = builder.add_extension(x509.SubjectAlternativeName(sans), critical=False)
    cert = builder.sign(ca_key, hashes.SHA256())
    _write_new(key_path, _key_pem(key), 0o600)
    _write_new(cert_path, cert.public_bytes(serialization.Encoding.PEM), 0o644)
    return CertFiles(d / CA_CERT, cert_path, key_path, ident)


# --------------------------------------------------------------------------- reading back


def identity_of(cert: x509.Certificate, path: str | os.PathLike | None = None) -> Identity:
    """The role and name a certificate was issued for (from its subject CN)."""
    cns = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    if len(cns) != 1:
        raise CertificateError("expected exactly one common name in the subject", path)
    try:
        return Identity.from_common_name(str(cns[0].value))
    except ConfigError as e:
        raise CertificateError(f"not a wastedepth certificate ({e})", path) from None


def hosts_of(cert: x509.Certificate) -> list[str]:
    """The subject alternative names (IP addresses and DNS names) as strings."""
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return []
    return [str(v) for v in san.get_values_for_type(x509.DNSName)] + [
        str(v) for v in san.get_values_for_type(x509.IPAddress)
    ]


def can_serve(cert: x509.Certificate) -> bool:
    """Whether ``cert`` could pass as a TLS server: it names a host or allows server use."""
    try:
        eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    except x509.ExtensionNotFound:
        return True  # no usage restriction: webpki accepts it for any
    return bool(hosts_of(cert)) or ExtendedKeyUsageOID.SERVER_AUTH in eku


def check_issued_by(cert: x509.Certificate, ca: x509.Certificate, path=None) -> None:
    """CertificateError unless ``cert`` is signed by ``ca`` and valid now."""
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        raise CertificateError("not issued by this folder's CA", path) from None
    now = _now()
    if not cert.not_valid_before_utc <= now <= cert.not_valid_after_utc:
        raise CertificateError(f"not valid now (expires {cert.not_valid_after_utc:%Y-%m-%d})", path)


def identities(folder: str | os.PathLike) -> list[Identity]:
    """Every identity with a certificate in ``folder`` issued by its CA, sorted by name."""
    d = Path(folder)
    ca = load_cert(d / CA_CERT)
    out = []
    for p in sorted(d.glob("*.pem")):
        if p.name == CA_CERT:
            continue
        cert = load_cert(p)
        check_issued_by(cert, ca, p)
        out.append(identity_of(cert, p))
    return out


def ensure(
    folder: str | os.PathLike,
    role: str,
    name: str,
    hosts: Iterable[str] | None = None,
    required_hosts: Iterable[str] | None = None,
) -> CertFiles:
    """The files of ``role``/``name`` in ``folder``, creating what is missing (CA included).

    A new router certificate names ``hosts`` (see :func:`issue`). Existing files are reused only
    when they are what was asked for: issued by the folder's CA, for this role and name, naming
    every host of ``required_hosts`` (default: ``hosts``), and, for any role but the router, not
    able to serve TLS (one issued before the router had its own certificate could pose as it);
    otherwise CertificateError, and nothing is replaced.
    """
    ident = Identity(role, name)
    d = Path(folder)
    hosts = _hosts_for(role, hosts)
    required = hosts if required_hosts is None else list(required_hosts)
    if not (d / CA_CERT).exists():
        init_ca(d)
    cert_path, key_path = cert_paths(d, name, role)
    if not cert_path.exists() and not key_path.exists():
        return issue(d, role, name, hosts)
    if not key_path.exists():
        raise CertificateError(f"has no key beside it ({key_path.name})", cert_path)
    cert = load_cert(cert_path)
    check_issued_by(cert, load_cert(d / CA_CERT), cert_path)
    got = identity_of(cert, cert_path)
    if got != ident:
        raise CertificateError(f"issued for {got.common_name}, not {ident.common_name}", cert_path)
    if role != ROUTER and can_serve(cert):
        raise CertificateError(
            "names hosts or allows server use, so its holder could pose as the router (issued "
            "before routers had their own certificates); remove it and its key to issue anew",
            cert_path,
        )
    missing = [h for h in required if h not in hosts_of(cert)]
    if missing:
        raise CertificateError(f"lacks host(s) {', '.join(missing)}; issue a new one", cert_path)
    key = _load_key(key_path)
    if key.public_key() != cert.public_key():
        raise CertificateError(f"does not match its certificate {cert_path.name}", key_path)
    return CertFiles(d / CA_CERT, cert_path, key_path, ident)

"""The certificate folder: a CA and per-role certificates made with cryptography, read back."""

from __future__ import annotations

import ipaddress
import stat
import subprocess
import sys

import pytest
from cryptography import x509
from cryptography.hazmat.primitives import serialization
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from wastedepth.errors import ConfigError
from wastedepth.trust import certs
from wastedepth.trust.certs import CertificateError, Identity


def _mode(path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_init_and_issue_write_what_zenoh_reads(tmp_path):
    ca_path = certs.init_ca(tmp_path / "c")
    d = ca_path.parent
    assert ca_path == d / "ca.pem" and _mode(d / "ca.key") == 0o600
    f = certs.issue(d, "router", "r1", ["localhost", "127.0.0.1", "10.1.2.3"])
    assert (f.cert, f.key, f.ca) == (d / "r1.pem", d / "r1.key", d / "ca.pem")
    assert _mode(f.key) == 0o600 and _mode(f.cert) == 0o644
    assert f.key.read_bytes().startswith(b"-----BEGIN PRIVATE KEY-----")  # PKCS#8
    cert = certs.load_cert(f.cert)
    subject = {a.oid: a.value for a in cert.subject}
    assert subject[NameOID.COMMON_NAME] == "router:r1"
    assert subject[NameOID.ORGANIZATIONAL_UNIT_NAME] == "router"
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert san.get_values_for_type(x509.DNSName) == ["localhost"]
    assert san.get_values_for_type(x509.IPAddress) == [
        ipaddress.ip_address("127.0.0.1"),
        ipaddress.ip_address("10.1.2.3"),
    ]
    eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    assert set(eku) == {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH}
    ca = certs.load_cert(ca_path)
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    certs.check_issued_by(cert, ca)
    assert certs.identity_of(cert) == Identity("router", "r1") and certs.can_serve(cert)


@pytest.mark.parametrize("role", ["robot", "ingest", "fusion", "detector", "client", "recorder"])
def test_only_a_router_certificate_can_serve_tls(tmp_path, role):
    """Any other names no host and allows client authentication only (issue 24: a rogue router
    holding the client's certificate received a robot's frames)."""
    f = certs.ensure(tmp_path, role, "n1")
    cert = certs.load_cert(f.cert)
    with pytest.raises(x509.ExtensionNotFound):
        cert.extensions.get_extension_for_class(x509.SubjectAlternativeName)
    eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    assert list(eku) == [ExtendedKeyUsageOID.CLIENT_AUTH] and not certs.can_serve(cert)
    with pytest.raises(ConfigError, match="only a router's certificate names hosts"):
        certs.issue(tmp_path, role, "n2", ["127.0.0.1"])


def test_a_certificate_from_before_the_router_role_is_refused(tmp_path):
    """A robot certificate that names hosts and allows server use, as every one did before."""
    from cryptography.hazmat.primitives import hashes

    f = certs.ensure(tmp_path, "robot", "r1")
    old = certs.load_cert(f.cert)
    ca_key = certs._load_key(tmp_path / "ca.key")
    b = x509.CertificateBuilder().subject_name(old.subject).issuer_name(old.issuer)
    b = b.public_key(old.public_key()).serial_number(x509.random_serial_number())
    b = b.not_valid_before(old.not_valid_before_utc).not_valid_after(old.not_valid_after_utc)
    b = b.add_extension(x509.SubjectAlternativeName([x509.DNSName("localhost")]), critical=False)
    f.cert.unlink()
    f.cert.write_bytes(b.sign(ca_key, hashes.SHA256()).public_bytes(serialization.Encoding.PEM))
    with pytest.raises(CertificateError, match="r1.pem: names hosts or allows server use"):
        certs.ensure(tmp_path, "robot", "r1")


def test_nothing_is_ever_overwritten(tmp_path):
    certs.init_ca(tmp_path)
    before = (tmp_path / "ca.pem").read_bytes()
    with pytest.raises(CertificateError, match="ca.pem: exists; not overwritten"):
        certs.init_ca(tmp_path)
    assert (tmp_path / "ca.pem").read_bytes() == before
    certs.issue(tmp_path, "client", "c1")
    key = (tmp_path / "c1.key").read_bytes()
    with pytest.raises(CertificateError, match="c1.pem: exists"):
        certs.issue(tmp_path, "detector", "c1")  # same file name, other role
    assert (tmp_path / "c1.key").read_bytes() == key
    (tmp_path / "lone.key").write_text("x")  # a key without its certificate blocks an issue
    with pytest.raises(CertificateError, match="lone.key: exists"):
        certs.issue(tmp_path, "client", "lone")
    assert not (tmp_path / "lone.pem").exists()


@pytest.mark.parametrize(
    ("role", "name", "hosts", "match"),
    [
        ("admin", "x", ["localhost"], "role 'admin'"),
        ("router", "r/1", ["localhost"], "router name 'r/1'"),
        ("router", "ca", ["localhost"], "name 'ca' is the CA's"),
        ("router", "r1", ["bad host"], "host 'bad host'"),
        ("router", "r1", [], "at least one --host"),
    ],
)
def test_bad_requests_name_the_problem(tmp_path, role, name, hosts, match):
    certs.init_ca(tmp_path)
    with pytest.raises(ConfigError, match=match):
        certs.issue(tmp_path, role, name, hosts)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ca.key", "ca.pem"]


def test_issue_without_a_ca_says_so(tmp_path):
    with pytest.raises(CertificateError, match="ca.pem: cannot read"):
        certs.issue(tmp_path, "robot", "r1")


def test_ensure_creates_what_is_missing_and_reuses_only_what_fits(tmp_path):
    f = certs.ensure(tmp_path, "client", "client")
    assert {p.name for p in tmp_path.iterdir()} == {"ca.pem", "ca.key", "client.pem", "client.key"}
    pem = f.cert.read_bytes()
    assert certs.ensure(tmp_path, "client", "client") == f and f.cert.read_bytes() == pem
    with pytest.raises(CertificateError, match="issued for client:client, not detector:client"):
        certs.ensure(tmp_path, "detector", "client")
    certs.ensure(tmp_path, "router", "router")
    with pytest.raises(CertificateError, match=r"lacks host\(s\) 10.0.0.1"):
        certs.ensure(tmp_path, "router", "router", ["10.0.0.1"])
    # a certificate from another CA dropped into the folder is refused, not trusted
    other = tmp_path / "other"
    certs.ensure(other, "robot", "r9")
    (tmp_path / "r9.pem").write_bytes((other / "r9.pem").read_bytes())
    (tmp_path / "r9.key").write_bytes((other / "r9.key").read_bytes())
    with pytest.raises(CertificateError, match="r9.pem: not issued by this folder's CA"):
        certs.ensure(tmp_path, "robot", "r9")
    with pytest.raises(CertificateError, match="r9.pem: not issued"):
        certs.identities(tmp_path)
    (tmp_path / "r9.pem").unlink()
    (tmp_path / "r9.key").unlink()
    # a key that belongs to another certificate
    certs.ensure(tmp_path, "robot", "r2")
    (tmp_path / "r2.key").unlink()
    (tmp_path / "r2.key").write_bytes((tmp_path / "client.key").read_bytes())
    with pytest.raises(CertificateError, match="r2.key: does not match its certificate"):
        certs.ensure(tmp_path, "robot", "r2")


def test_identities_lists_the_folder(tmp_path):
    certs.ensure(tmp_path, "robot", "r1")
    certs.ensure(tmp_path, "detector", "gpu")
    certs.ensure(tmp_path, "client", "alice")
    assert certs.identities(tmp_path) == [
        Identity("client", "alice"),
        Identity("detector", "gpu"),
        Identity("robot", "r1"),
    ]


def test_a_robots_services_have_certificates_of_their_own_beside_the_robots(tmp_path):
    """ingest and fusion are named for their robot, as the robot's own certificate is: their
    files carry the role (``ingest-r1.pem``), so the three live in one folder."""
    own = [certs.ensure(tmp_path, role, "r1") for role in ("robot", "ingest", "fusion")]
    assert [f.cert.name for f in own] == ["r1.pem", "ingest-r1.pem", "fusion-r1.pem"]
    assert [f.key.name for f in own] == ["r1.key", "ingest-r1.key", "fusion-r1.key"]
    assert certs.ensure(tmp_path, "ingest", "r1") == own[1]  # found again, not re-issued
    assert [certs.identity_of(certs.load_cert(f.cert)).common_name for f in own] == [
        "robot:r1",
        "ingest:r1",
        "fusion:r1",
    ]
    assert set(certs.identities(tmp_path)) == {f.identity for f in own}


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "wastedepth", "certs", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_cli_init_issue_and_config(tmp_path):
    d = tmp_path / "certs"
    r = _cli("init", d)
    assert r.returncode == 0 and "ca.pem" in r.stdout, r.stderr
    r = _cli("issue", d, "--role", "router", "--name", "rt", "--host", "robot.local")
    assert r.returncode == 0 and "router:rt" in r.stdout and "robot.local" in r.stdout, r.stderr
    assert certs.hosts_of(certs.load_cert(d / "rt.pem")) == ["robot.local"]
    r = _cli("issue", d, "--role", "detector", "--name", "gpu", "--host", "gpu.local")
    assert r.returncode == 2 and "only a router's certificate names hosts" in r.stderr
    r = _cli("issue", d, "--role", "detector", "--name", "gpu")
    assert r.returncode == 0 and "client authentication only" in r.stdout, r.stderr
    r = _cli("issue", d, "--role", "detector", "--name", "gpu")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "gpu.pem: exists" in r.stderr
    r = _cli("issue", d, "--role", "pilot", "--name", "x")
    assert r.returncode == 2 and "invalid choice: 'pilot'" in r.stderr
    r = _cli("init", d)
    assert r.returncode == 2 and "ca.pem: exists" in r.stderr
    r = _cli("config", d, "--role", "robot", "--name", "r1", "--router")
    assert r.returncode == 2 and "a router listens with a router certificate" in r.stderr
    r = _cli("config", d, "--role", "router", "--name", "router", "--router")
    assert r.returncode == 0, r.stderr
    assert '"default_permission": "deny"' in r.stdout and "detector:gpu" in r.stdout
    assert (d / "router.pem").exists()  # created, being missing

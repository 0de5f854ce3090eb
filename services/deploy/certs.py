"""`intercept deploy certs`: a deployment's CA, one key + certificate per service identity, router certificates.

Files written into the output directory (PEM):
  ca.crt, ca.key                     the deployment's certificate authority (keep ca.key off the hosts)
  <identity>.crt, <identity>.key     one per identity; the identity is the certificate's common name
  router-<host>.crt/.key             a router's certificate: common name `router-<host>`, subjectAltName = the
                                     host's address (so clients can verify the name they connect to)
Every leaf certificate carries both serverAuth and clientAuth, so a router uses one certificate to listen and to
connect to the other routers.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from services.deploy.acl import router_identity

CA_FILE = "ca.crt"
CA_KEY_FILE = "ca.key"
DEFAULT_DAYS = 825


@dataclass(frozen=True)
class Issued:
    """Paths of one identity's certificate and private key."""

    identity: str
    cert: Path
    key: Path


def cert_path(out_dir: Path, identity: str) -> Path:
    """Where `identity`'s certificate lives in a certificate directory."""
    return Path(out_dir) / f"{identity}.crt"


def key_path(out_dir: Path, identity: str) -> Path:
    """Where `identity`'s private key lives in a certificate directory."""
    return Path(out_dir) / f"{identity}.key"


def _new_key() -> ec.EllipticCurvePrivateKey:
    return ec.generate_private_key(ec.SECP256R1())


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    data = key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _write_cert(path: Path, cert: x509.Certificate) -> None:
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def _name(common_name: str, organization: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, organization),
            x509.NameAttribute(NameOID.COMMON_NAME, common_name),
        ]
    )


def make_ca(
    out_dir: Path, ca_name: str, days: int = DEFAULT_DAYS
) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    """Create (or load, if ca.crt and ca.key exist) the deployment's CA in `out_dir`."""
    out_dir.mkdir(parents=True, exist_ok=True)
    cert_file, key_file = out_dir / CA_FILE, out_dir / CA_KEY_FILE
    if cert_file.exists() and key_file.exists():
        cert = x509.load_pem_x509_certificate(cert_file.read_bytes())
        key = serialization.load_pem_private_key(key_file.read_bytes(), password=None)
        assert isinstance(key, ec.EllipticCurvePrivateKey)
        return cert, key
    key = _new_key()
    now = dt.datetime.now(dt.UTC)
    name = _name(ca_name, ca_name)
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
                digital_signature=True,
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
    _write_key(key_file, key)
    _write_cert(cert_file, cert)
    return cert, key


def _san(names: list[str]) -> list[x509.GeneralName]:
    out: list[x509.GeneralName] = []
    for n in names:
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(n)))
        except ValueError:
            out.append(x509.DNSName(n))
    return out


def issue(
    out_dir: Path,
    identity: str,
    ca: tuple[x509.Certificate, ec.EllipticCurvePrivateKey],
    alt_names: list[str] | None = None,
    days: int = DEFAULT_DAYS,
) -> Issued:
    """Issue a key + certificate for `identity` (its common name), with `alt_names` (addresses or DNS names)."""
    ca_cert, ca_key = ca
    key = _new_key()
    now = dt.datetime.now(dt.UTC)
    organization = ca_cert.subject.get_attributes_for_oid(NameOID.ORGANIZATION_NAME)[0].value
    builder = (
        x509.CertificateBuilder()
        .subject_name(_name(identity, str(organization)))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
            critical=False,
        )
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False
        )
    )
    # webpki wants a subjectAltName on every end-entity certificate; the identity is a valid DNS label.
    builder = builder.add_extension(
        x509.SubjectAlternativeName(_san([*(alt_names or []), identity])), critical=False
    )
    cert = builder.sign(ca_key, hashes.SHA256())
    issued = Issued(identity, cert_path(out_dir, identity), key_path(out_dir, identity))
    _write_key(issued.key, key)
    _write_cert(issued.cert, cert)
    return issued


def parse_router(spec: str) -> tuple[str, list[str]]:
    """`host=addr[,addr...]` → (host, addresses); e.g. `server=10.0.0.3,server.lan`."""
    host, sep, addrs = spec.partition("=")
    if not sep or not host or not addrs:
        raise ValueError(f"router {spec!r}: expected HOST=ADDRESS[,ADDRESS...]")
    return host, [a for a in addrs.split(",") if a]


def make_certs(
    out_dir: Path,
    ca_name: str,
    identities: list[str],
    routers: dict[str, list[str]],
    days: int = DEFAULT_DAYS,
) -> list[Issued]:
    """The CA (created once, then reused) and a certificate for each identity and each router."""
    out_dir = Path(out_dir)
    ca = make_ca(out_dir, ca_name, days)
    issued = [issue(out_dir, ident, ca, days=days) for ident in identities]
    for host, addresses in routers.items():
        issued.append(issue(out_dir, router_identity(host), ca, alt_names=addresses, days=days))
    return issued


def common_name(cert_file: Path) -> str:
    """The common name of a PEM certificate."""
    cert = x509.load_pem_x509_certificate(Path(cert_file).read_bytes())
    return str(cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value)

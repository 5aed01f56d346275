"""Certificates of the secure bus profile: one CA per site, one certificate per role.

``init_certificates(dir, robot)`` writes, with the ``cryptography`` package (no home-made
crypto): ``ca.pem`` / ``ca.key`` (the site CA; keep ``ca.key`` offline), and for each role a
``<role>.pem`` / ``<role>.key`` pair whose subject common name is ``<role>.<robot>``
(:func:`common_name`). The router's certificate also names the hosts clients connect to
(subject alternative names: ``127.0.0.1``, ``localhost`` and any ``router_hosts``), so that
clients verify the router's name. Zenoh's TLS transport presents these certificates and its
access control matches ``cert_common_names`` against the common names (drivers.bus.secure).

Private keys are written 0600; an existing directory is never overwritten silently.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import re
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from mmpa_bt.errors import ConfigurationError

#: roles of the secure profile. ``runner``: the robot's own task runner (the only one that may
#: command); ``monitor``: read-only; ``arm``/``camera``/``base``: one real driver each; ``sim``: the
#: simulator, which serves all three drivers and its ground truth; ``router``: the zenoh router.
ROLES = ("router", "runner", "monitor", "arm", "camera", "base", "sim")
CLIENT_ROLES = tuple(r for r in ROLES if r != "router")

_ROBOT_RE = re.compile(r"^[A-Za-z0-9_\-]+$")
_VALID_DAYS = 825


class CertificateError(ConfigurationError, ValueError):
    """A certificate directory cannot be created or read; the message names the file."""


def common_name(role: str, robot_id: str) -> str:
    """The subject common name of ``role``'s certificate for ``robot_id`` (e.g. ``runner.ur5e_1``)."""
    if role not in ROLES and not re.fullmatch(r"[a-z][a-z0-9\-]*", role):
        raise CertificateError(f"unknown role {role!r}")
    return f"{role}.{robot_id}"


@dataclass(frozen=True)
class CertPair:
    """One role's certificate and private key files (PEM)."""

    cert: Path
    key: Path


def pair(certs_dir: str | os.PathLike[str], role: str) -> CertPair:
    """The files of ``role`` in ``certs_dir`` (not checked: see :func:`require`)."""
    d = Path(certs_dir)
    return CertPair(cert=d / f"{role}.pem", key=d / f"{role}.key")


def require(certs_dir: str | os.PathLike[str], role: str) -> CertPair:
    """The files of ``role``, which must exist, and the CA certificate; CertificateError names what is missing."""
    p = pair(certs_dir, role)
    for f in (Path(certs_dir) / "ca.pem", p.cert, p.key):
        if not f.is_file():
            raise CertificateError(f"{f}: no such file (create the certificates with `mmpa certs init "
                                   f"{certs_dir} --robot NAME`)")
    return p


def _key() -> ec.EllipticCurvePrivateKey:
    return ec.generate_private_key(ec.SECP256R1())


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "mmpa-bt"),
                      x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _write_cert(path: Path, cert: x509.Certificate) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(cert.public_bytes(serialization.Encoding.PEM))


@dataclass(frozen=True)
class CertificateAuthority:
    """A CA that signs role certificates (its key in memory)."""

    cert: x509.Certificate
    key: ec.EllipticCurvePrivateKey

    @classmethod
    def create(cls, robot_id: str) -> CertificateAuthority:
        key = _key()
        now = dt.datetime.now(dt.UTC)
        name = _name(f"mmpa-bt CA {robot_id}")
        cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
                .serial_number(x509.random_serial_number())
                .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=_VALID_DAYS))
                .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
                .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                             content_commitment=False, key_encipherment=False,
                                             data_encipherment=False, key_agreement=False,
                                             encipher_only=False, decipher_only=False), critical=True)
                .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
                .sign(key, hashes.SHA256()))
        return cls(cert=cert, key=key)

    @classmethod
    def load(cls, certs_dir: str | os.PathLike[str]) -> CertificateAuthority:
        d = Path(certs_dir)
        try:
            cert = x509.load_pem_x509_certificate((d / "ca.pem").read_bytes())
            key = serialization.load_pem_private_key((d / "ca.key").read_bytes(), password=None)
        except (OSError, ValueError) as exc:
            raise CertificateError(f"{d}: cannot read the CA (ca.pem, ca.key): {exc}") from None
        if not isinstance(key, ec.EllipticCurvePrivateKey):
            raise CertificateError(f"{d / 'ca.key'}: expected an EC private key")
        return cls(cert=cert, key=key)

    def issue(self, cn: str, hosts: tuple[str, ...] = ()) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
        """A certificate for subject ``cn`` (client and server auth), with ``hosts`` as SANs."""
        key = _key()
        now = dt.datetime.now(dt.UTC)
        sans: list[x509.GeneralName] = [x509.DNSName(cn)]
        for h in hosts:
            try:
                sans.append(x509.IPAddress(ipaddress.ip_address(h)))
            except ValueError:
                sans.append(x509.DNSName(h))
        ca_ski = self.cert.extensions.get_extension_for_class(x509.SubjectKeyIdentifier).value
        cert = (x509.CertificateBuilder().subject_name(_name(cn)).issuer_name(self.cert.subject)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=_VALID_DAYS))
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.KeyUsage(digital_signature=True, key_encipherment=False, key_cert_sign=False,
                                             crl_sign=False, content_commitment=False, data_encipherment=False,
                                             key_agreement=True, encipher_only=False, decipher_only=False),
                               critical=True)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                .add_extension(x509.SubjectAlternativeName(sans), critical=False)
                .add_extension(x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ca_ski), critical=False)
                .sign(self.key, hashes.SHA256()))
        return cert, key

    def write_pair(self, certs_dir: Path, file_stem: str, cn: str, hosts: tuple[str, ...] = ()) -> CertPair:
        """Issue a certificate for ``cn`` and write it as ``<file_stem>.pem`` / ``.key`` (never overwriting)."""
        cert, key = self.issue(cn, hosts)
        p = pair(certs_dir, file_stem)
        try:
            _write_key(p.key, key)
            _write_cert(p.cert, cert)
        except FileExistsError as exc:
            raise CertificateError(f"{exc.filename}: exists; not overwritten") from None
        return p


def init_certificates(certs_dir: str | os.PathLike[str], robot_id: str,
                      router_hosts: tuple[str, ...] = ()) -> dict[str, CertPair]:
    """Create ``certs_dir`` with a new CA and one certificate per role (:data:`ROLES`).

    ``certs_dir`` must not exist or be empty (nothing is overwritten). Returns the role files.
    """
    if not _ROBOT_RE.match(robot_id):
        raise CertificateError(f"robot id {robot_id!r}: letters, digits, '_' and '-' only")
    d = Path(certs_dir)
    if d.exists() and (not d.is_dir() or any(d.iterdir())):
        raise CertificateError(f"{d}: exists and is not an empty directory; not overwritten")
    d.mkdir(parents=True, exist_ok=True, mode=0o700)
    ca = CertificateAuthority.create(robot_id)
    try:
        _write_key(d / "ca.key", ca.key)
        _write_cert(d / "ca.pem", ca.cert)
    except FileExistsError as exc:
        raise CertificateError(f"{exc.filename}: exists; not overwritten") from None
    out: dict[str, CertPair] = {}
    for role in ROLES:
        hosts = ("127.0.0.1", "localhost", *router_hosts) if role == "router" else ()
        out[role] = ca.write_pair(d, role, common_name(role, robot_id), hosts)
    return out


def subject_of(cert_file: str | os.PathLike[str]) -> str:
    """The common name of a PEM certificate file."""
    try:
        cert = x509.load_pem_x509_certificate(Path(cert_file).read_bytes())
    except (OSError, ValueError) as exc:
        raise CertificateError(f"{cert_file}: not a PEM certificate: {exc}") from None
    cns = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    if not cns:
        raise CertificateError(f"{cert_file}: the certificate has no common name")
    return str(cns[0].value)

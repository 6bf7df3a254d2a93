"""The link's private PKI: one CA, a ground certificate and one onboard certificate per drone.

Created by ``agentic-diffusion keys init --out DIR`` (:func:`init_keys`); the same code makes the tests' "other
CA" and "wrong role" certificates. The role is in the common name, which zenoh's access control matches:

    ad-ground                 the ground station (server, dashboard, ground processes)
    ad-onboard-<drone_id>     the onboard node of one drone
    ad-router                 the zenoh router of a fleet (``agentic-diffusion router``, docs/link.md)

Files (PEM; private keys are ECDSA P-256, PKCS#8, mode 0600; the folder is 0700)::

    DIR/ca.pem  DIR/ca.key                         the CA (keep ca.key offline once the certificates exist)
    DIR/ground.pem  DIR/ground.key
    DIR/onboard-<drone_id>.pem  DIR/onboard-<drone_id>.key
    DIR/router.pem  DIR/router.key
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import stat
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from drone_link.wire.keys import check_drone_id

GROUND_CN = "ad-ground"
ONBOARD_CN_PREFIX = "ad-onboard-"
ROUTER_CN = "ad-router"
CA_CN = "ad-link-ca"
KEYS_INIT_HINT = "create them with `agentic-diffusion keys init --out DIR` (see docs/link.md, 'Securing the link')"
DEFAULT_DAYS = 825


class CertificateError(ValueError):
    """A certificate or key file that cannot be used (missing, unreadable, expired, wrong CA, wrong role)."""


def onboard_cn(drone_id: str) -> str:
    return ONBOARD_CN_PREFIX + check_drone_id(drone_id)


def role_cn(role: str, drone_id: str | None = None) -> str:
    """The common name of ``role`` ('ground', 'onboard' or 'router'; onboard needs the drone id)."""
    if role == "ground":
        return GROUND_CN
    if role == "router":
        return ROUTER_CN
    if role == "onboard":
        if not drone_id:
            raise CertificateError("an onboard certificate needs the drone id (e.g. --drone-id sim0)")
        return onboard_cn(drone_id)
    raise CertificateError(f"unknown role {role!r}; use 'ground', 'onboard' or 'router'")


@dataclass(frozen=True)
class Identity:
    """Paths of one side's certificate, its key and the CA that signs both sides."""

    ca: Path
    cert: Path
    key: Path

    @classmethod
    def in_dir(cls, folder: Path, role: str, drone_id: str | None = None) -> "Identity":
        """The files ``keys init`` wrote for ``role`` in ``folder``."""
        folder = Path(folder)
        stem = role if role in ("ground", "router") else f"onboard-{check_drone_id(drone_id or '')}"
        return cls(ca=folder / "ca.pem", cert=folder / f"{stem}.pem", key=folder / f"{stem}.key")


# ---- creation ------------------------------------------------------------------------------------------------------

def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "AgenticDiffusion"),
                      x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _new_key() -> ec.EllipticCurvePrivateKey:
    return ec.generate_private_key(ec.SECP256R1())


def make_ca(cn: str = CA_CN, days: int = DEFAULT_DAYS) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    key = _new_key()
    now = dt.datetime.now(dt.timezone.utc)
    cert = (x509.CertificateBuilder().subject_name(_name(cn)).issuer_name(_name(cn)).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    return key, cert


def make_leaf(ca_key, ca_cert: x509.Certificate, cn: str, *, days: int = DEFAULT_DAYS,
              sans: list[str] | None = None, not_before: dt.datetime | None = None
              ) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    """A certificate for ``cn`` signed by the CA, usable as TLS server and client (each side may listen or
    connect). ``sans``: extra DNS names / IP addresses; the CN, localhost and 127.0.0.1 are always in."""
    key = _new_key()
    start = not_before or dt.datetime.now(dt.timezone.utc) - dt.timedelta(minutes=5)
    alt: list[x509.GeneralName] = [x509.DNSName(cn), x509.DNSName("localhost"),
                                   x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
    for s in sans or []:
        try:
            alt.append(x509.IPAddress(ipaddress.ip_address(s)))
        except ValueError:
            alt.append(x509.DNSName(s))
    cert = (x509.CertificateBuilder().subject_name(_name(cn)).issuer_name(ca_cert.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(start).not_valid_after(start + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=False, crl_sign=False,
                                         content_commitment=False, key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .add_extension(x509.SubjectAlternativeName(alt), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256()))
    return key, cert


def _write(path: Path, data: bytes, mode: int) -> None:
    """Create ``path`` with ``mode`` from the start (a key is never readable by others, not even briefly)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    try:
        os.fchmod(fd, mode)
        os.write(fd, data)
    finally:
        os.close(fd)


def write_pair(folder: Path, stem: str, key, cert: x509.Certificate) -> tuple[Path, Path]:
    """Write ``stem.pem`` (0644) and ``stem.key`` (0600) into ``folder``; returns (cert path, key path)."""
    key_pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                serialization.NoEncryption())
    _write(folder / f"{stem}.key", key_pem, 0o600)
    _write(folder / f"{stem}.pem", cert.public_bytes(serialization.Encoding.PEM), 0o644)
    return folder / f"{stem}.pem", folder / f"{stem}.key"


def _safe_dir(folder: Path) -> Path:
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    os.chmod(folder, 0o700)
    return folder


def init_keys(folder: Path, drone_ids: list[str], *, days: int = DEFAULT_DAYS, sans: list[str] | None = None,
              force: bool = False) -> dict[str, Path]:
    """A new CA, a ground certificate, one onboard certificate per drone id and a router certificate (a fleet's
    zenoh router, ``ad-router``) in ``folder``.

    Refuses to overwrite an existing CA unless ``force`` (a new CA invalidates every certificate in the field).
    Returns {label: path} of what was written."""
    folder = _safe_dir(folder)
    if (folder / "ca.pem").exists() and not force:
        raise CertificateError(f"{folder / 'ca.pem'} exists; pass --force to replace the CA and every certificate")
    ca_key, ca_cert = make_ca(days=days)
    written = dict(zip(("ca", "ca_key"), write_pair(folder, "ca", ca_key, ca_cert)))
    g_key, g_cert = make_leaf(ca_key, ca_cert, GROUND_CN, days=days, sans=sans)
    written.update(zip(("ground", "ground_key"), write_pair(folder, "ground", g_key, g_cert)))
    for d in drone_ids:
        o_key, o_cert = make_leaf(ca_key, ca_cert, onboard_cn(d), days=days, sans=sans)
        written.update(zip((f"onboard-{d}", f"onboard-{d}_key"), write_pair(folder, f"onboard-{d}", o_key, o_cert)))
    r_key, r_cert = make_leaf(ca_key, ca_cert, ROUTER_CN, days=days, sans=sans)
    written.update(zip(("router", "router_key"), write_pair(folder, "router", r_key, r_cert)))
    return written


# ---- checks before zenoh sees the files ------------------------------------------------------------------------------

def _load_cert(path: Path, what: str) -> x509.Certificate:
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise CertificateError(f"cannot read the {what} {path}: {e.strerror or e}; {KEYS_INIT_HINT}") from None
    try:
        return x509.load_pem_x509_certificate(data)
    except ValueError as e:
        raise CertificateError(f"the {what} {path} is not a PEM certificate ({e})") from None


def _load_key(path: Path):
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise CertificateError(f"cannot read the private key {path}: {e.strerror or e}; {KEYS_INIT_HINT}") from None
    try:
        return serialization.load_pem_private_key(data, password=None)
    except (ValueError, TypeError) as e:
        raise CertificateError(f"the private key {path} is not an unencrypted PEM key ({e})") from None


def common_name(cert: x509.Certificate) -> str:
    attrs = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(attrs[0].value) if attrs else ""


def check_identity(ident: Identity, expected_cn: str, *, now: dt.datetime | None = None) -> x509.Certificate:
    """Fail with a clear :class:`CertificateError` unless ``ident`` is usable as ``expected_cn``: files readable,
    certificate in its validity period and signed by the CA, key matching it, key file not readable by others."""
    now = now or dt.datetime.now(dt.timezone.utc)
    ca = _load_cert(ident.ca, "CA certificate")
    cert = _load_cert(ident.cert, "certificate")
    key = _load_key(ident.key)
    for c, p in ((ca, ident.ca), (cert, ident.cert)):
        if not (c.not_valid_before_utc <= now <= c.not_valid_after_utc):
            raise CertificateError(f"{p} is valid only from {c.not_valid_before_utc:%Y-%m-%d} to "
                                   f"{c.not_valid_after_utc:%Y-%m-%d}; renew it ({KEYS_INIT_HINT})")
    try:
        cert.verify_directly_issued_by(ca)
    except Exception as e:  # noqa: BLE001 - InvalidSignature, ValueError, TypeError: all mean "not this CA"
        raise CertificateError(f"{ident.cert} is not signed by the CA {ident.ca} ({type(e).__name__})") from None
    if key.public_key().public_numbers() != cert.public_key().public_numbers():
        raise CertificateError(f"the private key {ident.key} does not belong to {ident.cert}")
    cn = common_name(cert)
    if cn != expected_cn:
        raise CertificateError(f"{ident.cert} is for {cn!r}, but this side is {expected_cn!r}; use the "
                               "certificate made for this role")
    if os.stat(ident.key).st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise CertificateError(f"the private key {ident.key} is readable by other users; chmod 600 it")
    return cert

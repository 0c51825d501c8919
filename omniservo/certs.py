"""The certificates of an authenticated bus: a run's own certificate authority and one certificate per host.

``omniservo bus certs --out DIR --hosts robot,station`` writes::

    DIR/ca.crt            the run's CA certificate (every host needs it: it is what a peer is checked against)
    DIR/ca.key            the CA's private key (0600; keep it off the robot: only `bus certs` needs it)
    DIR/<host>.crt        the host's certificate, signed by the CA (server and client use: mutual TLS)
    DIR/<host>.key        the host's private key (0600; that host only)

Keys are ECDSA P-256 (PKCS#8 PEM, unencrypted: a robot starts unattended). A host certificate names the
host (DNS name) and every address the launch file gives it (IP or DNS names), so a peer that dials the
host's address can check that it reached that host (zenoh's ``verify_name_on_connect``).

:func:`check_host_files` is what a bus session runs before it opens: the three files exist and read, the
key is not readable by others, the key belongs to the certificate, the certificate is signed by the CA and
is valid now (not expired, not yet valid). Each failure is a :class:`CertError` naming the file. Only
paths are ever passed around or printed: no key or certificate bytes reach a log.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import re
import stat
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

_HOST = re.compile(r"^[A-Za-z0-9]([A-Za-z0-9_-]{0,62})$")
DAYS = 365  #: default validity of the certificates
MAX_FILE = 64 * 1024  #: bytes; a certificate or key file is a few hundred bytes


class CertError(ValueError):
    """A certificate or key is missing, unreadable, expired, from another CA, or too open; names the file."""


@dataclass(frozen=True)
class TlsFiles:
    """The three files a host's bus session needs: the run's CA, the host's certificate and key."""

    ca: Path
    cert: Path
    key: Path

    @classmethod
    def in_dir(cls, folder: str | os.PathLike[str], host: str) -> TlsFiles:
        """``DIR/ca.crt``, ``DIR/<host>.crt``, ``DIR/<host>.key`` (as written by :func:`make_certs`)."""
        d = Path(folder)
        return cls(d / "ca.crt", d / f"{host}.crt", d / f"{host}.key")


def check_host_name(name: str) -> str:
    if not _HOST.match(name):
        raise CertError(f"host name {name!r}: expected 1-63 letters, digits, '_' or '-', starting with "
                        "a letter or digit")
    return name


def _utc(t: dt.datetime) -> dt.datetime:
    return t if t.tzinfo else t.replace(tzinfo=dt.UTC)


def _key():
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to a new file readable by its owner only (0600 from its creation, not chmod after)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC
    fd = os.open(path, flags, 0o600)
    try:
        os.fchmod(fd, 0o600)  # an existing file keeps its old mode through O_CREAT
        os.write(fd, data)
    finally:
        os.close(fd)


def _pem_key(key) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )


def _pem_cert(cert) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return cert.public_bytes(serialization.Encoding.PEM)


def make_ca(name: str = "omniservo run CA", *, not_before: dt.datetime | None = None,
            not_after: dt.datetime | None = None, days: int = DAYS):
    """(private key, self-signed CA certificate)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import NameOID

    now = dt.datetime.now(dt.UTC)
    nb = _utc(not_before) if not_before else now - dt.timedelta(minutes=5)
    na = _utc(not_after) if not_after else now + dt.timedelta(days=days)
    key = _key()
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(nb)
        .not_valid_after(na)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True, content_commitment=False,
                          key_encipherment=False, data_encipherment=False, key_agreement=False,
                          encipher_only=False, decipher_only=False),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    return key, cert


def make_host_cert(ca_key, ca_cert, host: str, addresses: Iterable[str] = (), *,
                   not_before: dt.datetime | None = None, not_after: dt.datetime | None = None,
                   days: int = DAYS):
    """(private key, certificate) for ``host``, signed by the CA; its names: the host name and
    ``addresses`` (IP addresses as IP names, anything else as DNS names). Usable as a TLS server and as a
    client (mutual TLS)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    check_host_name(host)
    now = dt.datetime.now(dt.UTC)
    nb = _utc(not_before) if not_before else now - dt.timedelta(minutes=5)
    na = _utc(not_after) if not_after else now + dt.timedelta(days=days)
    names: list[x509.GeneralName] = [x509.DNSName(host)]
    for a in addresses:
        try:
            gn: x509.GeneralName = x509.IPAddress(ipaddress.ip_address(a))
        except ValueError:
            gn = x509.DNSName(a)
        if gn not in names:
            names.append(gn)
    key = _key()
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, host)]))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(nb)
        .not_valid_after(na)
        .add_extension(x509.SubjectAlternativeName(names), critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(digital_signature=True, key_cert_sign=False, crl_sign=False,
                          content_commitment=False, key_encipherment=False, data_encipherment=False,
                          key_agreement=False, encipher_only=False, decipher_only=False),
            critical=True,
        )
        .add_extension(
            x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
            critical=False,
        )
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False
        )
        .sign(ca_key, hashes.SHA256())
    )
    return key, cert


def write_pair(folder: Path, stem: str, key, cert) -> tuple[Path, Path]:
    """``folder/stem.crt`` (0644) and ``folder/stem.key`` (0600)."""
    crt, k = folder / f"{stem}.crt", folder / f"{stem}.key"
    _write_private(k, _pem_key(key))
    crt.write_bytes(_pem_cert(cert))
    os.chmod(crt, 0o644)
    return crt, k


def make_certs(out: str | os.PathLike[str], hosts: Sequence[tuple[str, Sequence[str]]], *,
               days: int = DAYS, force: bool = False) -> list[Path]:
    """A new CA in ``out`` and a certificate for each ``(host, addresses)``; returns the files written.

    An existing ``out/ca.key`` is kept and used (new hosts join the same run CA) unless ``force``; a host
    whose files exist is refused unless ``force`` (its old key would stop working)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    d = Path(out)
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    names = [check_host_name(h) for h, _ in hosts]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise CertError(f"--hosts names {', '.join(dup)} twice")
    if "ca" in names:
        raise CertError("host name 'ca' is taken by the CA's own files (ca.crt, ca.key)")
    written: list[Path] = []
    ca_crt, ca_key_p = d / "ca.crt", d / "ca.key"
    if ca_key_p.exists() and ca_crt.exists() and not force:
        ca_key = serialization.load_pem_private_key(_read(ca_key_p), password=None)
        ca_cert = x509.load_pem_x509_certificate(_read(ca_crt))
    else:
        ca_key, ca_cert = make_ca(days=days)
        written += write_pair(d, "ca", ca_key, ca_cert)
    for host, addrs in hosts:
        if not force and ((d / f"{host}.crt").exists() or (d / f"{host}.key").exists()):
            raise CertError(f"{d / (host + '.crt')}: exists; give --force to make host {host!r} a new key")
        key, cert = make_host_cert(ca_key, ca_cert, host, addrs, days=days)
        written += write_pair(d, host, key, cert)
    return written


def _read(path: Path) -> bytes:
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_FILE + 1)
    except FileNotFoundError:
        raise CertError(f"{path}: no such file (make the run's certificates with `omniservo bus certs`)"
                        ) from None
    except OSError as e:
        raise CertError(f"{path}: cannot read: {e.strerror}") from e
    if len(data) > MAX_FILE:
        raise CertError(f"{path}: larger than {MAX_FILE} bytes; not a PEM certificate or key")
    return data


def _load_cert(path: Path):
    from cryptography import x509

    try:
        return x509.load_pem_x509_certificate(_read(path))
    except ValueError as e:
        raise CertError(f"{path}: not a PEM certificate ({e})") from None


def cert_names(cert) -> list[str]:
    """The DNS and IP names of a certificate, as text."""
    from cryptography import x509

    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return []
    return [str(v) for v in san.get_values_for_type(x509.DNSName)] + [
        str(v) for v in san.get_values_for_type(x509.IPAddress)
    ]


def check_host_files(files: TlsFiles, now: dt.datetime | None = None, names: Iterable[str] = ()) -> None:
    """Raise :class:`CertError` (naming the file) unless ``files`` make a usable host identity now: the CA
    and host certificates read and are valid at ``now``, the host certificate is signed by the CA, the key
    reads, is readable by its owner only, and belongs to the certificate; and the certificate names every
    one of ``names`` (the host's addresses in the launch file)."""
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric import ec

    t = _utc(now) if now else dt.datetime.now(dt.UTC)
    ca = _load_cert(files.ca)
    cert = _load_cert(files.cert)
    for path, c in ((files.ca, ca), (files.cert, cert)):
        nb, na = c.not_valid_before_utc, c.not_valid_after_utc
        if t > na:
            raise CertError(f"{path}: certificate expired on {na:%Y-%m-%d %H:%M} UTC; make new ones with "
                            "`omniservo bus certs`")
        if t < nb:
            raise CertError(f"{path}: certificate not valid before {nb:%Y-%m-%d %H:%M} UTC (is this "
                            "machine's clock right?)")
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError) as e:
        raise CertError(f"{files.cert}: not signed by the run's CA {files.ca} ({e})") from None
    except Exception as e:  # InvalidSignature carries no text
        raise CertError(f"{files.cert}: not signed by the run's CA {files.ca} ({type(e).__name__})") from None
    try:
        mode = os.stat(files.key).st_mode
    except FileNotFoundError:
        raise CertError(f"{files.key}: no such file (make the run's certificates with `omniservo bus certs`)"
                        ) from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise CertError(f"{files.key}: private key readable by others (mode {stat.S_IMODE(mode):04o}); "
                        f"chmod 600 {files.key}")
    try:
        key = serialization.load_pem_private_key(_read(files.key), password=None)
    except (ValueError, TypeError) as e:
        raise CertError(f"{files.key}: not an unencrypted PEM private key ({e})") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey) and not hasattr(key, "public_key"):
        raise CertError(f"{files.key}: not a private key")
    pub = lambda k: k.public_bytes(serialization.Encoding.DER,  # noqa: E731
                                   serialization.PublicFormat.SubjectPublicKeyInfo)
    if pub(key.public_key()) != pub(cert.public_key()):
        raise CertError(f"{files.key}: not the key of {files.cert}")
    have = {n.lower() for n in cert_names(cert)}
    for n in names:
        if str(n).lower() not in have:
            named = ", ".join(sorted(have)) or "nothing"
            raise CertError(f"{files.cert}: does not name {n} (it names {named}); make it with "
                            "`omniservo bus certs --config LAUNCH` so it carries the host's addresses")

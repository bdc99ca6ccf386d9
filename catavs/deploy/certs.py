"""Certificates of a deployment's link: one certificate authority, one certificate per host.

:func:`make_certs` (``catavs certs make``) writes, in one directory::

    ca.pem  ca.key             the authority (keep ca.key off the robot)
    <host>.pem  <host>.key     per host: CN = host name, SAN = its IP address and name

Keys are ECDSA P-256; certificates are X.509 v3 signed by the CA with SHA-256, valid ``days``.
The routers use them for mutual TLS (each side checks that the other's certificate is signed by
the CA); the access-control rules name the hosts by certificate common name.
:func:`check_certs` says what is wrong with a directory: a missing file, a certificate expired or
not yet valid, not signed by the CA, issued to another name, or not matching its key.
Uses the ``cryptography`` library (no OpenSSL command line needed).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from catavs.errors import CatavsError

__all__ = ["check_certs", "make_certs", "write_private"]


def user_cert_dir(manifest_name: str) -> Path:
    """The per-user folder of a deployment's secrets: ``$XDG_CONFIG_HOME/catavs/certs/<name>``
    (default ``~/.config/catavs/certs/<name>``), outside any source tree."""
    root = Path(os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config")
    return root / "catavs" / "certs" / manifest_name


def cert_dir(m, base_dir: str | Path) -> Path:
    """Where manifest ``m``'s certificates and passwords are: ``link.certs`` (absolute, ``~``, or
    relative to the manifest's folder ``base_dir``) when that folder exists or is absolute, else
    :func:`user_cert_dir` (where ``catavs certs make`` writes by default)."""
    given = Path(m.link.certs).expanduser()
    if given.is_absolute():
        return given
    local = Path(base_dir) / given
    return local if local.exists() else user_cert_dir(m.name)


def git_work_tree(path: str | Path) -> Path | None:
    """The top of the git work tree ``path`` is in (its nearest existing ancestor's), or None."""
    p = Path(path).expanduser().resolve()
    while not p.exists():
        p = p.parent
    for d in (p, *p.parents):
        if (d / ".git").exists():
            return d
    return None


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "catavs"),
                      x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def write_private(path: Path, data: bytes | str) -> None:
    """Write ``data`` to ``path`` readable by its owner only (mode 600 from the start)."""
    data = data.encode("utf-8") if isinstance(data, str) else data
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)  # an existing file keeps its mode through O_CREAT


def _write_key(path: Path, key) -> None:
    write_private(path, key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                          serialization.NoEncryption()))


def make_certs(out_dir: str | Path, hosts: dict[str, str], days: int = 365,
               now: dt.datetime | None = None) -> list[Path]:
    """Write a CA and one certificate per host (``hosts``: name -> IPv4 or IPv6 address, or host
    name: the certificate names it as an IP address or a DNS name) into
    ``out_dir``; returns the files written. ``now`` (UTC) backdates or postdates validity (tests)."""
    if days < 1:
        raise CatavsError(f"certificates: days must be >= 1, got {days}")
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise CatavsError(f"certificates: cannot create {out} ({err.strerror})") from None
    start = (now or dt.datetime.now(dt.timezone.utc)) - dt.timedelta(minutes=5)
    end = start + dt.timedelta(days=days)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (x509.CertificateBuilder().subject_name(_name("catavs-ca")).issuer_name(_name("catavs-ca"))
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(start).not_valid_after(end)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                       content_commitment=False, key_encipherment=False, data_encipherment=False,
                                       key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    written = [out / "ca.pem", out / "ca.key"]
    written[0].write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    _write_key(written[1], ca_key)
    for host, address in hosts.items():
        try:
            names = [x509.DNSName(host), _address_name(address)]
        except ValueError:
            raise CatavsError(f"certificates: host {host}: {address!r} is not an IP address or host name") from None
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder().subject_name(_name(host)).issuer_name(ca.subject)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(start).not_valid_after(end)
                .add_extension(x509.SubjectAlternativeName(list(dict.fromkeys(names))), critical=False)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.ExtendedKeyUsage([x509.oid.ExtendedKeyUsageOID.SERVER_AUTH,
                                                      x509.oid.ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                .sign(ca_key, hashes.SHA256()))
        (out / f"{host}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        _write_key(out / f"{host}.key", key)
        written += [out / f"{host}.pem", out / f"{host}.key"]
    return written


def _address_name(address: str) -> x509.GeneralName:
    """The subject alternative name of a host's address: an IP address (v4 or v6) or a DNS name."""
    try:
        return x509.IPAddress(ipaddress.ip_address(address))
    except ValueError:
        from catavs.runtime.config import endpoint_of

        try:
            endpoint_of("tcp", address, 1)
        except CatavsError:
            raise ValueError(address) from None
        return x509.DNSName(address.lower())


def _load_cert(path: Path) -> x509.Certificate:
    try:
        return x509.load_pem_x509_certificate(path.read_bytes())
    except ValueError:
        raise CatavsError(f"{path}: not a PEM certificate") from None


def check_certs(cert_dir: str | Path, hosts: dict[str, str], now: dt.datetime | None = None) -> list[str]:
    """Problems with the certificates of ``hosts`` in ``cert_dir`` (empty: all good), one
    sentence each."""
    d = Path(cert_dir)
    now = now or dt.datetime.now(dt.timezone.utc)
    problems: list[str] = []
    ca_path = d / "ca.pem"
    if not ca_path.is_file():
        return [f"{ca_path}: missing (make them with: catavs certs make MANIFEST)"]
    try:
        ca = _load_cert(ca_path)
    except CatavsError as err:
        return [str(err)]
    problems += _validity(ca_path, ca, now)
    for host, address in hosts.items():
        cert_path, key_path = d / f"{host}.pem", d / f"{host}.key"
        missing = [str(p) for p in (cert_path, key_path) if not p.is_file()]
        if missing:
            problems.append(f"host {host}: missing {', '.join(missing)} (make them with: catavs certs make MANIFEST)")
            continue
        try:
            cert = _load_cert(cert_path)
        except CatavsError as err:
            problems.append(str(err))
            continue
        problems += _validity(cert_path, cert, now)
        try:
            cert.verify_directly_issued_by(ca)
        except (ValueError, TypeError, InvalidSignature):
            problems.append(f"{cert_path}: not signed by the deployment's CA ({ca_path})")
        cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
        if not cn or cn[0].value != host:
            problems.append(f"{cert_path}: issued to {cn[0].value if cn else '(no name)'!r}, not to host {host!r}")
        try:
            san = list(cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value)
        except x509.ExtensionNotFound:
            san = []
        try:
            wanted = _address_name(address)
        except ValueError:
            wanted = None
        if wanted not in san:
            problems.append(f"{cert_path}: does not name the host's address {address} (remake the certificates)")
        if key_path.stat().st_mode & 0o077:
            problems.append(f"{key_path}: readable by others (chmod 600 {key_path})")
        try:
            key = serialization.load_pem_private_key(key_path.read_bytes(), password=None)
        except (ValueError, TypeError):
            problems.append(f"{key_path}: not an unencrypted PEM private key")
            continue
        if key.public_key().public_bytes(serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo) \
                != cert.public_key().public_bytes(serialization.Encoding.DER,
                                                  serialization.PublicFormat.SubjectPublicKeyInfo):
            problems.append(f"{key_path}: does not match {cert_path}")
    return problems


def _validity(path: Path, cert: x509.Certificate, now: dt.datetime) -> list[str]:
    if now > cert.not_valid_after_utc:
        return [f"{path}: expired on {cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC"]
    if now < cert.not_valid_before_utc:
        return [f"{path}: not valid before {cert.not_valid_before_utc:%Y-%m-%d %H:%M} UTC"]
    return []

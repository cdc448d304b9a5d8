"""Optional TLS for the HUD: a self-signed certificate (``carctl cert``) and the server's
SSL context.

Phones allow wake-lock and the gamepad API only in secure contexts, and the car has no
internet to get a public certificate, so carctl makes its own: an ECDSA P-256 key (fast on
the Jetson, accepted by every phone browser) and a certificate naming localhost,
127.0.0.1 and whatever names or addresses the car is reached by. The key is written with
mode 0600 and never replaces an existing file unless asked to.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import re
import ssl
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from carctl.config import Config, load_config
from carctl.errors import ConfigError, UsageError
from carctl.files import write_atomically

CERT_NAME = "hud-cert.pem"
KEY_NAME = "hud-key.pem"
DEFAULT_HOSTS = ("localhost", "127.0.0.1")
LABEL = r"[a-z0-9]([a-z0-9-]{0,61}[a-z0-9])?"
HOSTNAME = re.compile(rf"(?=.{{1,253}}$){LABEL}(\.{LABEL})*")
DEFAULT_DAYS = 825  # the longest validity iOS accepts for a user-trusted certificate


@dataclass(frozen=True)
class CertFiles:
    cert: Path
    key: Path
    names: tuple[str, ...]


def _san(name: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(name))
    except ValueError:
        return x509.DNSName(name)


def subject_names(hosts: list[str]) -> tuple[str, ...]:
    """localhost, 127.0.0.1 and ``hosts`` (names or addresses), each checked, no duplicates."""
    out: list[str] = []
    for raw in (*DEFAULT_HOSTS, *hosts):
        name = raw.strip().strip("[]").lower().rstrip(".")
        try:
            name = str(ipaddress.ip_address(name))
        except ValueError:
            if not HOSTNAME.fullmatch(name):
                raise UsageError("--host", raw, "expected a host name or an IP address") from None
        if name not in out:
            out.append(name)
    return tuple(out)


def make_certificate(names: tuple[str, ...], days: int = DEFAULT_DAYS) -> tuple[bytes, bytes]:
    """A fresh key and a self-signed certificate for ``names``: (certificate PEM, key PEM)."""
    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name(
        [
            x509.NameAttribute(NameOID.COMMON_NAME, f"carctl HUD {names[-1]}"[:64]),
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "carctl"),
        ]
    )
    now = dt.datetime.now(dt.UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))  # a car clock a little behind
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.SubjectAlternativeName([_san(n) for n in names]), critical=False)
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
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    key_pem = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    return cert.public_bytes(serialization.Encoding.PEM), key_pem


def write_certificate(
    out_dir: Path, hosts: list[str], *, force: bool = False, days: int = DEFAULT_DAYS
) -> CertFiles:
    """Create the key and certificate in ``out_dir``; refuses to overwrite without ``force``."""
    if not 1 <= days <= 3650:
        raise UsageError("--days", str(days), "must be 1-3650")
    names = subject_names(hosts)
    cert_path, key_path = out_dir / CERT_NAME, out_dir / KEY_NAME
    if not force:
        for path in (cert_path, key_path):
            if path.exists():
                raise UsageError("--out", str(path), "exists; pass --force to replace it")
    try:
        out_dir.mkdir(parents=True, exist_ok=True, mode=0o700)
    except OSError as exc:
        raise UsageError("--out", str(out_dir), f"cannot create: {exc.strerror or exc}") from None
    cert_pem, key_pem = make_certificate(names, days)
    write_atomically(key_path, key_pem, 0o600)  # never readable by others, not for a moment
    write_atomically(cert_path, cert_pem, 0o644)
    return CertFiles(cert_path, key_path, names)


def _check_readable(path: Path, key: str, what: str) -> None:
    try:
        with path.open("rb") as fh:
            fh.read(1)
    except FileNotFoundError:
        raise ConfigError(
            "config", key, f"{what} {path} does not exist (create it with `carctl cert`)"
        ) from None
    except IsADirectoryError:
        raise ConfigError("config", key, f"{what} {path} is a folder, not a PEM file") from None
    except OSError as exc:
        raise ConfigError(
            "config", key, f"{what} {path} cannot be read: {exc.strerror or exc}"
        ) from None


def server_context(config: Config) -> ssl.SSLContext | None:
    """The HUD's SSL context from ``[web] tls_cert``/``tls_key``; None serves plain http."""
    files = config.web.resolved_tls(config.paths)
    if files is None:
        return None
    cert, key = files
    _check_readable(cert, "web.tls_cert", "certificate")
    _check_readable(key, "web.tls_key", "key")
    context = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
    context.minimum_version = ssl.TLSVersion.TLSv1_2
    try:
        context.load_cert_chain(cert, key)
    except ssl.SSLError as exc:
        raise ConfigError(
            "config",
            "web.tls_cert",
            f"{cert} and {key} are not a PEM certificate and its key: {exc.reason or exc}",
        ) from None
    return context


def cmd_cert(
    config_path: Path | None,
    out_dir: Path | None,
    hosts: list[str],
    *,
    force: bool = False,
    days: int = DEFAULT_DAYS,
) -> int:
    """``carctl cert``: write the files and say how to switch the HUD to https."""
    config = load_config(config_path)
    folder = out_dir if out_dir is not None else config.paths.resolved_data_dir() / "tls"
    files = write_certificate(folder.expanduser(), hosts, force=force, days=days)
    print(f"certificate: {files.cert} (for {', '.join(files.names)}, {days} days)")
    print(f"key:         {files.key} (mode 0600)")
    print("To serve the HUD over https, set in the configuration:")
    print(f'  [web]\n  tls_cert = "{files.cert.resolve()}"\n  tls_key = "{files.key.resolve()}"')
    print("A phone warns once about the self-signed certificate; install it to trust it.")
    return 0

"""Make a team's Zenoh keys: a CA, the router's and every vehicle's certificate, passwords.

::

    python tools/make_keys.py MISSION --out DIR [--router-ip IP ...] [--router-name NAME ...]
                              [--source ID ...] [--days N]

Writes into ``DIR`` (files holding secrets are mode 0600):

- ``ca.pem``, ``ca.key``: the team's certificate authority (keep ``ca.key`` off the vehicles:
  it only signs; every node gets ``ca.pem``);
- ``router.pem``, ``router.key``: the ground station's certificate (common name ``router``,
  subject alternative names: every ``--router-ip`` and ``--router-name``, default
  ``127.0.0.1`` and ``localhost``; a client checks the name it dialled against them);
- ``<id>.pem``, ``<id>.key``, ``<id>.pw`` for every vehicle of the mission and every
  ``--source`` (default ``sensor``, the pop-up sensor service): a client certificate whose
  common name is the id (the router's access control names vehicles by it) and a random
  password for the user of the same name;
- ``users.txt``: the router's ``user:password`` dictionary (``--zenoh-auth-dictionary``).

Certificates are EC P-256, keys PKCS#8 PEM, valid ``--days`` (default 30), made with the
``cryptography`` package. The same with the openssl CLI is in ``docs/deployment.md``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import os
import secrets
import sys
from collections.abc import Sequence
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

__all__ = ["main", "make_keys"]


def _key() -> ec.EllipticCurvePrivateKey:
    return ec.generate_private_key(ec.SECP256R1())


def _write(path: Path, data: bytes, *, secret: bool) -> None:
    path.write_bytes(data)
    os.chmod(path, 0o600 if secret else 0o644)


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    pem = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    _write(path, pem, secret=True)


def _write_cert(path: Path, cert: x509.Certificate) -> None:
    _write(path, cert.public_bytes(serialization.Encoding.PEM), secret=False)


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _builder(subject: str, issuer: x509.Name, key: ec.EllipticCurvePrivateKey, days: int
             ) -> x509.CertificateBuilder:
    now = dt.datetime.now(dt.UTC)
    return (
        x509.CertificateBuilder()
        .subject_name(_name(subject))
        .issuer_name(issuer)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
    )


def make_ca(out: Path, *, days: int = 30, name: str = "coop-strike team CA"
            ) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    """A self-signed CA in ``out/ca.pem`` and ``out/ca.key``."""
    key = _key()
    cert = (
        _builder(name, _name(name), key, days)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True, content_commitment=False, key_encipherment=False,
                data_encipherment=False, key_agreement=False, key_cert_sign=True,
                crl_sign=True, encipher_only=False, decipher_only=False,
            ),
            critical=True,
        )
        .sign(key, hashes.SHA256())
    )
    _write_cert(out / "ca.pem", cert)
    _write_key(out / "ca.key", key)
    return cert, key


def make_leaf(
    out: Path,
    common_name: str,
    ca: tuple[x509.Certificate, ec.EllipticCurvePrivateKey],
    *,
    dns: Sequence[str] = (),
    ips: Sequence[str] = (),
    days: int = 30,
) -> None:
    """``out/<common_name>.pem`` and ``.key``, signed by ``ca``, usable as server and client."""
    ca_cert, ca_key = ca
    key = _key()
    names: list[x509.GeneralName] = [x509.DNSName(d) for d in (*dns, common_name)]
    names += [x509.IPAddress(ipaddress.ip_address(ip)) for ip in ips]
    cert = (
        _builder(common_name, ca_cert.subject, key, days)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.SubjectAlternativeName(names), critical=False)
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
            ),
            critical=False,
        )
        .sign(ca_key, hashes.SHA256())
    )
    _write_cert(out / f"{common_name}.pem", cert)
    _write_key(out / f"{common_name}.key", key)


def make_keys(
    out: Path,
    clients: Sequence[str],
    *,
    router_ips: Sequence[str] = ("127.0.0.1",),
    router_names: Sequence[str] = ("localhost",),
    days: int = 30,
) -> Path:
    """Every file of the module docstring for ``clients`` (vehicles and sources); ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    ca = make_ca(out, days=days)
    make_leaf(out, "router", ca, dns=router_names, ips=router_ips, days=days)
    users = []
    for cid in clients:
        if cid in ("ca", "router", "users"):
            raise ValueError(f"client id {cid!r} would overwrite the {cid} files")
        make_leaf(out, cid, ca, days=days)
        password = secrets.token_urlsafe(18)
        _write(out / f"{cid}.pw", (password + "\n").encode(), secret=True)
        users.append(f"{cid}:{password}")
    _write(out / "users.txt", ("\n".join(users) + "\n").encode(), secret=True)
    return out


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from companion.mission import MissionError, load_mission

    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("mission", type=Path, help="mission TOML (its vehicle ids)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR")
    p.add_argument("--router-ip", action="append", default=None, metavar="IP")
    p.add_argument("--router-name", action="append", default=None, metavar="NAME")
    p.add_argument("--source", action="append", default=None, metavar="ID",
                   help="a non-vehicle client (default: sensor)")
    p.add_argument("--days", type=int, default=30)
    args = p.parse_args(argv)
    try:
        mission = load_mission(args.mission)
    except MissionError as exc:
        print(exc, file=sys.stderr)
        return 2
    clients = [u.id for u in mission.uavs] + list(args.source or ["sensor"])
    make_keys(
        args.out,
        clients,
        router_ips=args.router_ip or ["127.0.0.1"],
        router_names=args.router_name or ["localhost"],
        days=args.days,
    )
    print(f"{args.out}: ca, router and {len(clients)} client certificates "
          f"({', '.join(clients)}), users.txt")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``lrognav certs``: a certificate authority and one TLS certificate per service, with openssl.

Consumes an output folder, service names and the router's host names / addresses; produces
``ca.crt`` / ``ca.key`` and ``<name>.crt`` / ``<name>.key`` per identity. The certificate's common
name (CN) is the identity the router's access-control list matches (``cert_common_names`` in
``deploy/zenoh/router-tls-acl.json5``), so a service's certificate says which keys it may put.
The router's certificate carries the host names and addresses clients dial as subjectAltNames:
Zenoh's TLS client checks the name it connects to against them.

openssl does the cryptography; this module only drives it, so a missing openssl is one clear
error and nothing here needs a Python crypto package.
"""

from __future__ import annotations

import argparse
import ipaddress
import shutil
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

from lrognav.cli import CliError
from lrognav.errors import LrognavError

# The identities the access-control list knows (deploy/README.md, lrognav.access).
DEFAULT_IDENTITIES = (
    "router",
    "sim",
    "camera",
    "kobuki",
    "perception",
    "room_clip",
    "mapper",
    "goal_predictor",
    "planner",
    "recorder",
    "ros2_bridge",
    "operator",
)
DEFAULT_ROUTER_HOSTS = ("localhost", "127.0.0.1", "zenoh", "zenoh-robot")
CA_DAYS = 3650
CERT_DAYS = 825  # the longest validity current TLS clients accept for a leaf certificate


class CertError(LrognavError, RuntimeError):
    """openssl is missing or refused; the message carries its output."""


def _openssl(*args: str, cwd: Path) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise CertError("openssl not found on PATH (apt-get install openssl)")
    res = subprocess.run([exe, *args], cwd=cwd, capture_output=True, text=True)
    if res.returncode != 0:
        raise CertError(f"openssl {args[0]} failed: {res.stderr.strip()}")


def _san(hosts: Sequence[str]) -> str:
    parts = []
    for host in hosts:
        try:
            ipaddress.ip_address(host)
            parts.append(f"IP:{host}")
        except ValueError:
            parts.append(f"DNS:{host}")
    return ",".join(parts)


def make_ca(out: Path, *, days: int = CA_DAYS) -> Path:
    """``out/ca.crt`` and ``out/ca.key`` (kept if they exist, so re-running adds identities)."""
    out.mkdir(parents=True, exist_ok=True)
    if (out / "ca.crt").is_file() and (out / "ca.key").is_file():
        return out / "ca.crt"
    _openssl(
        "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
        "-keyout", "ca.key", "-out", "ca.crt", "-days", str(days), "-subj", "/CN=lrognav-ca",
        "-addext", "basicConstraints=critical,CA:TRUE",
        "-addext", "keyUsage=critical,keyCertSign,cRLSign",
        cwd=out,
    )  # fmt: skip
    (out / "ca.key").chmod(0o600)
    return out / "ca.crt"


def make_cert(out: Path, name: str, *, hosts: Sequence[str] = (), days: int = CERT_DAYS) -> Path:
    """``out/<name>.crt`` (CN=name, signed by ``out/ca.*``) and its key; ``hosts`` become
    subjectAltNames (the router's certificate needs them, clients' do not)."""
    if not name or "/" in name or name.startswith("."):
        raise CertError(f"identity {name!r} must be a plain name (it becomes a file name and a CN)")
    if not (out / "ca.crt").is_file():
        raise CertError(f"no CA in {out}: run make_ca first (lrognav certs does)")
    ext = out / f"{name}.ext"
    lines = ["basicConstraints=critical,CA:FALSE", "keyUsage=critical,digitalSignature"]
    lines.append("extendedKeyUsage=serverAuth,clientAuth")
    if hosts:
        lines.append(f"subjectAltName={_san(hosts)}")
    ext.write_text("\n".join(lines) + "\n")
    try:
        _openssl(
            "req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
            "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj", f"/CN={name}",
            cwd=out,
        )  # fmt: skip
        _openssl(
            "x509", "-req", "-in", f"{name}.csr", "-CA", "ca.crt", "-CAkey", "ca.key",
            "-CAcreateserial", "-out", f"{name}.crt", "-days", str(days), "-extfile", ext.name,
            cwd=out,
        )  # fmt: skip
    finally:
        ext.unlink(missing_ok=True)
        (out / f"{name}.csr").unlink(missing_ok=True)
    (out / f"{name}.key").chmod(0o600)
    return out / f"{name}.crt"


def make_all(
    out: Path,
    identities: Sequence[str] = DEFAULT_IDENTITIES,
    router_hosts: Sequence[str] = DEFAULT_ROUTER_HOSTS,
) -> list[Path]:
    """The CA plus one certificate per identity; ``router`` gets ``router_hosts`` as SANs."""
    make_ca(out)
    return [make_cert(out, n, hosts=router_hosts if n == "router" else ()) for n in identities]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "certs", help="make a CA and per-service TLS certificates for the TLS + ACL router"
    )
    p.add_argument("out", type=Path, help="folder for ca.crt and <identity>.crt/.key")
    p.add_argument(
        "--identity",
        action="append",
        metavar="NAME",
        help=f"identity (certificate CN) to make; default: {', '.join(DEFAULT_IDENTITIES)}",
    )
    p.add_argument(
        "--router-host",
        action="append",
        metavar="HOST",
        help="name or address clients dial the router by "
        f"(default {', '.join(DEFAULT_ROUTER_HOSTS)}); give the robot's address too",
    )
    p.set_defaults(func=cmd_certs)


def cmd_certs(args: argparse.Namespace) -> int:
    hosts = tuple(args.router_host or DEFAULT_ROUTER_HOSTS)
    names = tuple(args.identity or DEFAULT_IDENTITIES)
    try:
        made = make_all(args.out, names, hosts)
    except (CertError, OSError) as exc:
        raise CliError(str(exc)) from None
    print(
        f"CA {args.out / 'ca.crt'}; {len(made)} certificates: {', '.join(names)}", file=sys.stderr
    )
    return 0

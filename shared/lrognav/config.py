"""Typed configuration: the bus settings and a loader for every service's config dataclass.

Consumes environment variables and command-line flags; produces frozen dataclasses. Defaults
live in code; the environment (compose ``environment:``) overrides them, flags override both.
For a field ``period_s`` of a service ``planner`` the variable is ``LROGNAV_PLANNER_PERIOD_S``
and the flag ``--period-s``. Bus settings use ``LROGNAV_ZENOH_*`` and ``LROGNAV_ROBOT``.
Nothing here imports Zenoh.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, TypeVar

from lrognav.topics import DEFAULT_ROBOT, check_name

DEFAULT_ROUTER_ENDPOINT = "tcp/127.0.0.1:7447"

Mode = Literal["client", "peer", "router"]


def _split(value: str) -> tuple[str, ...]:
    return tuple(part.strip() for part in value.split(",") if part.strip())


@dataclass(frozen=True)
class BusConfig:
    """How a process joins the Zenoh network.

    Services default to ``client`` mode towards a router on ``tcp/127.0.0.1:7447`` (the one
    ``lrognav up`` hosts), with multicast scouting off so nothing leaves the host unasked.
    ``zenoh_config_file`` is a Zenoh JSON5 file applied first; the fields here override it,
    except the endpoints: ``connect`` and ``listen`` left unset (None, or empty from the
    environment) keep the file's, so a file such as ``deploy/zenoh/laptop-client.json5`` says
    where to connect. Without a file, ``connect`` defaults to :data:`DEFAULT_ROUTER_ENDPOINT`.

    ``tls_dir`` + ``tls_identity``: connect with ``<tls_dir>/<tls_identity>.crt`` / ``.key`` and
    trust ``<tls_dir>/ca.crt`` (mutual TLS; the certificate's CN is the identity the router's
    access-control list knows, see ``lrognav certs`` and ``deploy/README.md``).
    """

    mode: Mode = "client"
    # None: the file's endpoints, else the default router; after __post_init__ always a tuple.
    connect: tuple[str, ...] = None  # type: ignore[assignment]
    listen: tuple[str, ...] = ()
    robot: str = DEFAULT_ROBOT
    multicast_scouting: bool = False
    shared_memory: bool = True
    # Apply the topic table's codecs (JPEG/PNG/zlib where a network link pays for them). On one
    # host shared memory beats compression (benchmarks/bus.py), so `lrognav up` turns this off.
    compression: bool = True
    zenoh_config_file: Path | None = None
    connect_timeout_s: float = 10.0
    tls_dir: Path | None = None
    tls_identity: str | None = None
    # A router's admin space (`@/**`: sessions, subscribers, tokens), read-only; never set from
    # the environment, so children never inherit it (lrognav.transport.router decides).
    admin_space: bool = False

    def __post_init__(self) -> None:
        if self.mode not in ("client", "peer", "router"):
            raise ValueError(f"zenoh mode {self.mode!r}: expected client, peer or router")
        if self.connect is None:
            default = (DEFAULT_ROUTER_ENDPOINT,) if self.mode != "router" else ()
            object.__setattr__(self, "connect", () if self.zenoh_config_file else default)
        object.__setattr__(self, "connect", tuple(self.connect))
        object.__setattr__(self, "listen", tuple(self.listen))
        if self.mode == "client" and not self.connect and self.zenoh_config_file is None:
            raise ValueError("client mode needs at least one connect endpoint")
        for endpoint in (*self.connect, *self.listen):
            proto, sep, addr = endpoint.partition("/")
            if (
                not sep
                or not addr
                or proto not in ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream")
            ):
                raise ValueError(f"endpoint {endpoint!r} is not of the form tcp/HOST:PORT")
        check_name(self.robot, "robot")
        if self.zenoh_config_file is not None and not Path(self.zenoh_config_file).is_file():
            raise ValueError(f"zenoh config file not found: {self.zenoh_config_file}")
        if self.connect_timeout_s <= 0:
            raise ValueError("connect_timeout_s must be positive")
        if (self.tls_dir is None) != (self.tls_identity is None):
            raise ValueError(
                "LROGNAV_ZENOH_TLS_DIR and LROGNAV_ZENOH_TLS_IDENTITY go together "
                "(the folder of `lrognav certs` and the certificate name to connect with)"
            )
        if self.tls_dir is not None:
            for name in ("ca.crt", f"{self.tls_identity}.crt", f"{self.tls_identity}.key"):
                if not (Path(self.tls_dir) / name).is_file():
                    raise ValueError(
                        f"TLS file {Path(self.tls_dir) / name} not found (make it with "
                        f"`lrognav certs {self.tls_dir} --identity {self.tls_identity}`)"
                    )

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None, **overrides: Any) -> BusConfig:
        """Defaults, then ``LROGNAV_ZENOH_*`` / ``LROGNAV_ROBOT``, then non-None ``overrides``."""
        env = os.environ if env is None else env
        values: dict[str, Any] = {}
        if v := env.get("LROGNAV_ZENOH_MODE"):
            values["mode"] = v
        if (v := env.get("LROGNAV_ZENOH_CONNECT")) is not None:
            values["connect"] = _split(v)
        if (v := env.get("LROGNAV_ZENOH_LISTEN")) is not None:
            values["listen"] = _split(v)
        if v := env.get("LROGNAV_ROBOT"):
            values["robot"] = v
        if v := env.get("LROGNAV_ZENOH_MULTICAST"):
            values["multicast_scouting"] = _parse_bool(v, "LROGNAV_ZENOH_MULTICAST")
        if v := env.get("LROGNAV_ZENOH_SHM"):
            values["shared_memory"] = _parse_bool(v, "LROGNAV_ZENOH_SHM")
        if v := env.get("LROGNAV_ZENOH_COMPRESS"):
            values["compression"] = _parse_bool(v, "LROGNAV_ZENOH_COMPRESS")
        if v := env.get("LROGNAV_ZENOH_CONFIG"):
            values["zenoh_config_file"] = Path(v)
        if v := env.get("LROGNAV_ZENOH_TLS_DIR"):
            values["tls_dir"] = Path(v)
        if v := env.get("LROGNAV_ZENOH_TLS_IDENTITY"):
            values["tls_identity"] = v
        if v := env.get("LROGNAV_ZENOH_CONNECT_TIMEOUT_S"):
            try:
                values["connect_timeout_s"] = float(v)
            except ValueError:
                raise ValueError(
                    f"LROGNAV_ZENOH_CONNECT_TIMEOUT_S: expected seconds, got {v!r}"
                ) from None
        for key, value in overrides.items():
            if value is not None:
                values[key] = tuple(value) if isinstance(value, list) else value
        return cls(**values)

    def to_env(self) -> dict[str, str]:
        """Environment that makes a child process join the same network the same way."""
        env = {
            "LROGNAV_ZENOH_MODE": self.mode,
            "LROGNAV_ZENOH_CONNECT": ",".join(self.connect),
            "LROGNAV_ZENOH_LISTEN": ",".join(self.listen),
            "LROGNAV_ROBOT": self.robot,
            "LROGNAV_ZENOH_MULTICAST": str(self.multicast_scouting).lower(),
            "LROGNAV_ZENOH_SHM": str(self.shared_memory).lower(),
            "LROGNAV_ZENOH_COMPRESS": str(self.compression).lower(),
        }
        # Always written, empty when unset, so that a child never inherits a parent's file or
        # certificate (the router's config, say) from the surrounding environment.
        env["LROGNAV_ZENOH_CONFIG"] = (
            "" if self.zenoh_config_file is None else str(self.zenoh_config_file)
        )
        env["LROGNAV_ZENOH_TLS_DIR"] = "" if self.tls_dir is None else str(self.tls_dir)
        env["LROGNAV_ZENOH_TLS_IDENTITY"] = self.tls_identity or ""
        env["LROGNAV_ZENOH_CONNECT_TIMEOUT_S"] = f"{self.connect_timeout_s:g}"
        return env


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """``--connect``, ``--listen``, ``--mode``, ``--robot``, ``--zenoh-config`` for any command."""
    g = parser.add_argument_group("bus")
    g.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"Zenoh endpoint to connect to (default $LROGNAV_ZENOH_CONNECT or {DEFAULT_ROUTER_ENDPOINT})",
    )
    g.add_argument("--listen", action="append", metavar="ENDPOINT", help="endpoint to listen on")
    g.add_argument(
        "--mode", choices=("client", "peer", "router"), help="Zenoh mode (default client)"
    )
    g.add_argument(
        "--robot", help=f"robot name in the keys (default $LROGNAV_ROBOT or {DEFAULT_ROBOT})"
    )
    g.add_argument(
        "--zenoh-config", type=Path, metavar="FILE", help="Zenoh JSON5 config applied first"
    )


def bus_from_args(args: argparse.Namespace, env: Mapping[str, str] | None = None) -> BusConfig:
    return BusConfig.from_env(
        env,
        connect=getattr(args, "connect", None),
        listen=getattr(args, "listen", None),
        mode=getattr(args, "mode", None),
        robot=getattr(args, "robot", None),
        zenoh_config_file=getattr(args, "zenoh_config", None),
    )


# ---- service configs ----------------------------------------------------------------------

T = TypeVar("T")


def _parse_bool(text: str, where: str) -> bool:
    low = text.strip().lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"{where}: expected true or false, got {text!r}")


def _convert(text: str, annotation: Any, where: str) -> Any:
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        non_none = [a for a in args if a is not type(None)]
        if text.strip().lower() in ("", "none", "null") and len(non_none) < len(args):
            return None
        return _convert(text, non_none[0], where)
    if origin is Literal:
        if text not in args:
            raise ValueError(f"{where}: expected one of {', '.join(map(str, args))}, got {text!r}")
        return text
    if origin is tuple:
        inner = args[0] if args else str
        return tuple(_convert(p, inner, where) for p in _split(text))
    if annotation is bool:
        return _parse_bool(text, where)
    if annotation in (int, float, str, Path):
        try:
            return annotation(text)
        except ValueError:
            raise ValueError(f"{where}: expected {annotation.__name__}, got {text!r}") from None
    raise TypeError(f"{where}: unsupported config type {annotation!r}")


def load_config(
    cls: type[T],
    service: str,
    argv: Sequence[str] | None = None,
    env: Mapping[str, str] | None = None,
) -> tuple[T, BusConfig]:
    """A service's frozen config dataclass and its bus config, from defaults, env and flags.

    Each field may carry ``metadata={"help": "..."}``. Flags are parsed strictly: an unknown
    flag is an error that lists the valid ones. ``argv=None`` reads no flags.
    """
    env = os.environ if env is None else env
    hints = typing.get_type_hints(cls)
    prefix = f"LROGNAV_{service.upper().replace('-', '_')}_"
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        var = prefix + f.name.upper()
        if var in env:
            values[f.name] = _convert(env[var], hints[f.name], var)
    ns = argparse.Namespace()
    if argv is not None:
        parser = argparse.ArgumentParser(prog=f"lrognav-{service}", description=cls.__doc__)
        add_bus_arguments(parser)
        for f in dataclasses.fields(cls):  # type: ignore[arg-type]
            default = f.default if f.default is not dataclasses.MISSING else None
            parser.add_argument(
                "--" + f.name.replace("_", "-"),
                dest=f.name,
                default=None,
                help=f"{f.metadata.get('help', '')} (default {default!r}, env {var_name(prefix, f.name)})",
            )
        ns = parser.parse_args(list(argv))
        for f in dataclasses.fields(cls):  # type: ignore[arg-type]
            raw = getattr(ns, f.name)
            if raw is not None:
                values[f.name] = _convert(raw, hints[f.name], "--" + f.name.replace("_", "-"))
    return cls(**values), bus_from_args(ns, env)


def var_name(prefix: str, field_name: str) -> str:
    return prefix + field_name.upper()


def describe(cfg: Any) -> str:
    """One line per field, for the start-up log."""
    if not dataclasses.is_dataclass(cfg):
        return repr(cfg)
    return "\n".join(f"  {f.name} = {getattr(cfg, f.name)!r}" for f in dataclasses.fields(cfg))

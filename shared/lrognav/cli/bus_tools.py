"""Bus subcommands: ``up``, ``monitor``, ``topics``, ``pub``, ``echo``, ``record``, ``replay``, ``stats``."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from lrognav.cli import CliError
from lrognav.config import DEFAULT_ROUTER_ENDPOINT, add_bus_arguments, bus_from_args


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("up", help="host the Zenoh router and run services as child processes")
    p.add_argument("services", nargs="*", metavar="SERVICE", help="services to start (see --list)")
    p.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="router endpoint (default: those of $LROGNAV_ZENOH_CONFIG, else "
        f"{DEFAULT_ROUTER_ENDPOINT})",
    )
    p.add_argument("--robot", help="robot name in the keys (default $LROGNAV_ROBOT or robot0)")
    p.add_argument(
        "--restart", action="store_true", help="restart services that die or hang (see below)"
    )
    p.add_argument(
        "--hang-timeout",
        type=float,
        metavar="S",
        help="a service that answered its stats once and then not for S seconds is hung: "
        "reported, and with --restart killed and restarted (default "
        "$LROGNAV_UP_HANG_TIMEOUT_S or 5; 0 = off)",
    )
    p.add_argument(
        "--stall-timeout",
        type=float,
        metavar="S",
        help="frames published and no cmd/* for S seconds is reported as a stall, with the keys "
        "(default $LROGNAV_UP_STALL_TIMEOUT_S or 10; 0 = off)",
    )
    p.add_argument(
        "--tls-dir",
        type=Path,
        metavar="DIR",
        help="behind a TLS + ACL router: each service connects with DIR/<service>.crt/.key and "
        "DIR/ca.crt (made by `lrognav certs DIR`), so the router knows it by name",
    )
    p.add_argument("--duration", type=float, metavar="S", help="stop everything after S seconds")
    p.add_argument("--list", action="store_true", help="list the services that can be started")
    p.set_defaults(func=cmd_up)

    p = sub.add_parser("monitor", help="live table of every key's rate, size, latency, staleness")
    from lrognav.tools.monitor import add_arguments

    add_arguments(p)
    p.set_defaults(func=cmd_monitor)

    p = sub.add_parser("topics", help="the topic table (keys, message types, expected rates)")
    p.add_argument("--robot", default="<robot>", help="robot name to spell the keys with")
    p.add_argument("--markdown", action="store_true", help="print as a Markdown table")
    p.set_defaults(func=cmd_topics)

    p = sub.add_parser("pub", help="validate JSON against a topic's message type and publish it")
    p.add_argument("topic", help="topic name, e.g. cmd/vel")
    p.add_argument("json", help="message fields as JSON (stamp_ns and seq are filled in if absent)")
    p.add_argument("--rate", type=float, metavar="HZ", help="publish repeatedly at this rate")
    p.add_argument("--duration", type=float, metavar="S", help="with --rate: stop after S seconds")
    p.add_argument(
        "--count", type=int, help="publish this many messages (default 1, or endless with --rate)"
    )
    p.add_argument(
        "--wait-s", type=float, default=2.0, help="wait this long for a subscriber first"
    )
    add_bus_arguments(p)
    p.set_defaults(func=cmd_pub)

    p = sub.add_parser("echo", help="print decoded messages of a topic as they arrive")
    p.add_argument("topic", help="topic name, e.g. sensor/odom")
    p.add_argument("--json", action="store_true", help="one JSON object per line")
    p.add_argument("--count", type=int, help="exit after this many messages")
    p.add_argument("--duration", type=float, metavar="S", help="exit after S seconds")
    p.add_argument(
        "--full-arrays", action="store_true", help="print arrays in full, not summarised"
    )
    add_bus_arguments(p)
    p.set_defaults(func=cmd_echo)

    p = sub.add_parser("record", help="record every message under a key expression to MCAP")
    p.add_argument("file", type=Path, help="MCAP file to write")
    p.add_argument("--key-expr", default="", help="keys to record (default lrognav/<robot>/**)")
    p.add_argument("--duration", type=float, default=0.0, metavar="S", help="stop after S seconds")
    p.add_argument(
        "--encoding",
        choices=("msgpack", "json"),
        default="msgpack",
        help="msgpack: the payloads byte for byte; json: what Foxglove decodes (replay reads both)",
    )
    add_bus_arguments(p)
    p.set_defaults(func=cmd_record)

    p = sub.add_parser("replay", help="publish an MCAP recording back onto the bus")
    p.add_argument("file", type=Path, help="MCAP file to read")
    p.add_argument(
        "--fast", action="store_true", help="as fast as possible instead of original timing"
    )
    p.add_argument("--speed", type=float, default=1.0, help="timing scale (2 = twice as fast)")
    p.add_argument("--to-robot", metavar="NAME", help="publish under another robot name")
    p.add_argument("--key-prefix", help="only keys starting with this")
    p.add_argument("--list", action="store_true", help="list the recording's keys and exit")
    add_bus_arguments(p)
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("stats", help="ask running services for their counters")
    p.add_argument("service", nargs="?", default="*", help="service name (default all)")
    p.add_argument("--json", action="store_true", help="print JSON")
    add_bus_arguments(p)
    p.set_defaults(func=cmd_stats)


def _bus(args: argparse.Namespace):
    try:
        return bus_from_args(args)
    except ValueError as exc:
        raise CliError(str(exc)) from None


def _open_bus(args: argparse.Namespace):
    from lrognav.transport.bus import Bus, BusError

    try:
        return Bus(_bus(args))
    except BusError as exc:
        raise CliError(str(exc)) from None


def _topic(name: str):
    from lrognav.topics import topic

    try:
        return topic(name)
    except KeyError as exc:
        raise CliError(exc.args[0]) from None


# ---- up -----------------------------------------------------------------------------------


def cmd_up(args: argparse.Namespace) -> int:
    from lrognav.tools.launcher import Launcher, available_services, child_spec
    from lrognav.topics import DEFAULT_ROBOT

    if args.list:
        for name in [*available_services(), "monitor"]:
            print(name)
        return 0
    try:
        specs = [child_spec(name) for name in args.services]
    except ValueError as exc:
        raise CliError(str(exc)) from None
    from lrognav.transport.bus import BusError
    from lrognav.transport.router import effective_listen, router_config_file

    # The router honours $LROGNAV_ZENOH_CONFIG; its listen endpoints stand unless --listen.
    config_file = router_config_file()
    try:
        listen = effective_listen(tuple(args.listen or ()) or None, config_file)
    except (BusError, ValueError) as exc:  # ValueError: a malformed --listen endpoint
        where = f" (router config {config_file})" if config_file else ""
        raise CliError(f"{exc}{where}") from None
    robot = args.robot or os.environ.get("LROGNAV_ROBOT") or DEFAULT_ROBOT

    try:
        return Launcher(
            specs,
            listen=listen,
            robot=robot,
            restart=args.restart,
            hang_timeout_s=args.hang_timeout,
            tls_dir=args.tls_dir,
            stall_timeout_s=args.stall_timeout,
        ).run(args.duration)
    # ValueError: a malformed --listen endpoint, --hang-timeout or --stall-timeout
    except (BusError, ValueError) as exc:
        raise CliError(str(exc)) from None


# ---- monitor / topics ---------------------------------------------------------------------


def cmd_monitor(args: argparse.Namespace) -> int:
    from lrognav.tools.monitor import run_monitor
    from lrognav.transport.bus import BusError

    try:
        return run_monitor(
            _bus(args),
            key_expr=args.key_expr,
            refresh_s=args.refresh_s,
            once_s=args.once,
            every_s=args.every,
        )
    except BusError as exc:
        raise CliError(str(exc)) from None


def cmd_topics(args: argparse.Namespace) -> int:
    from lrognav.topics import ROOT, TOPICS, markdown_table

    if args.markdown:
        print(markdown_table(args.robot))
        return 0
    width = max(len(f"{ROOT}/{args.robot}/{t.name}") for t in TOPICS)
    for t in TOPICS:
        rate = "event" if t.rate_hz is None else f"{t.rate_hz:g} Hz"
        print(
            f"{ROOT}/{args.robot}/{t.name}".ljust(width),
            t.message.schema_id().ljust(20),
            rate.ljust(8),
            t.description,
        )
    return 0


# ---- pub / echo ---------------------------------------------------------------------------


def _message_from_json(topic, text: str):
    from pydantic import ValidationError

    try:
        fields = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CliError(f"not valid JSON: {exc}") from None
    if not isinstance(fields, dict):
        raise CliError("the message must be a JSON object of fields")
    try:
        return topic.message.model_validate(fields), fields
    except ValidationError as exc:
        errors = "; ".join(
            f"{'.'.join(map(str, e['loc'])) or '<root>'}: {e['msg']}" for e in exc.errors()
        )
        raise CliError(f"invalid {topic.message.schema_id()} for {topic.name}: {errors}") from None


def cmd_pub(args: argparse.Namespace) -> int:
    """Publish; count as published only the puts made while a subscriber matched the key.

    Zenoh reports nothing when a router's access control drops a put, and a put nobody
    subscribes to goes nowhere either. The deploy ACL lets an identity learn of subscribers
    only on keys it may put (``lrognav.access``), so "no subscriber matched" is the signal for
    both: such puts are reported as not delivered and the exit status is 1.
    """
    topic = _topic(args.topic)
    template, fields = _message_from_json(topic, args.json)
    if args.rate is not None and args.rate <= 0:
        raise CliError("--rate must be positive")
    count = args.count if args.count is not None else (None if args.rate else 1)
    with _open_bus(args) as bus:
        pub = bus.publisher(topic)
        pub.wait_for_subscribers(args.wait_s)
        period = 1.0 / args.rate if args.rate else 0.0
        start = time.monotonic()
        n = delivered = 0
        try:
            while count is None or n < count:
                if args.duration is not None and time.monotonic() - start >= args.duration:
                    break
                update: dict[str, Any] = {}
                if "stamp_ns" not in fields:
                    update["stamp_ns"] = time.time_ns()
                if "seq" not in fields:
                    update["seq"] = n
                matched = pub.has_subscribers()
                pub.put(template.model_copy(update=update))
                n += 1
                delivered += matched
                if period:
                    time.sleep(max(0.0, start + n * period - time.monotonic()))
        except KeyboardInterrupt:
            pass
        time.sleep(0.1)  # let Zenoh flush the last batch before the session closes
    schema = topic.message.schema_id()
    if delivered:
        print(f"published {delivered} {schema} on {pub.key}", file=sys.stderr)
    if n > delivered:
        print(
            f"not delivered: {n - delivered} {schema} put on {pub.key} while no subscriber "
            f"matched it (waited {args.wait_s:g} s first): nothing subscribes there, or the "
            "router's access control refuses this identity's puts on that key "
            "(deploy/README.md, Access control)",
            file=sys.stderr,
        )
    return 0 if delivered or n == 0 else 1


def summarize(value: Any, full: bool = False) -> Any:
    """JSON-friendly view of a decoded message; arrays become short descriptions."""
    import numpy as np
    from pydantic import BaseModel

    if isinstance(value, BaseModel):
        return {k: summarize(v, full) for k, v in value.__dict__.items()}
    if isinstance(value, np.ndarray):
        if full:
            return value.tolist()
        desc = f"<{value.dtype} {'x'.join(map(str, value.shape))}"
        if value.size and value.dtype != np.bool_:
            desc += f" min {value.min():.4g} max {value.max():.4g}"
        elif value.size:
            desc += f" {int(value.sum())} true"
        return desc + ">"
    if isinstance(value, tuple | list):
        return [summarize(v, full) for v in value]
    if hasattr(value, "value") and not isinstance(value, int | float | str):
        return value.value
    return value


def cmd_echo(args: argparse.Namespace) -> int:
    from lrognav.transport.bus import BusError
    from lrognav.transport.service import Service

    topic = _topic(args.topic)
    bus_cfg = _bus(args)
    seen = 0
    try:
        with Service(f"echo-{os.getpid()}", bus_cfg) as svc:
            svc.install_signal_handlers()

            def show(msg) -> None:
                nonlocal seen
                seen += 1
                data = summarize(msg, args.full_arrays)
                if args.json:
                    print(json.dumps(data), flush=True)
                else:
                    print(f"--- {topic.name} seq {msg.seq} ---")
                    for k, v in data.items():
                        print(f"{k}: {v}")
                    sys.stdout.flush()
                if args.count is not None and seen >= args.count:
                    svc.stop()

            # A tool that prints everything should not drop under a burst.
            svc.subscribe(topic, show, queue_length=100_000 if not topic.large else 64)
            svc.spin(duration_s=args.duration)
    except BusError as exc:
        raise CliError(str(exc)) from None
    return 0


# ---- record / replay / stats --------------------------------------------------------------


def cmd_record(args: argparse.Namespace) -> int:
    from lrognav.tools.record import RecorderConfig, run_recorder
    from lrognav.transport.bus import BusError
    from lrognav.transport.service import configure_logging

    configure_logging()
    from lrognav.recording import RecordingError

    cfg = RecorderConfig(
        path=args.file, key_expr=args.key_expr, duration_s=args.duration, encoding=args.encoding
    )
    try:
        return run_recorder(cfg, _bus(args), name=f"record-{os.getpid()}")
    except (BusError, RecordingError) as exc:
        raise CliError(str(exc)) from None


def cmd_replay(args: argparse.Namespace) -> int:
    from lrognav.recording import ReadReport, describe_report
    from lrognav.recording import summarize as summarize_recording
    from lrognav.tools.replay import replay
    from lrognav.transport.bus import BusError
    from lrognav.transport.service import configure_logging

    configure_logging()
    try:
        if args.list:
            report = ReadReport()
            for key, row in summarize_recording(args.file, report).items():
                print(f"{key}  {row['schema']}  {row['messages']} msgs  {row['bytes']} B")
            for line in describe_report(report):
                print(line, file=sys.stderr)
            return 0
        result = replay(
            str(args.file),
            _bus(args),
            fast=args.fast,
            speed=args.speed,
            robot=args.to_robot,
            key_filter=args.key_prefix,
        )
    except (FileNotFoundError, ValueError, BusError) as exc:
        raise CliError(str(exc)) from None
    print(
        f"replayed {result.messages} messages ({result.bytes / 1e6:.1f} MB) in {result.duration_s:.2f} s "
        f"(recorded span {result.recorded_span_s:.2f} s)",
        file=sys.stderr,
    )
    for line in describe_report(result.report):
        print(line, file=sys.stderr)
    return 0


def cmd_stats(args: argparse.Namespace) -> int:
    from lrognav.messages import Direction
    from lrognav.transport.service import fetch_stats

    with _open_bus(args) as bus:
        stats = fetch_stats(bus, bus.robot, args.service)
    if not stats:
        raise CliError(f"no service answered on lrognav/{bus.robot}/stats/{args.service}")
    for s in stats:
        if args.json:
            print(s.model_dump_json())
            continue
        print(f"{s.service} (pid {s.pid}, up {s.uptime_s:.0f} s)")
        for t in s.topics:
            if t.direction == Direction.OUT:
                print(f"  {t.direction.value:3} {t.key}: {t.messages} msgs, {t.bytes} B")
                continue
            # Received = handled + dropped + refused + bad (+ queued); transport dropped: sent
            # by a publisher and lost on the way (gaps in its sequence numbers).
            print(
                f"  {t.direction.value:3} {t.key}: {t.messages} msgs, {t.bytes} B, "
                f"handled {t.handled}, dropped {t.dropped}, refused {t.refused}, "
                f"bad {t.decode_errors}, transport dropped {t.transport_dropped}, "
                f"handler errors {t.handler_errors}, "
                f"handler {t.handler_time_mean_ms:.2f}/{t.handler_time_max_ms:.2f} ms mean/max"
            )
    return 0

"""Navigation subcommands: ``demo`` (one episode through the services) and ``eval``."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from lrognav import DEFAULT_GOAL_METHOD, default_goal_method, stages
from lrognav.cli import CliError, frame_size, key_values
from lrognav.config import DEFAULT_ROUTER_ENDPOINT
from lrognav.evaluation import FALLBACK_METHOD
from lrognav.mapping.mapper import CATEGORY_PROFILE_NAMES, HEIGHT_BANDS_M
from lrognav.stages import StageKind
from lrognav.world.appearance import APPEARANCES, DEFAULT_APPEARANCE
from lrognav.world.episodes import START_SNAP_M

START_SNAP_HELP = (
    "move an episode start the body does not fit to the nearest cell where it fits, at most "
    f"this far, m (default {START_SNAP_M:g}; 0: such a start cannot be placed). A start that "
    "fits never moves"
)


def _backend_help(kind: StageKind) -> str:
    return "; ".join(f"{b.name}: {b.help}" for b in stages.backends(kind))


def add_backend_arguments(
    p: argparse.ArgumentParser, default_method: str = DEFAULT_GOAL_METHOD
) -> None:
    """``--method`` (goal backend) and ``--perception`` (segmenter backend), from the table."""
    p.add_argument(
        "--method",
        default=default_method,
        choices=stages.backend_names(StageKind.GOAL),
        help=f"long-term goal policy (default {default_method}). {_backend_help(StageKind.GOAL)}",
    )
    p.add_argument(
        "--perception",
        default="gt",
        choices=stages.backend_names(StageKind.SEGMENTER),
        help=f"segmenter (default gt). {_backend_help(StageKind.SEGMENTER)}",
    )
    p.add_argument(
        "--perception-model",
        default=None,
        metavar="ONNX",
        help="the segmenter's model file (its model_path setting; rednet: default the shipped one)",
    )
    p.add_argument(
        "--perception-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="another setting of the segmenter backend (JSON value or plain string), e.g. "
        "min_score=0.5, device=cuda; repeatable",
    )
    p.add_argument(
        "--category-profile",
        choices=CATEGORY_PROFILE_NAMES,
        default=None,
        help="how labels become mapped categories: gt (at first sight, SemExp's rule), "
        "learned (evidence over frames; for a segmenter) or auto (gt for --perception gt, "
        "learned for any segmenter) (default auto)",
    )


def perception_settings(args: argparse.Namespace) -> tuple[tuple[str, object], ...]:
    """``--perception-model`` and ``--perception-set`` as segmenter settings."""
    items = key_values(args.perception_set, "--perception-set")
    if args.perception_model:
        items.insert(0, ("model_path", str(Path(args.perception_model).resolve())))
    return tuple(items)


def add_rooms_arguments(p: argparse.ArgumentParser) -> None:
    """``--rooms`` (rooms backend, from the table) and ``--rooms-model``."""
    p.add_argument(
        "--rooms",
        default="gt",
        choices=stages.backend_names(StageKind.ROOMS),
        help="room classifier, run for a method that reads room beliefs (default gt). "
        + _backend_help(StageKind.ROOMS),
    )
    p.add_argument(
        "--rooms-model",
        default="",
        metavar="MODEL.onnx",
        help="ONNX model of the trained/clip rooms backend (trained: default the shipped one)",
    )


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run one 'find a <category>' episode through the whole stack")
    p.add_argument(
        "--house", default=None, help="procedural:SEED or gibson:NAME (default procedural:<seed>)"
    )
    p.add_argument("--seed", type=int, default=0, help="procedural house seed (default 0)")
    p.add_argument(
        "--target", default=None, help="goal category: chair, couch, potted plant, bed, toilet, tv"
    )
    p.add_argument(
        "--episode-index", type=int, default=0, help="which of the house's episodes (default 0)"
    )
    # The demo shows the method: LROGNav when its model is installed (eval stays explicit: fbe).
    add_backend_arguments(p, default_goal_method())
    add_rooms_arguments(p)
    p.add_argument(
        "--size", default="160x120", help="camera WxH (default 160x120, what the mapper consumes)"
    )
    p.add_argument("--max-steps", type=int, default=500)
    p.add_argument("--start-snap-m", type=float, default=START_SNAP_M, help=START_SNAP_HELP)
    p.add_argument("--listen", default=DEFAULT_ROUTER_ENDPOINT, help="router endpoint")
    p.add_argument("--robot", default="robot0")
    p.add_argument("--out", type=Path, default=None, help="output folder (default runs/<time>)")
    p.add_argument("--monitor", action="store_true", help="also run the bus monitor")
    p.add_argument("--no-video", action="store_true", help="skip episode.mp4")
    p.add_argument(
        "--policy-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a setting of the goal backend, as for eval (e.g. policy=paper); repeatable",
    )
    p.add_argument(
        "--potentials",
        action="store_true",
        help="poni/lrognav: draw the predicted maps (fused, object, area, O2R) and the goal "
        "beside the map in episode.mp4 and map.png (the predictor then publishes them)",
    )
    p.add_argument("--data-dir", type=Path, default=None, help="research data (gibson houses)")
    p.add_argument(
        "--base",
        default="sim",
        choices=("sim", "virtual-kobuki"),  # lrognav.tools.demo.BASES (not imported: no zenoh here)
        help="sim: the simulator in lock-step (default); virtual-kobuki: the free-running robot "
        "profile (virtual Kobuki on a pty, virtual camera, planner in velocity mode)",
    )
    p.set_defaults(func=cmd_demo)
    register_eval(sub)

    p = sub.add_parser(
        "compare",
        help="several eval runs side by side on their common episodes, with paired intervals",
        description="Read the episodes.jsonl of several `lrognav eval` folders and print one "
        "markdown table over the episodes every run finished, then each run's paired "
        "difference against the first (SR, SPL, DTS with 95 % bootstrap intervals).",
    )
    p.add_argument("runs", nargs="+", type=Path, metavar="EVAL_DIR")
    p.add_argument(
        "--labels", nargs="+", default=None, help="names for the runs (default: folder names)"
    )
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser(
        "backends", help="the stage backends (segmenters, room classifiers, goal policies)"
    )
    p.add_argument("--kind", choices=[k.value for k in StageKind], help="only this stage kind")
    p.add_argument("--markdown", action="store_true", help="print as a Markdown table")
    p.set_defaults(func=cmd_backends)


def cmd_backends(args: argparse.Namespace) -> int:
    if args.markdown:
        print(stages.markdown_table(args.kind))
        return 0
    for kind in [StageKind(args.kind)] if args.kind else list(StageKind):
        service, setting = stages.SERVICE_OF_KIND[kind]
        print(f"{kind.value} (service {service}, setting {setting}):")
        entries = stages.backends(kind)
        if not entries:
            print("  (none yet)")
        for b in entries:
            extra = f' [pip install "lrognav[{b.extra}]"]' if b.extra else ""
            print(f"  {b.name:<10} {b.help}{extra}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from lrognav.categories import GOAL_CATEGORIES
    from lrognav.tools.demo import run_demo
    from lrognav.transport.bus import BusError

    if args.target is not None and args.target not in GOAL_CATEGORIES:
        raise CliError(
            f"unknown target {args.target!r}; expected one of {', '.join(GOAL_CATEGORIES)}"
        )
    width, height = frame_size(args.size)
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        cfg = _demo_config(args, width, height)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    try:
        return run_demo(cfg)
    except (BusError, RuntimeError) as exc:
        raise CliError(str(exc)) from None


def _demo_config(args: argparse.Namespace, width: int, height: int):
    from lrognav.cli.house_args import data_dir_from_args
    from lrognav.tools.demo import DemoConfig

    return DemoConfig(
        house=args.house or f"procedural:{args.seed}",
        target=args.target,
        episode_index=args.episode_index,
        method=args.method,
        perception=args.perception,
        perception_settings=perception_settings(args),
        **({"category_profile": args.category_profile} if args.category_profile else {}),
        rooms=args.rooms,
        rooms_model_path=args.rooms_model,
        policy_settings=tuple(key_values(args.policy_set, "--policy-set")),
        potentials=args.potentials,
        width=width,
        height=height,
        max_steps=args.max_steps,
        listen=args.listen,
        robot=args.robot,
        out_dir=args.out,
        monitor=args.monitor,
        video=not args.no_video,
        data_dir=data_dir_from_args(args),
        base=args.base,
        start_snap_m=args.start_snap_m,
    )


def cmd_compare(args: argparse.Namespace) -> int:
    from lrognav import evaluation as ev

    labels = args.labels or [p.name for p in args.runs]
    if len(labels) != len(args.runs):
        raise CliError(f"{len(labels)} labels for {len(args.runs)} runs")
    runs = []
    for label, path in zip(labels, args.runs, strict=True):
        rows, skipped = ev.read_rows(path)
        _report_skipped(path, skipped)
        if not rows:
            raise CliError(f"{path}: no {ev.ROWS_FILE} with episodes (not an eval folder?)")
        runs.append((label, rows))
    try:
        table, _ = ev.compare_runs(runs, seed=args.seed)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    print(table)
    return 0


def register_eval(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "eval", help="SR / SPL / DTS of a method over an episode set, with 95%% intervals"
    )
    add_backend_arguments(p)
    add_rooms_arguments(p)
    p.add_argument(
        "--houses",
        default="procedural",
        choices=("procedural",),
        help="episode source without --maps",
    )
    p.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="episodes in total (procedural: default 200; with --episodes-dir: the first N / houses of each file)",
    )
    p.add_argument(
        "--per-house", type=int, default=5, help="procedural: episodes per house (default 5)"
    )
    p.add_argument(
        "--seed", type=int, default=0, help="first procedural house and the sampling / policy seed"
    )
    p.add_argument(
        "--maps",
        type=Path,
        help="SemExp maps (train_info.pbz2 or the held-out val file; default: --data-dir's)",
    )
    p.add_argument(
        "--episodes-dir",
        type=Path,
        help="folder of <Scene>_episodes.json.gz (SemExp format; procedural houses' need no "
        "--maps)",
    )
    p.add_argument("--rooms-dir", type=Path, help="3D Scene Graph .scn folder (rooms; optional)")
    p.add_argument(
        "--model",
        "--model-path",
        dest="model_path",
        default="",
        help="ONNX model of a learned method (poni, lrognav; default: the shipped one). One "
        "that is missing or does not load is an error (see --allow-fallback); rows record "
        "fallback_reason when it could not run and the episode explored with FBE",
    )
    p.add_argument(
        "--allow-fallback",
        action="store_true",
        help="run FBE when the learned method's model cannot be loaded, instead of refusing; "
        f"the run's method is then '{FALLBACK_METHOD}' in the summary and results.json",
    )
    p.add_argument(
        "--policy-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="another setting of the goal backend (JSON value or plain string), e.g. "
        "fusion=uncertainty, threads=1, o2r_weight=0.5; poni/lrognav: policy=paper (PONI's "
        "eval: a new argmax every step, no commitment) or committed (the default); a "
        "commitment knob given too (switch_margin=0.5) overrides the policy's; repeatable",
    )
    p.add_argument("--size", default="160x120", help="camera WxH (default 160x120)")
    p.add_argument("--max-steps", type=int, default=500)
    p.add_argument("--start-snap-m", type=float, default=START_SNAP_M, help=START_SNAP_HELP)
    p.add_argument(
        "--map-size-cells",
        type=int,
        default=480,
        help="agent map side, 5 cm cells; grown where the house does not fit around the start "
        "(each row records its size) unless --no-map-fit",
    )
    p.add_argument(
        "--no-map-fit",
        action="store_true",
        help="keep every map at --map-size-cells, as SemExp, even where the agent can walk off it",
    )
    p.add_argument(
        "--appearance",
        choices=APPEARANCES,
        default=DEFAULT_APPEARANCE,
        help="the world's materials and lights: random per house (seeded by --seed) or fixed "
        f"per category (default {DEFAULT_APPEARANCE})",
    )
    p.add_argument("--workers", type=int, default=1, help="parallel in-process workers")
    p.add_argument(
        "--distributed",
        action="store_true",
        help="run the episodes through the services over Zenoh",
    )
    p.add_argument(
        "--listen", default=DEFAULT_ROUTER_ENDPOINT, help="router endpoint for --distributed"
    )
    p.add_argument("--no-failure-pictures", action="store_true")
    p.add_argument(
        "--height-band",
        choices=tuple(HEIGHT_BANDS_M),
        default=None,
        help="mapper obstacle/category height band (default: the mapper's default profile)",
    )
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        help="results folder (resumes if it has episodes; episodes that raised run again)",
    )
    p.set_defaults(func=cmd_eval)


def _report_skipped(path: Path, skipped: list[str]) -> None:
    import sys

    from lrognav.evaluation import ROWS_FILE

    if skipped:
        print(
            f"{path / ROWS_FILE}: skipped {len(skipped)} unreadable line(s) ({'; '.join(skipped[:3])}"
            f"{'; ...' if len(skipped) > 3 else ''}): a run cut short mid-write? Their episodes "
            "are not done",
            file=sys.stderr,
        )


def cmd_eval(args: argparse.Namespace) -> int:
    import signal

    # A process manager stops a run with SIGTERM: the same clean stop as Ctrl-C (workers
    # stopped, rows kept, resumable), not a bare exit that leaves the workers running. SIGINT is
    # set too: a run started as a script's background job inherits SIGINT ignored, and the
    # script's SIGINT must still stop it.
    previous = {
        sig: signal.signal(sig, signal.default_int_handler)
        for sig in (signal.SIGTERM, signal.SIGINT)
    }
    try:
        return _eval(args)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _eval(args: argparse.Namespace) -> int:
    import sys
    import time

    from lrognav import evaluation as ev
    from lrognav.inference.onnx_model import ModelLoadError

    try:
        ev.check_out_dir(args.out)
    except ev.OutDirError as exc:
        raise CliError(str(exc)) from None
    width, height = frame_size(args.size)
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        if args.maps and not args.episodes_dir:
            raise CliError("--maps and --episodes-dir go together")
        if args.episodes_dir:
            jobs = ev.semexp_jobs(args.maps, args.episodes_dir, args.rooms_dir, args.episodes)
            on = f" on {args.maps}" if args.maps else ""
            source = f"SemExp episodes in {args.episodes_dir}{on}"
        else:
            n = args.episodes if args.episodes is not None else 200
            jobs = ev.procedural_jobs(n, args.seed, args.per_house)
            source = f"{n} episodes on procedural houses {args.seed}..{args.seed + len(jobs) - 1} ({args.per_house} per house, sampler seed {args.seed})"
    except (FileNotFoundError, ValueError) as exc:
        raise CliError(str(exc)) from None
    from lrognav.cli.house_args import data_dir_from_args

    data_dir = data_dir_from_args(args)
    try:
        cfg = ev.EvalConfig(
            method=args.method,
            perception=args.perception,
            perception_settings=perception_settings(args),
            rooms=args.rooms,
            rooms_model_path=args.rooms_model,
            data_dir=str(data_dir) if data_dir else None,
            seed=args.seed,
            width=width,
            height=height,
            max_steps=args.max_steps,
            map_size_cells=args.map_size_cells,
            map_fit=not getattr(args, "no_map_fit", False),
            failure_pictures=not args.no_failure_pictures,
            model_path=args.model_path,
            policy_settings=tuple(key_values(args.policy_set, "--policy-set")),
            appearance=args.appearance,
            start_snap_m=args.start_snap_m,
            **({"height_band": args.height_band} if args.height_band else {}),
            **({"category_profile": args.category_profile} if args.category_profile else {}),
        )
    except ValueError as exc:
        raise CliError(str(exc)) from None
    method = args.method
    fallback = cfg.model_fallback_reason()
    if fallback is not None:
        if not args.allow_fallback:
            raise CliError(
                f"--method {args.method} cannot run its model: {ev.one_line(fallback)} (pass "
                "--allow-fallback to explore with FBE instead)"
            )
        method = ev.FALLBACK_METHOD
        print(f"{args.method}: {ev.one_line(fallback)}; running FBE ({method})", file=sys.stderr)
    total = sum(len(j.episode_indices) for j in jobs)
    from tqdm import tqdm

    existing, skipped = ev.read_rows(args.out)
    _report_skipped(args.out, skipped)
    existing = [r for r in existing if r.scored]  # episodes that raised run again
    bar = tqdm(total=total, unit="ep", desc=method, file=sys.stderr, dynamic_ncols=True)
    bar.update(len(existing))

    def progress(_row, rows) -> None:
        bar.update(1)
        scored = [r for r in rows if r.scored] or rows
        sr = sum(r.success for r in scored) / len(scored)
        spl = sum(r.spl_poni for r in scored) / len(scored)
        bar.set_postfix_str(f"SR {sr * 100:.1f}  SPL(SemExp) {spl * 100:.1f}")

    t0 = time.time()
    try:
        if args.distributed:
            from lrognav.tools.eval_distributed import evaluate_distributed

            rows = list(existing)
            done = frozenset(r.key for r in rows)
            with ev.RowSink(args.out) as sink:

                def take(new) -> None:
                    for row in new:
                        sink.write(row)
                        rows.append(row)
                        progress(row, rows)

                evaluate_distributed(jobs, cfg, take, done, listen=args.listen)
        else:
            rows = ev.evaluate(jobs, cfg, args.out, workers=args.workers, progress=progress)
    except ModelLoadError as exc:
        bar.close()
        raise CliError(str(exc)) from None
    except KeyboardInterrupt:
        bar.close()
        saved = sum(r.scored for r in ev.load_rows(args.out))
        print(
            f"interrupted; {saved} episodes are saved in {args.out} (rerun to resume)",
            file=sys.stderr,
        )
        return 130
    except RuntimeError as exc:
        raise CliError(str(exc)) from None
    finally:
        bar.close()
    errored = [r for r in rows if not r.scored]
    title = f"{method}{' (distributed)' if args.distributed else ''}: {source}"
    try:
        summary = ev.summarize(rows, seed=args.seed)
    except ValueError as exc:
        for r in errored[:10]:
            print(f"  {r.house}/{r.episode_id}: {r.error}", file=sys.stderr)
        raise CliError(f"{title}: {exc}") from None
    print(ev.format_summary(summary, title))
    meta = {
        "method": method,
        "method_requested": args.method,
        "fallback_reason": fallback,
        "perception": args.perception,
        "perception_settings": dict(cfg.perception_settings),
        "rooms": args.rooms,
        "rooms_model_path": args.rooms_model,
        "source": source,
        "distributed": args.distributed,
        "size": args.size,
        "appearance": cfg.appearance,
        "max_steps": args.max_steps,
        "seed": args.seed,
        "height_band": cfg.height_band,
        "category_profile": cfg.category_profile,
        "model_path": cfg.model_path,
        "policy_settings": dict(cfg.policy_settings),
        "start_snap_m": cfg.start_snap_m,
        "rows_skipped": skipped,
        "wall_s": time.time() - t0,
        "metrics": "SemExp: success = STOP within 0.1 m geodesic of the goal cells dilated by 1 m; "
        "spl_semexp: SPL as SemExp and PONI compute it (start distance + 1 m; the rows' "
        "spl_poni); spl_strict: plain geodesic start distance (the rows' spl); DTS to the "
        "dilated goal; error rows are not scored, invalid_start rows are failures",
    }
    path = ev.write_results(rows, summary, meta, args.out)
    procedural = all(j.house_spec.startswith("procedural:") for j in jobs)
    kind = "procedural houses" if procedural else "Gibson floors"
    scored = [r for r in rows if r.scored]
    short = f"{method}, {len(scored)} episodes on {len(jobs)} {kind}"
    ev.category_chart(summary, args.out / "per_category.png", short)
    print(
        f"wrote {path}, {args.out / 'per_category.png'}"
        + (
            f", failures/ ({sum(not r.success for r in scored)})"
            if cfg.failure_pictures and not args.distributed
            else ""
        )
    )
    if errored:
        print(
            f"{len(errored)} episodes raised (listed above); rerun with the same --out to run "
            "them again",
            file=sys.stderr,
        )
        return 1
    return 0

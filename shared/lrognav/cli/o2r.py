"""``lrognav o2r``: build, inspect and check object-to-room (O2R) knowledge matrices.

- ``build``: ask an OpenAI-compatible chat model the positive and negative question per object of
  a vocabulary and write the matrix (answers cached in JSONL, so a rerun sends no request).
- ``stats``: empirical object-room statistics from the research data (3D Scene Graph Gibson
  annotations, Matterport3D co-occurrence counts).
- ``compare``: per-object rank correlation (Spearman, Kendall) of an O2R matrix (the authors'
  Gibson matrix unless ``--llm`` names one) with those statistics; table, JSON, Markdown, heatmaps.
- ``show``: print a matrix and its provenance.

The research data comes from ``--data-dir`` or ``$LROGNAV_DATA_DIR``, nowhere else.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from pathlib import Path
from typing import Any

from lrognav.cli import CliError
from lrognav.cli.house_args import DATA_DIR_ENV


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "o2r",
        help="object-to-room knowledge: build with an LLM, compare with real statistics",
        description="Build, inspect and check object-to-room (O2R) knowledge matrices: "
        "LLM scores of how likely each object is found in each room.",
    )
    commands = parser.add_subparsers(dest="o2r_command", metavar="SUBCOMMAND")
    parser.set_defaults(func=lambda args: _missing_subcommand(parser))

    build = commands.add_parser(
        "build",
        help="ask a chat model the O2R questions and write the matrix",
        description="Ask an OpenAI-compatible chat model (POST {base-url}/chat/completions) the "
        "positive and negative question for every object of a vocabulary, parse the score "
        "blocks (retrying malformed answers) and write positive, negative and score matrices.",
    )
    build.add_argument("--vocab", choices=("gibson", "mp3d"), default="gibson")
    build.add_argument(
        "--base-url",
        help="e.g. http://127.0.0.1:11434/v1 (ollama), http://127.0.0.1:8000/v1 (vLLM)",
    )
    build.add_argument("--model", help="model name as the server knows it")
    build.add_argument(
        "--api-key-env",
        metavar="VAR",
        help="environment variable holding the API key, sent as a bearer token",
    )
    build.add_argument(
        "--cache",
        type=Path,
        metavar="FILE.jsonl",
        help="answer cache (default: the output path with .cache.jsonl)",
    )
    build.add_argument("--out", type=Path, metavar="FILE", help="default: o2r_<vocab>_<model>.json")
    build.add_argument("--dry-run", action="store_true", help="print the prompts and exit")
    build.add_argument("--temperature", type=float, default=0.0)
    build.add_argument(
        "--max-retries", type=int, default=3, help="re-asks per question after a malformed answer"
    )
    build.add_argument("--max-tokens", type=int, default=None, help="answer length limit")
    build.add_argument("--timeout-s", type=float, default=300.0, help="per request")
    build.add_argument(
        "--objects", nargs="+", metavar="NAME", help="only these objects (default: all)"
    )
    build.set_defaults(func=_build)

    stats = commands.add_parser(
        "stats",
        help="empirical object-room statistics from the research data",
        description="Object-room statistics from the 3D Scene Graph Gibson annotations and the "
        "Matterport3D co-occurrence counts, in our vocabularies.",
    )
    _add_data_args(stats)
    stats.add_argument(
        "--out", type=Path, metavar="DIR", help="also write the statistics as JSON and heatmaps"
    )
    stats.set_defaults(func=_stats)

    compare = commands.add_parser(
        "compare",
        help="rank-correlate an O2R matrix with the real statistics",
        description="Per-object Spearman and Kendall correlation over rooms between an O2R "
        "matrix and the real statistics; writes the table (text, JSON, Markdown) and heatmaps.",
    )
    _add_data_args(compare)
    compare.add_argument(
        "--llm",
        type=Path,
        metavar="FILE",
        help="O2R matrix file (default: the authors' Gibson matrix)",
    )
    compare.add_argument(
        "--kind",
        choices=("score", "positive", "negative"),
        default="score",
        help="LLM matrix to rank",
    )
    compare.add_argument("--out", type=Path, required=True, metavar="DIR")
    compare.set_defaults(func=_compare)

    show = commands.add_parser("show", help="print an O2R matrix and its provenance")
    show.add_argument(
        "file", nargs="?", type=Path, help="O2R matrix file (default: the authors' Gibson matrix)"
    )
    show.add_argument("--kind", choices=("score", "positive", "negative"), default="score")
    show.add_argument("--object", help="only this object's rooms, best first")
    show.set_defaults(func=_show)


def _missing_subcommand(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return 2


def _add_data_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--data-dir", type=Path, help=f"research-data root (default: ${DATA_DIR_ENV})"
    )
    parser.add_argument(
        "--min-object-count",
        type=int,
        default=None,
        help="objects with fewer instances are flagged, not correlated (default 20)",
    )
    parser.add_argument(
        "--min-room-count",
        type=int,
        default=None,
        help="room categories with fewer rooms are left out (default 10)",
    )


def _thresholds(args: argparse.Namespace) -> tuple[int, int]:
    from lrognav.knowledge.stats import DEFAULT_MIN_OBJECT_COUNT, DEFAULT_MIN_ROOM_COUNT

    min_objects = (
        DEFAULT_MIN_OBJECT_COUNT if args.min_object_count is None else args.min_object_count
    )
    min_rooms = DEFAULT_MIN_ROOM_COUNT if args.min_room_count is None else args.min_room_count
    if min_objects < 0 or min_rooms < 0:
        raise CliError("--min-object-count and --min-room-count must be >= 0")
    return min_objects, min_rooms


def _data_dir(args: argparse.Namespace) -> Path:
    if args.data_dir is not None:
        path = args.data_dir
    elif os.environ.get(DATA_DIR_ENV):
        path = Path(os.environ[DATA_DIR_ENV])
    else:
        raise CliError(f"no research data: pass --data-dir DIR or set {DATA_DIR_ENV}")
    if not path.is_dir():
        raise CliError(f"research-data directory {path} does not exist")
    return path


def _load_matrix(path: Path | None):
    from lrognav.knowledge.o2r import O2RFormatError, O2RMatrix, load_authors_gibson

    try:
        return load_authors_gibson() if path is None else O2RMatrix.load(path)
    except O2RFormatError as exc:
        raise CliError(str(exc)) from None


def _matrix_label(path: Path | None, matrix: Any) -> str:
    if path is None:
        return "authors' LLM matrix"
    model = matrix.provenance.get("model")
    return f"{path.name} ({model})" if model else path.name


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "-", name).strip("-") or "model"


# ---- build ---------------------------------------------------------------------------------


def _build(args: argparse.Namespace) -> int:
    from lrognav.categories import vocabulary
    from lrognav.knowledge.build import O2RBuildError, Progress, build_matrix, questions
    from lrognav.knowledge.llm import CachedChat, ChatClient, ChatParams, LLMError, ResponseCache

    objects, rooms = vocabulary(args.vocab)
    if args.objects:
        unknown = [o for o in args.objects if o not in objects]
        if unknown:
            raise CliError(
                f"objects {unknown} are not in the {args.vocab} vocabulary: {', '.join(objects)}"
            )
        objects = tuple(o for o in objects if o in args.objects)
    if args.dry_run:
        for question in questions(objects, rooms):
            print(f"===== {question.obj}: {question.kind} =====")
            for message in question.messages:
                print(f"--- {message['role']} ---")
                print(message["content"])
            print()
        print(f"{len(objects) * 2} questions; nothing was sent", file=sys.stderr)
        return 0
    if not args.base_url or not args.model:
        raise CliError("--base-url and --model are required (or use --dry-run)")
    if args.max_retries < 0:
        raise CliError(f"--max-retries must be >= 0, got {args.max_retries}")
    api_key = None
    if args.api_key_env:
        api_key = os.environ.get(args.api_key_env)
        if not api_key:
            raise CliError(f"environment variable {args.api_key_env} (--api-key-env) is not set")
    try:
        params = ChatParams(temperature=args.temperature, max_tokens=args.max_tokens)
        client = ChatClient(args.base_url, args.model, api_key=api_key, timeout_s=args.timeout_s)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    out = args.out or Path(f"o2r_{args.vocab}_{_safe(args.model)}.json")
    cache_path = args.cache or out.with_name(out.stem + ".cache.jsonl")
    cache = ResponseCache(cache_path)
    if cache.skipped_lines:
        lines = ", ".join(str(n) for n in cache.skipped_lines[:5])
        print(
            f"warning: {cache_path}: skipped {len(cache.skipped_lines)} unreadable lines ({lines}); "
            "their questions are asked again",
            file=sys.stderr,
        )
    chat = CachedChat(client, cache)
    print(
        f"asking {args.model} at {client.url}: {len(objects)} objects x 2 questions over "
        f"{len(rooms)} rooms; cache {cache_path} ({len(cache)} answers)",
        file=sys.stderr,
    )

    def report(progress: Progress) -> None:
        parts = []
        for answer in (progress.positive, progress.negative):
            note = f"{answer.attempts} attempt{'s' if answer.attempts > 1 else ''}"
            if answer.cached_attempts:
                note += f", {answer.cached_attempts} cached"
            parts.append(f"{answer.kind} {note}")
        score = {r: progress.positive.scores[r] - progress.negative.scores[r] for r in rooms}
        best = sorted(score.items(), key=lambda item: -item[1])[:3]
        top = ", ".join(f"{r} {s:+.2f}" for r, s in best)
        print(
            f"[{progress.index}/{progress.total}] {progress.obj}: {'; '.join(parts)}; top: {top}",
            file=sys.stderr,
            flush=True,
        )

    try:
        matrix = build_matrix(
            chat,
            args.vocab,
            params,
            max_retries=args.max_retries,
            base_url=args.base_url,
            progress=report,
            objects=None if not args.objects else objects,
        )
    except (LLMError, O2RBuildError) as exc:
        raise CliError(f"{exc} (answers so far are cached in {cache_path})") from None
    matrix.save(out)
    print(
        f"wrote {out}: {len(matrix.objects)} objects x {len(matrix.rooms)} rooms; "
        f"{chat.requests_sent} requests sent, {chat.cache_hits} answers from the cache",
        file=sys.stderr,
    )
    return 0


# ---- stats / compare -----------------------------------------------------------------------


def _load_sources(data_dir: Path) -> list[Any]:
    from lrognav.knowledge.stats import DataNotFoundError, load_all

    try:
        return load_all(data_dir)
    except DataNotFoundError as exc:
        raise CliError(str(exc)) from None


def _stats(args: argparse.Namespace) -> int:
    import numpy as np

    min_objects, min_rooms = _thresholds(args)
    sources = _load_sources(_data_dir(args))
    for source in sources:
        p = source.provenance
        print(
            f"{source.title}: {p['rooms']} rooms, {p['object_instances']} object instances of "
            f"{len(source.objects)} {source.vocabulary} objects in {len(source.rooms)} room categories"
        )
        left_out = p.get("room_categories_left_out") or p.get("data_rooms_left_out") or {}
        if left_out:
            print(
                "  room categories left out: "
                + ", ".join(f"{k} ({v})" for k, v in left_out.items())
            )
        rate = source.statistic("instances_per_room")
        width = max(len(o) for o in source.objects)
        for i, obj in enumerate(source.objects):
            n = int(source.instance_counts[i].sum())
            usable = source.room_counts >= min_rooms
            order = [j for j in np.argsort(-np.nan_to_num(rate[i], nan=-1.0)) if usable[j]][:3]
            top = ", ".join(f"{source.rooms[j]} {rate[i, j]:.2f}" for j in order if rate[i, j] > 0)
            flag = f"  [only {n} instances < {min_objects}]" if n < min_objects else ""
            print(f"  {obj.ljust(width)} {n:6d}  per room: {top or '-'}{flag}")
        print()
    if args.out is not None:
        from lrognav.knowledge import plots

        args.out.mkdir(parents=True, exist_ok=True)
        for source in sources:
            path = args.out / f"stats_{source.name}.json"
            path.write_text(json.dumps(source.to_json_dict(), indent=1) + "\n", encoding="utf-8")
            print(f"wrote {path}")
            for statistic in source.statistics:
                png = plots.stats_heatmap(
                    source, statistic, args.out / f"heatmap_{source.name}_{statistic}.png"
                )
                print(f"wrote {png}")
    return 0


def _compare(args: argparse.Namespace) -> int:
    from lrognav.knowledge import plots
    from lrognav.knowledge.stats import (
        PRIMARY_STATISTIC,
        compare_all,
        format_markdown,
        format_table,
        matrix_vocabulary,
        summary_json,
    )

    matrix = _load_matrix(args.llm)
    vocabulary = matrix_vocabulary(matrix)
    if vocabulary is None:
        raise CliError(
            f"{args.llm}: its rooms are neither the gibson nor the mp3d vocabulary, so no real "
            "statistics match it"
        )
    min_objects, min_rooms = _thresholds(args)
    sources = _load_sources(_data_dir(args))
    label = _matrix_label(args.llm, matrix)
    comparisons = compare_all(
        matrix,
        sources,
        kind=args.kind,
        min_object_count=min_objects,
        min_room_count=min_rooms,
        llm_name=label,
    )
    if not comparisons:
        raise CliError(f"no real statistics share objects with {label} ({vocabulary} vocabulary)")
    print(format_table(comparisons))
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    written = []
    extra = {
        "llm": label,
        "llm_file": str(args.llm) if args.llm else "lrognav/data/gibson_o2r_authors.json",
        "llm_provenance": matrix.provenance,
        "vocabulary": vocabulary,
    }
    path = out / "o2r_comparison.json"
    path.write_text(json.dumps(summary_json(comparisons, extra), indent=1) + "\n", encoding="utf-8")
    written.append(path)
    path = out / "o2r_comparison.md"
    path.write_text(format_markdown(comparisons), encoding="utf-8")
    written.append(path)
    for kind in ("score", "positive", "negative"):
        written.append(
            plots.matrix_heatmap(matrix, out / f"heatmap_llm_{kind}.png", f"{label}: {kind}", kind)
        )
    by_name = {s.name: s for s in sources}
    for comparison in comparisons:
        source = by_name[comparison.dataset]
        stem = f"{source.name}_{comparison.statistic}"
        written.append(
            plots.stats_heatmap(source, comparison.statistic, out / f"heatmap_{stem}.png")
        )
        # One side-by-side figure per dataset, for the statistic the table's top rooms use.
        if comparison.statistic == PRIMARY_STATISTIC:
            written.append(
                plots.comparison_figure(matrix, source, comparison, out / f"compare_{stem}.png")
            )
    print()
    for path in written:
        print(f"wrote {path}")
    return 0


# ---- show ----------------------------------------------------------------------------------


def _show(args: argparse.Namespace) -> int:
    matrix = _load_matrix(args.file)
    label = _matrix_label(args.file, matrix)
    print(f"{label}: {len(matrix.objects)} objects x {len(matrix.rooms)} rooms, {args.kind}")
    for key, value in matrix.provenance.items():
        if key in ("prompts", "names_shown", "attempts", "answer_errors"):
            continue
        print(f"  {key}: {value}")
    if args.object:
        try:
            ranked = matrix.ranked_rooms(args.object, args.kind)
        except KeyError as exc:
            raise CliError(str(exc.args[0])) from None
        for room, value in ranked:
            print(f"  {room:20s} {value:+.2f}")
        return 0
    values = matrix.matrix(args.kind)
    short = [r.replace("_room", "").replace("_", " ")[:7] for r in matrix.rooms]
    width = max(len(o) for o in matrix.objects)
    print(" " * width + " " + " ".join(f"{s:>7s}" for s in short))
    for obj, row in zip(matrix.objects, values, strict=True):
        print(f"{obj.ljust(width)} " + " ".join(f"{v:+7.2f}" for v in row))
    return 0

"""``lrognav dataset``: build, inspect and draw PONI-style training datasets.

- ``build``: partial-map samples with object, area and O2R frontier labels and the extra
  modalities, from ``--houses procedural:0-99 | gibson-train | gibson:NAME ...``, sharded into
  ``--out DIR`` by ``--workers K`` processes; rerunning the same command finishes a build.
- ``info``: what a dataset folder holds (plan, houses, config, size, progress).
- ``show``: draw one sample (input map, the three label maps, frontiers, agent) to a PNG.

Gibson houses read the research data from ``--data-dir`` or ``$LROGNAV_DATA_DIR`` (or explicit
``--maps`` / ``--rooms-dir``), nowhere else.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from lrognav.cli import CliError


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "dataset",
        help="build, inspect and draw PONI-style training datasets",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    commands = parser.add_subparsers(dest="dataset_command", metavar="SUBCOMMAND")
    parser.set_defaults(func=lambda args: _missing_subcommand(parser))

    build = commands.add_parser(
        "build",
        help="generate samples into a dataset folder (parallel, resumable)",
        description="Generate PONI-style partial-map samples with frontier labels. A sample "
        "depends only on the seed, the house and its index, so rerunning the same command "
        "skips the shards already written and gives the same bytes.",
    )
    build.add_argument(
        "--houses",
        nargs="+",
        required=True,
        metavar="SPEC",
        help="procedural:SEED, procedural:A-B (inclusive), gibson:NAME, gibson-train "
        "(every scene of the SemExp maps file), gibson-training (its 20 training floors) or "
        "gibson-development (the 5 development floors no model trains on); several allowed",
    )
    build.add_argument("--samples", type=int, required=True, metavar="N", help="samples in total")
    build.add_argument("--out", type=Path, required=True, metavar="DIR", help="dataset folder")
    build.add_argument("--workers", type=int, default=1, metavar="K", help="processes (default 1)")
    build.add_argument("--seed", type=int, default=0, metavar="S", help="dataset seed (default 0)")
    build.add_argument(
        "--d-max-m",
        type=float,
        default=10.0,
        help="object-potential cut-off (default 10, the authors' Gibson code; the paper says 5)",
    )
    build.add_argument(
        "--area-norm-m2",
        type=float,
        default=None,
        help="normalise the area potential by this constant (PONI MP3D: 40) instead of half "
        "the floor area in the crop",
    )
    build.add_argument(
        "--top-k-rooms", type=int, default=3, help="LLM rooms per object (default 3)"
    )
    build.add_argument(
        "--samples-per-shard", type=int, default=100, metavar="N", help="default 100"
    )
    build.add_argument(
        "--o2r",
        type=Path,
        default=None,
        metavar="FILE",
        help="O2R matrix JSON (default: the authors' Gibson matrix shipped with lrognav)",
    )
    build.add_argument(
        "--cache-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="per-house FMM distance cache (default OUT/cache/distances)",
    )
    build.add_argument(
        "--maps", type=Path, default=None, metavar="FILE", help="SemExp train_info.pbz2"
    )
    build.add_argument(
        "--rooms-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="folder of 3D Scene Graph NAME.scn",
    )
    build.add_argument(
        "--data-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="research-data root (default $LROGNAV_DATA_DIR)",
    )
    build.add_argument("--no-progress", action="store_true", help="no progress bar")
    build.set_defaults(func=_build)

    info = commands.add_parser(
        "info", help="summarise a dataset folder", description="Summarise a dataset folder."
    )
    info.add_argument("dir", type=Path, metavar="DIR")
    info.add_argument("--json", action="store_true", help="print one JSON object")
    info.set_defaults(func=_info)

    cache = commands.add_parser(
        "cache",
        help="reduce built datasets to a training cache at the network's resolution",
        description="Reduce one or more built datasets to a training cache: the partial maps, "
        "labels and masks at the network's input size, stored flat so that training reads an "
        "example in under a millisecond instead of decoding a 480 x 480 sample (~15 ms).",
    )
    cache.add_argument("datasets", type=Path, nargs="+", metavar="DATASET_DIR")
    cache.add_argument("--out", type=Path, required=True, metavar="DIR", help="cache folder")
    cache.add_argument(
        "--input-size",
        type=int,
        default=96,
        metavar="CELLS",
        help="network input side in cells (tiny, poni: 96; base: 384)",
    )
    cache.add_argument("--workers", type=int, default=2, metavar="K", help="processes (default 2)")
    cache.add_argument(
        "--o2r-labels",
        choices=("score", "positive", "negative"),  # lrognav.models.config.O2R_LABELS
        default="score",
        help="O2R labels and llm tokens from the score positive - negative (default, what the "
        "datasets store), the positive prompt alone or the negative one as -negative, remade "
        "from the rooms (for `lrognav train --ablation o2r-pos` / `o2r-neg`)",
    )
    cache.add_argument(
        "--o2r-outside",
        choices=("nearest", "zero"),  # lrognav.learning.cache.O2R_OUTSIDE
        default="nearest",
        help="O2R labels of frontier cells outside every room box: the nearest room's within "
        "--o2r-fill-m, the rest unlabelled (default), or 0 as the release",
    )
    cache.add_argument(
        "--o2r-fill-m",
        type=float,
        default=2.0,
        metavar="M",
        help="how far a frontier cell takes its nearest room's O2R label (default 2 m)",
    )
    cache.add_argument("--no-progress", action="store_true", help="no progress bar")
    cache.set_defaults(func=_cache)

    predict = commands.add_parser(
        "predict",
        help="score an exported goal predictor on a cache and draw its potentials",
        description="Run an exported ONNX goal predictor (onnxruntime) on examples of a training "
        "cache: per-head errors on the frontier cells, how good the frontier it would pick is, "
        "and a picture of the predicted potentials beside their labels.",
    )
    predict.add_argument("cache", type=Path, metavar="CACHE_DIR")
    predict.add_argument("--model", type=Path, required=True, metavar="MODEL.onnx")
    predict.add_argument("--examples", type=int, default=500, help="examples scored (default 500)")
    predict.add_argument("--out", type=Path, default=None, metavar="PNG", help="draw 4 examples")
    predict.add_argument(
        "--zero-room-map",
        action="store_true",
        help="feed the room map as zeros (what a room_map model gets from the rest alone)",
    )
    predict.add_argument("--json", action="store_true", help="print one JSON object")
    predict.set_defaults(func=_predict)

    show = commands.add_parser(
        "show",
        help="draw one sample to a PNG",
        description="Draw one sample: partial input map with path, frontiers and agent; complete "
        "map; object, area and O2R potentials; frontiers and label support.",
    )
    show.add_argument("dir", type=Path, metavar="DIR")
    show.add_argument("sample_id", type=int, metavar="SAMPLE_ID")
    show.add_argument("--out", type=Path, required=True, metavar="PNG")
    show.add_argument(
        "--category",
        default=None,
        help="object whose potentials are drawn (default: the goal category with the "
        "strongest one)",
    )
    show.set_defaults(func=_show)


def _missing_subcommand(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return 2


def _build(args: argparse.Namespace) -> int:
    import numpy as np

    from lrognav.cli.house_args import data_dir_from_args
    from lrognav.learning.complete import HouseMapsError
    from lrognav.learning.config import DatasetConfig
    from lrognav.learning.dataset import (
        DatasetBuildError,
        HousePaths,
        build_dataset,
        expand_house_specs,
    )
    from lrognav.learning.storage import DatasetError

    for flag, value in (
        ("--samples", args.samples),
        ("--workers", args.workers),
        ("--samples-per-shard", args.samples_per_shard),
    ):
        if value <= 0:
            raise CliError(f"{flag} must be positive, got {value}")
    try:
        config = DatasetConfig(
            d_max_m=args.d_max_m, area_norm_m2=args.area_norm_m2, top_k_rooms=args.top_k_rooms
        )
    except ValueError as exc:
        raise CliError(str(exc)) from None
    paths = HousePaths(maps=args.maps, rooms_dir=args.rooms_dir, data_dir=data_dir_from_args(args))
    score = provenance = None
    if args.o2r is not None:
        from lrognav.knowledge.o2r import O2RFormatError, O2RMatrix

        try:
            matrix = O2RMatrix.load(args.o2r)
            matrix.check_vocabulary("gibson")
        except (OSError, ValueError, O2RFormatError) as exc:
            raise CliError(f"--o2r {args.o2r}: {exc}") from None
        score, provenance = np.asarray(matrix.score), {"file": str(args.o2r), **matrix.provenance}
    try:
        specs = expand_house_specs(args.houses, paths)
        print(
            f"building {args.samples} samples from {len(specs)} houses into {args.out} with "
            f"{args.workers} worker(s), seed {args.seed}; config {json.dumps(config.to_dict())}",
            flush=True,
        )
        result = build_dataset(
            args.out,
            specs,
            args.samples,
            seed=args.seed,
            config=config,
            o2r_score=score,
            o2r_provenance=provenance,
            workers=args.workers,
            samples_per_shard=args.samples_per_shard,
            paths=paths,
            cache_dir=args.cache_dir,
            progress=not args.no_progress,
            log=lambda msg: print(msg, file=sys.stderr, flush=True),
        )
    except (DatasetBuildError, DatasetError, HouseMapsError) as exc:
        raise CliError(str(exc)) from None
    rate = result.samples_per_second
    print(
        f"done: {result.n_samples} samples ({result.n_generated} generated, {result.n_resumed} "
        f"resumed) in {result.shards} shards, {result.bytes / 1e6:.1f} MB, config hash "
        f"{result.config_hash}; houses prepared in {result.prepare_seconds:.1f} s, samples in "
        f"{result.sample_seconds:.1f} s ({rate:.1f} samples/s)"
    )
    if result.skipped_houses:
        print(
            f"skipped {len(result.skipped_houses)} houses: "
            + "; ".join(h["error"] for h in result.skipped_houses)
        )
    return 0


def _cache(args: argparse.Namespace) -> int:
    from lrognav.inference.inputs import InputSpec
    from lrognav.learning.cache import CacheError, build_cache

    if args.workers <= 0:
        raise CliError(f"--workers must be positive, got {args.workers}")
    for directory in args.datasets:
        if not directory.is_dir():
            raise CliError(f"dataset folder not found: {directory}")
    try:
        spec = InputSpec(input_size_cells=args.input_size)
        out = build_cache(
            args.datasets,
            args.out,
            spec,
            workers=args.workers,
            progress=not args.no_progress,
            o2r_labels=args.o2r_labels,
            o2r_outside=args.o2r_outside,
            o2r_fill_m=args.o2r_fill_m,
        )
    except (CacheError, ValueError) as exc:
        raise CliError(str(exc)) from None
    meta = json.loads((out / "meta.json").read_text())
    size = sum(p.stat().st_size for p in out.glob("*.npy"))
    print(
        f"cache {out}: {meta['examples']} examples at {spec.input_size_cells}^2 "
        f"({spec.cell_m:.3f} m cells) from {len(meta['sources'])} dataset(s), {size / 1e6:.0f} MB"
        f", {meta.get('o2r_labels', 'score')} O2R labels"
    )
    return 0


def _predict(args: argparse.Namespace) -> int:
    import numpy as np

    from lrognav.inference.onnx_model import ModelLoadError, ModelRunError, OnnxPotentialModel
    from lrognav.learning.cache import CacheError, TrainingCache
    from lrognav.learning.predictions import draw_predictions, head_errors

    if args.examples <= 0:
        raise CliError(f"--examples must be positive, got {args.examples}")
    try:
        cache = TrainingCache(args.cache)
        model = OnnxPotentialModel.load(args.model)
    except (CacheError, ModelLoadError) as exc:
        raise CliError(str(exc)) from None
    if model.spec.input_size_cells != cache.spec.input_size_cells:
        raise CliError(
            f"{args.model} reads {model.spec.input_size_cells}^2 inputs, the cache holds "
            f"{cache.spec.input_size_cells}^2"
        )
    n = min(args.examples, len(cache))
    indices = [int(i) for i in np.linspace(0, len(cache) - 1, n).round().astype(int)]
    try:
        scores = head_errors(model, cache, indices, room_map=not args.zero_room_map)
        if args.out is not None:
            draw_predictions(
                model, cache, indices[:: max(1, n // 4)][:4], args.out, args.model.name
            )
    except (ModelRunError, ValueError) as exc:
        raise CliError(str(exc)) from None
    if args.json:
        print(json.dumps(scores))
    else:
        print(
            f"{args.model.name} on {args.cache}: "
            + ", ".join(
                f"{k} {v:.4f}" if isinstance(v, float) else f"{k} {v}" for k, v in scores.items()
            )
        )
        if args.out is not None:
            print(f"wrote {args.out}")
    return 0


def _info(args: argparse.Namespace) -> int:
    from lrognav.learning.storage import SHARDS_DIR, DatasetError, DatasetReader

    try:
        reader = DatasetReader(args.dir)
    except DatasetError as exc:
        raise CliError(str(exc)) from None
    m = reader.manifest
    shard_bytes = sum(p.stat().st_size for p in (args.dir / SHARDS_DIR).glob("*.lrs"))
    summary = {
        "dir": str(args.dir),
        "complete": bool(m.get("complete")) and reader.complete,
        "samples_planned": m["n_samples"],
        "samples_present": len(reader),
        "config_hash": m["config_hash"],
        "seed": m["seed"],
        "houses": len(m["houses"]),
        "skipped_houses": [h["spec"] for h in m.get("skipped_houses", [])],
        "houses_without_rooms": [h["name"] for h in m["houses"] if not h.get("has_rooms")],
        "shards": len(m["shards"]),
        "bytes": shard_bytes,
        "config": m["config"],
        "build_log": m.get("build_log", []),
    }
    if args.json:
        print(json.dumps(summary))
        return 0
    state = "complete" if summary["complete"] else "incomplete"
    print(
        f"{args.dir}: {state}, {summary['samples_present']} of {summary['samples_planned']} "
        f"samples, {summary['shards']} shards, {shard_bytes / 1e6:.1f} MB"
    )
    print(
        f"config hash {summary['config_hash']}, seed {summary['seed']}, {summary['houses']} houses"
    )
    if summary["houses_without_rooms"]:
        print(
            "houses without room annotations (O2R labels zero): "
            + ", ".join(summary["houses_without_rooms"])
        )
    if summary["skipped_houses"]:
        print(f"skipped houses: {', '.join(summary['skipped_houses'])}")
    print("config: " + ", ".join(f"{k}={v}" for k, v in summary["config"].items()))
    for entry in summary["build_log"]:
        print(f"build: {json.dumps(entry)}")
    return 0


def _show(args: argparse.Namespace) -> int:
    from lrognav.learning.draw import draw_sample
    from lrognav.learning.storage import DatasetError, DatasetReader

    if args.out.suffix.lower() != ".png":
        raise CliError(f"--out must end in .png, got {args.out}")
    try:
        sample = DatasetReader(args.dir).read(args.sample_id)
        out = draw_sample(sample, args.out, args.category)
    except (DatasetError, ValueError) as exc:
        raise CliError(str(exc)) from None
    m = sample.modalities
    print(
        f"wrote {out}: sample {sample.sample_id} of {sample.house}, "
        f"{int(sample.support.sum())} label cells, agent room {m.agent_room}"
    )
    return 0

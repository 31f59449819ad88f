"""Segmenter benchmark: per-frame time of each segmenter backend at 160x120 and 640x480.

The backends are those of :data:`lrognav.stages.BACKENDS` (segmenter kind). A backend whose
settings name a model file (a field ending in ``model_path``) runs only when one is given
(``--model NAME=FILE``, or the maskrcnn options below); otherwise it is listed as skipped. Each
runs on frames the simulator renders of a procedural house at both sizes (``gt`` reads their
ground-truth labels, the learned backends their RGB); ``--frames`` timed frames after one
warm-up, median reported.

For ``rednet`` (the shipped model unless ``--model rednet=FILE``) the backend, and its network
alone in onnxruntime and in torch eager (the ``--rednet-config`` network, random weights, when
its input is the model's). Then the served size (``--served``, default 160x120, the camera's):
the ``--rednet-config`` network with random weights at that size (each side rounded up to a
multiple of 32, the five stride-2 stages: 160x128), exported here, timed as the backend on a
served frame, alone in onnxruntime and alone in torch eager, rows ``rednet (served)``; the
time per frame the segmenter would cost at that size, whatever the shipped model's size.
For ``maskrcnn`` the whole backend (resize, onnxruntime, pasting, labels) is timed, and its
network alone in onnxruntime and in torch eager (torchvision's modules, the same weights, the
same network-size input), with the ratio eager / onnxruntime, all in one run with ``--threads``
intra-op threads. The model comes from ``--maskrcnn-model FILE.onnx`` (onnxruntime only),
``--maskrcnn-checkpoint FILE.pth`` (exported here; eager too) or ``--maskrcnn-random`` (a
random-weight checkpoint in the published format, exported here: the network's time does not
depend on the weights, the pasting's on how many detections pass the threshold, printed). The
network's input follows the frame (``--min-size`` = the frame's height) unless ``--min-size N``.

    python benchmarks/perception.py --maskrcnn-random [--frames 3] [--threads 1]
    python benchmarks/perception.py --served 160x120 --frames 20     # rednet at the camera's size
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

SIZES: tuple[tuple[int, int], ...] = ((160, 120), (640, 480))  # width, height


def _median_ms(fn, frames: int) -> float:
    fn()  # warm-up: onnxruntime's first run allocates and picks kernels
    times = []
    for _ in range(frames):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def rendered_frames(seed: int) -> dict[tuple[int, int], object]:
    """One simulator frame per size, from the first episode of a procedural house."""
    from lrognav.evaluation import job_episodes, procedural_jobs
    from lrognav.world.simulator import Simulator, SimulatorConfig

    frames = {}
    house, episodes = job_episodes(procedural_jobs(1, seed, 1)[0])
    for width, height in SIZES:
        with Simulator(SimulatorConfig(width=width, height=height, seed=seed)) as sim:
            obs = sim.reset(house, episodes[0])
            frames[(width, height)] = sim.frame(obs)
    return frames


def shipped_rednet() -> Path:
    from lrognav.perception.rednet import default_model_path

    return default_model_path()


def model_fields(entry) -> list[str]:
    return [f.name for f in dataclasses.fields(entry.settings) if f.name.endswith("model_path")]


def maskrcnn_model(args: argparse.Namespace, tmp: Path) -> tuple[Path | None, Path | None]:
    """(onnx file, checkpoint or None) for maskrcnn, exporting where asked."""
    if args.maskrcnn_model:
        return Path(args.maskrcnn_model), args.maskrcnn_checkpoint
    checkpoint = args.maskrcnn_checkpoint
    if checkpoint is None and not args.maskrcnn_random:
        return None, None
    import torch

    from lrognav.models.maskrcnn import write_random_checkpoint
    from lrognav.training.export import export_maskrcnn

    torch.set_num_threads(args.threads)
    if checkpoint is None:
        checkpoint = write_random_checkpoint(tmp / "random-maskrcnn.pth")
    out = tmp / "maskrcnn.onnx"
    t0 = time.perf_counter()
    card = export_maskrcnn(checkpoint, out)
    print(
        f"exported {checkpoint.name} in {time.perf_counter() - t0:.0f} s; parity {card['parity']}"
    )
    return out, Path(checkpoint)


def maskrcnn_rows(onnx_path: Path, checkpoint: Path | None, frames, args) -> list[str]:
    from lrognav import stages
    from lrognav.perception.maskrcnn import INPUT_NAME, network_size

    eager = None
    if checkpoint is not None:
        try:
            import torch

            from lrognav.models.maskrcnn import ExportableMaskRcnn, load_checkpoint
        except ImportError as exc:
            print(f"maskrcnn: no torch eager column ({exc})")
        else:
            torch.set_num_threads(args.threads)
            eager = ExportableMaskRcnn(load_checkpoint(checkpoint)).eval()
    rows = []
    for (width, height), frame in frames.items():
        min_size = args.min_size or height
        seg = stages.build(
            "segmenter",
            "maskrcnn",
            {
                "maskrcnn_model_path": str(onnx_path),
                "threads": args.threads,
                "maskrcnn_min_size": min_size,
            },
        )
        backend_ms = _median_ms(lambda s=seg, f=frame: s.segment(f), args.frames)
        detections = seg.detect(frame.rgb)
        kept = int((detections.scores > seg.score_threshold).sum())
        net_h, net_w = network_size(height, width, min_size, seg.max_size)
        image = np.random.default_rng(0).random((1, 3, net_h, net_w), dtype=np.float32)
        session = seg.model.session
        feed = {INPUT_NAME: image}
        ort_ms = _median_ms(lambda s=session, f=feed: s.run(None, f), args.frames)
        if eager is not None:
            import torch

            tensor = torch.from_numpy(image)

            def run_eager(tensor=tensor) -> None:
                with torch.inference_mode():
                    eager(tensor)

            eager_ms = _median_ms(run_eager, args.frames)
            eager_cells = f"{eager_ms:.0f} | {eager_ms / ort_ms:.2f}x"
        else:
            eager_cells = "- | -"
        rows.append(
            f"| maskrcnn | {width}x{height} | {net_w}x{net_h} | {backend_ms:.0f} | {ort_ms:.0f} | "
            f"{eager_cells} | {len(detections.scores)} ({kept} > {seg.score_threshold}) |"
        )
        print(rows[-1], flush=True)
    return rows


def rednet_rows(settings: dict, frames, args) -> list[str]:
    """The rednet backend, and its network alone in onnxruntime and in torch eager (the
    ``--rednet-config`` network with random weights: its time does not depend on them)."""
    from lrognav import stages

    eager = None
    try:
        import torch

        from lrognav.models.rednet import RedNetSegmenter, build_rednet
    except ImportError as exc:
        print(f"rednet: no torch eager column ({exc})")
    else:
        torch.set_num_threads(args.threads)
        torch.manual_seed(args.seed)
        eager = RedNetSegmenter(build_rednet(args.rednet_config)).eval()
    rows = []
    for (width, height), frame in frames.items():
        seg = stages.build("segmenter", "rednet", {"threads": args.threads, **settings})
        backend_ms = _median_ms(lambda s=seg, f=frame: s.segment(f), args.frames)
        rng = np.random.default_rng(args.seed)
        feed = {
            "rgb": (255 * rng.random((1, 3, seg.height, seg.width))).astype(np.float32),
            "depth_m": (5 * rng.random((1, 1, seg.height, seg.width))).astype(np.float32),
        }
        ort_ms = _median_ms(lambda s=seg.session, f=feed: s.run(None, f), args.frames)
        eager_cells = "- | -"
        if eager is not None and eager.net.config.input_width == seg.width:
            import torch

            tensors = [torch.from_numpy(feed[k]) for k in ("rgb", "depth_m")]

            def run_eager(tensors=tensors) -> None:
                with torch.inference_mode():
                    eager(*tensors)

            eager_ms = _median_ms(run_eager, args.frames)
            eager_cells = f"{eager_ms:.2f} | {eager_ms / ort_ms:.2f}x"
        rows.append(
            f"| rednet | {width}x{height} | {seg.width}x{seg.height} | {backend_ms:.2f} | "
            f"{ort_ms:.2f} | {eager_cells} | - |"
        )
        print(rows[-1], flush=True)
    return rows


def served_network_size(width: int, height: int) -> tuple[int, int]:
    """The network input for a ``width`` x ``height`` frame: each side up to a multiple of 32."""
    return -(-width // 32) * 32, -(-height // 32) * 32


def served_rednet_rows(served: tuple[int, int], tmp: Path, args) -> list[str]:
    """The ``--rednet-config`` network at the served size, exported here with random weights:
    backend, onnxruntime and torch eager per frame (see the module doc)."""
    try:
        import torch

        from lrognav.models.rednet import RedNetSegmenter, build_rednet, rednet_config
        from lrognav.training.export import export_rednet
    except ImportError as exc:
        print(f"rednet (served): skipped, needs torch to export ({exc})")
        return []
    from lrognav import stages
    from lrognav.world.simulator import Simulator, SimulatorConfig

    width, height = served
    net_w, net_h = served_network_size(width, height)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    net = build_rednet(
        rednet_config(args.rednet_config, input_width=net_w, input_height=net_h)
    ).eval()
    path = tmp / f"rednet-served-{net_w}x{net_h}.onnx"
    export_rednet(net, path, {"note": "random weights, benchmarks/perception.py"})
    from lrognav.evaluation import job_episodes, procedural_jobs

    house, episodes = job_episodes(procedural_jobs(1, args.seed, 1)[0])
    with Simulator(SimulatorConfig(width=width, height=height, seed=args.seed)) as sim:
        frame = sim.frame(sim.reset(house, episodes[0]))
    seg = stages.build("segmenter", "rednet", {"model_path": str(path), "threads": args.threads})
    backend_ms = _median_ms(lambda: seg.segment(frame), args.frames)
    rng = np.random.default_rng(args.seed)
    feed = {
        "rgb": (255 * rng.random((1, 3, net_h, net_w))).astype(np.float32),
        "depth_m": (5 * rng.random((1, 1, net_h, net_w))).astype(np.float32),
    }
    ort_ms = _median_ms(lambda: seg.session.run(None, feed), args.frames)
    eager = RedNetSegmenter(net).eval()
    tensors = [torch.from_numpy(feed[k]) for k in ("rgb", "depth_m")]

    def run_eager() -> None:
        with torch.inference_mode():
            eager(*tensors)

    eager_ms = _median_ms(run_eager, args.frames)
    params = sum(p.numel() for p in net.parameters())
    row = (
        f"| rednet (served, {args.rednet_config}, {params / 1e6:.1f} M) | {width}x{height} | "
        f"{net_w}x{net_h} | {backend_ms:.2f} | {ort_ms:.2f} | {eager_ms:.2f} | "
        f"{eager_ms / ort_ms:.2f}x | - |"
    )
    print(row, flush=True)
    return [row]


def generic_rows(entry, settings: dict, frames, args) -> list[str]:
    from lrognav import stages

    rows = []
    for (width, height), frame in frames.items():
        seg = stages.build("segmenter", entry.name, {"threads": args.threads, **settings})
        ms = _median_ms(lambda s=seg, f=frame: s.segment(f), args.frames)
        rows.append(f"| {entry.name} | {width}x{height} | - | {ms:.2f} | - | - | - | - |")
        print(rows[-1], flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=3, help="timed frames per case (3)")
    parser.add_argument("--threads", type=int, default=1, help="intra-op threads of both (1)")
    parser.add_argument("--min-size", type=int, default=0, help="network short side (frame's)")
    parser.add_argument("--maskrcnn-model", default=None, metavar="FILE.onnx")
    parser.add_argument("--maskrcnn-checkpoint", type=Path, default=None, metavar="FILE.pth")
    parser.add_argument("--maskrcnn-random", action="store_true", help="random-weight model")
    parser.add_argument(
        "--model",
        action="append",
        default=[],
        metavar="NAME=FILE",
        help="model file of another backend (its *model_path setting)",
    )
    parser.add_argument(
        "--rednet-config", default="small", help="RedNet config of the eager column (small)"
    )
    parser.add_argument(
        "--served",
        default="160x120",
        metavar="WxH",
        help="the frame size the stack serves (the camera's; default 160x120); 'none' skips",
    )
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    served = None
    if args.served.lower() != "none":
        try:
            w, h = (int(v) for v in args.served.lower().split("x"))
        except ValueError:
            parser.error(f"--served wants WxH, got {args.served!r}")
        served = (w, h)
    os.environ.setdefault("MUJOCO_GL", "egl")
    from lrognav import stages

    given = dict(item.split("=", 1) for item in args.model)
    print(
        f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}; "
        f"{args.threads} thread(s), median of {args.frames} frames"
    )
    frames = rendered_frames(args.seed)
    rows = [
        "| backend | frame | network input | backend ms/frame (onnxruntime) | network onnxruntime ms "
        "| network torch eager ms | eager / onnxruntime | detections |",
        "|---|---|---|---|---|---|---|---|",
    ]
    with tempfile.TemporaryDirectory() as tmp:
        for entry in stages.backends("segmenter"):
            fields = model_fields(entry)
            if entry.name == "maskrcnn":
                onnx_path, checkpoint = maskrcnn_model(args, Path(tmp))
                if onnx_path is None:
                    print(
                        "maskrcnn: skipped (no --maskrcnn-model, --maskrcnn-checkpoint or "
                        "--maskrcnn-random)"
                    )
                    continue
                rows += maskrcnn_rows(onnx_path, checkpoint, frames, args)
            elif entry.name == "rednet" and (given.get("rednet") or shipped_rednet().is_file()):
                rows += rednet_rows({fields[0]: given.get("rednet", "")}, frames, args)
            elif fields and entry.name not in given:
                print(f"{entry.name}: skipped (no model file: --model {entry.name}=FILE)")
            else:
                settings = {fields[0]: given[entry.name]} if fields else {}
                rows += generic_rows(entry, settings, frames, args)
        if served is not None:
            rows += served_rednet_rows(served, Path(tmp), args)
    print("\n" + "\n".join(rows))


if __name__ == "__main__":
    main()

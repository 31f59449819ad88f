"""The stage registry: every backend is reachable from every entry point, unknown names are one
clear error, the cards show the table, and no backend is named outside it and its module."""

from __future__ import annotations

import argparse
import ast
import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

from lrognav import messages as m
from lrognav import stages
from lrognav.agent import AgentConfig, ObjectNavAgent
from lrognav.cli import build_parser
from lrognav.config import load_config
from lrognav.evaluation import EvalConfig
from lrognav.inference.onnx_model import ModelLoadError
from lrognav.stages import BACKENDS, Frame, StageKind, UnknownBackendError
from lrognav.tools.demo import DemoConfig

ROOT = Path(__file__).resolve().parents[1]


def _service_config(kind: StageKind):
    if kind == StageKind.SEGMENTER:
        from services.perception.service import PerceptionConfig

        return PerceptionConfig
    if kind == StageKind.GOAL:
        from services.goal_predictor.service import GoalPredictorConfig

        return GoalPredictorConfig
    if kind == StageKind.ROOMS:
        from services.room_clip.service import RoomClipConfig

        return RoomClipConfig
    raise AssertionError(f"no service runs {kind.value} backends")


def _subparser(command: str) -> argparse.ArgumentParser:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[command]


def _required_settings(entry: stages.Backend, tmp_path: Path) -> dict:
    """Settings a backend cannot start without (a model file none is shipped of yet)."""
    if (entry.kind, entry.name) == (StageKind.SEGMENTER, "rednet"):
        from tests.perception.models import export_small_rednet

        path, _, _ = export_small_rednet(tmp_path / "rednet.onnx")
        return {"model_path": str(path)}
    return {}


@pytest.mark.parametrize("entry", BACKENDS, ids=lambda b: f"{b.kind.value}-{b.name}")
def test_every_backend_is_reachable_from_every_entry_point(
    entry: stages.Backend, tmp_path: Path
) -> None:
    # the library: built, and it honours its protocol; a backend that runs a model file only
    # the user can give (maskrcnn, clip) is one clear error naming how to get it without it
    required = _required_settings(entry, tmp_path)
    stage = None
    if (entry.kind, entry.name) == (StageKind.ROOMS, "clip"):
        # no open_clip weights can be shipped: without a model it says how to make one
        with pytest.raises(ModelLoadError, match="export-clip-rooms"):
            stages.build(entry.kind, entry.name)
    else:
        try:
            stage = stages.build(entry.kind, entry.name, required)
        except ModelLoadError as exc:
            assert "model_path" in str(exc)
        else:
            assert isinstance(stage, stages.PROTOCOLS[entry.kind])
    # its service: the environment variable and the flag the card names
    service, setting = stages.SERVICE_OF_KIND[entry.kind]
    cfg_cls = _service_config(entry.kind)
    env = {f"LROGNAV_{service.upper()}_{setting.upper()}": entry.name}
    cfg, _ = load_config(cfg_cls, service, [], env=env)
    assert getattr(cfg, setting) == entry.name
    cfg, _ = load_config(cfg_cls, service, [f"--{setting}", entry.name], env={})
    assert getattr(cfg, setting) == entry.name
    # every settings field of the backend is a field of its service's config
    names = {f.name for f in dataclasses.fields(cfg_cls)}
    assert {f.name for f in dataclasses.fields(entry.settings)} <= names
    if entry.kind == StageKind.ROOMS and entry.name != "clip":
        ObjectNavAgent(AgentConfig(method="lrognav", rooms=entry.name))
    # lrognav eval / lrognav demo, the in-process agent
    flag = {StageKind.GOAL: "--method", StageKind.SEGMENTER: "--perception",
            StageKind.ROOMS: "--rooms"}[entry.kind]  # fmt: skip
    for command in ("eval", "demo"):
        argv = [flag, entry.name] + (["--out", "x"] if command == "eval" else [])
        ns = _subparser(command).parse_args(argv)
        assert getattr(ns, flag.lstrip("-")) == entry.name
        assert entry.name in _subparser(command).format_help()
    field_name = {StageKind.GOAL: "method", StageKind.SEGMENTER: "perception",
                  StageKind.ROOMS: "rooms"}[entry.kind]  # fmt: skip
    EvalConfig(**{field_name: entry.name})
    DemoConfig(**{field_name: entry.name})
    if entry.kind != StageKind.ROOMS and stage is not None:
        agent_field = {StageKind.GOAL: "method", StageKind.SEGMENTER: "segmenter"}[entry.kind]
        settings_field = {
            StageKind.GOAL: "policy_settings",
            StageKind.SEGMENTER: "segmenter_settings",
        }
        ObjectNavAgent(
            AgentConfig(**{agent_field: entry.name, settings_field[entry.kind]: required})
        )
    # the contract card
    card = (ROOT / "services" / service / "README.md").read_text()
    assert f"| `{entry.name}` |" in card


@pytest.mark.parametrize("kind", [StageKind.SEGMENTER, StageKind.GOAL])
def test_an_unknown_backend_is_one_error_listing_the_known(kind: StageKind) -> None:
    known = ", ".join(stages.backend_names(kind))
    with pytest.raises(
        UnknownBackendError, match=f"unknown {kind.value} backend 'nope'; known: {known}"
    ):
        stages.build(kind, "nope")
    service, setting = stages.SERVICE_OF_KIND[kind]
    with pytest.raises(ValueError, match=f"known: {known}"):
        load_config(_service_config(kind), service, [f"--{setting}", "nope"], env={})
    flag = {StageKind.GOAL: "--method", StageKind.SEGMENTER: "--perception"}[kind]
    with pytest.raises(SystemExit):
        _subparser("eval").parse_args([flag, "nope", "--out", "x"])
    with pytest.raises(ValueError, match="known"):
        EvalConfig(**{"method" if kind == StageKind.GOAL else "perception": "nope"})
    with pytest.raises(UnknownBackendError, match="known: gt, trained, clip, cooccurrence"):
        stages.backend(StageKind.ROOMS, "nope")


def test_settings_come_from_the_services_config_and_defaults() -> None:
    from services.perception.service import PerceptionConfig

    cfg, _ = load_config(PerceptionConfig, "perception", ["--min-area-px", "7"], env={})
    seg = stages.build(StageKind.SEGMENTER, "gt", cfg)
    assert seg.errors.min_area_px == 7 and seg.errors.miss_probability == 0.0
    assert stages.settings_for(stages.backend("goal", "fbe"), {"seed": 4}).replan_every_steps == 10
    with pytest.raises(TypeError):
        stages.settings_for(stages.backend("goal", "fbe"), 3)


@pytest.mark.parametrize(
    "settings",
    [
        stages.RednetSegmenterSettings,
        stages.MaskRcnnSettings,
        stages.PoniSettings,
        stages.LrognavSettings,
        stages.OnnxRoomSettings,
        stages.ClipRoomSettings,
    ],
    ids=lambda cls: cls.__name__,
)
def test_every_learned_backend_checks_device_and_threads_alike(settings: type) -> None:
    with pytest.raises(ValueError, match=r"^device must be cpu or cuda, got 'tpu'$"):
        settings(device="tpu")
    with pytest.raises(ValueError, match=r"^threads must be >= 1, got 0$"):
        settings(threads=0)
    settings(device="cuda", threads=3)


def test_fbe_settings_reach_every_frontier_policy_knob_with_its_default() -> None:
    from lrognav.planning.policies import FrontierPolicyConfig

    def defaults(cls: type) -> dict:
        return {f.name: f.default for f in dataclasses.fields(cls)}

    assert defaults(stages.FrontierSettings) == defaults(FrontierPolicyConfig)
    assert stages.build("goal", "fbe").policy.config == FrontierPolicyConfig()
    # as `lrognav eval --policy-set min_cluster_cells=3` and the goal predictor's config pass them
    stage = stages.build("goal", "fbe", {"seed": 2, "min_cluster_cells": 3, "free_visited": False})
    assert stage.policy.config == FrontierPolicyConfig(
        seed=2, min_cluster_cells=3, free_visited=False
    )
    EvalConfig(method="fbe", policy_settings=(("value_cutoff_m", 5.0),))


def test_a_missing_dependency_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    fake = dataclasses.replace(
        stages.backend("goal", "fbe"), name="ghost", factory="lrognav_no_such_module:build"
    )
    monkeypatch.setattr(stages, "BACKENDS", (*stages.BACKENDS, fake))
    with pytest.raises(ImportError, match=r"lrognav\[planner\]"):
        stages.build("goal", "ghost")


def test_frames_round_trip_through_the_wire_message() -> None:
    rgb = np.zeros((12, 16, 3), np.uint8)
    frame = Frame(
        seq=3,
        depth_m=np.ones((12, 16), np.float32),
        pose=m.Pose2D(x_m=1, y_m=2, yaw_rad=0.5),
        hfov_rad=1.38,
        camera_height_m=0.88,
        rgb=rgb,
        intrinsics=m.CameraIntrinsics(fx_px=9.5, fy_px=9.5, cx_px=7.5, cy_px=5.5),
        stamp_ns=42,
    )
    back = Frame.from_message(frame.to_message())
    assert back.intrinsics == frame.intrinsics and back.pose == frame.pose
    assert (back.seq, back.stamp_ns, back.truth_labels) == (3, 42, None)
    with pytest.raises(ValueError, match="needs rgb"):
        Frame(seq=0).to_message()


def test_readme_and_cards_show_the_backend_table() -> None:
    readme = (ROOT / "README.md").read_text()
    table = readme.split("<!-- backends:begin -->")[1].split("<!-- backends:end -->")[0].strip()
    assert table == stages.markdown_table()
    for kind in (StageKind.SEGMENTER, StageKind.ROOMS, StageKind.GOAL):
        card = (ROOT / "services" / stages.SERVICE_OF_KIND[kind][0] / "README.md").read_text()
        part = card.split("<!-- backends:begin -->")[1].split("<!-- backends:end -->")[0].strip()
        assert part == stages.markdown_table(kind)


# ---- import rules -------------------------------------------------------------------------------


def _imports(path: Path) -> list[str]:
    names: list[str] = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.append(node.module)
    return names


def test_the_library_never_imports_cli_tools_or_transport() -> None:
    lib = ROOT / "shared" / "lrognav"
    offenders = []
    for path in lib.rglob("*.py"):
        rel = path.relative_to(lib)
        if rel.parts[0] in ("cli", "tools", "transport") or rel.name == "__main__.py":
            continue
        bad = [n for n in _imports(path) if re.match(r"lrognav\.(cli|tools|transport)(\.|$)", n)]
        if bad:
            offenders.append(f"{rel}: {bad}")
    assert not offenders, offenders


def test_library_code_reads_no_environment() -> None:
    """Only the CLI, the bus tools, the transport (bus settings) and the service entry points
    read the environment; library functions take paths and settings as arguments."""
    lib = ROOT / "shared" / "lrognav"
    allowed = {"cli", "tools", "transport", "config.py"}
    offenders = []
    for path in lib.rglob("*.py"):
        rel = path.relative_to(lib)
        if rel.parts[0] in allowed:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Attribute) and node.attr in ("environ", "getenv", "putenv"):
                # the renderer names MUJOCO_GL in its error messages only
                if rel.name == "render.py" and isinstance(node.value, ast.Name):
                    continue
                offenders.append(f"{rel}:{node.lineno}")
    assert not offenders, offenders


# Modules whose own names coincide with a backend's but mean something else: the world's
# appearance "random" (per-house materials) is not the goal backend "random".
OTHER_VOCABULARIES = {"lrognav.world.appearance"}


def test_no_backend_is_named_outside_the_registry_and_its_module() -> None:
    """A backend name as a string literal in a choice list, Literal or comparison would be a
    second table; only stages.py, the backend's own module and tests may spell them."""
    # "clip" also names the goal predictor's frozen CLIP text-embedding table
    # (models.config.EMBEDDING_TABLES): the same CLIP, another setting's vocabulary.
    other_vocabularies = {"clip"}
    names = {b.name for b in BACKENDS} - other_vocabularies
    own_modules = {b.factory.split(":")[0] for b in BACKENDS}
    files = [*(ROOT / "shared" / "lrognav").rglob("*.py"), *(ROOT / "services").rglob("*.py")]
    offenders = []
    for path in files:
        module = (
            ".".join(path.relative_to(ROOT / "shared").with_suffix("").parts)
            if "shared" in path.parts
            else ""
        )
        if path.name == "stages.py" or module in own_modules or module in OTHER_VOCABULARIES:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            literal_sets = []
            if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
                literal_sets.append([e.value for e in node.elts if isinstance(e, ast.Constant)])
            if isinstance(node, ast.Compare):
                literal_sets.append(
                    [c.value for c in node.comparators if isinstance(c, ast.Constant)]
                )
            for values in literal_sets:
                hit = [v for v in values if isinstance(v, str) and v in names]
                if hit:
                    offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}: {hit}")
    assert not offenders, offenders

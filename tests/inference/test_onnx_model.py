"""The goal predictor's onnxruntime wrapper: real ONNX files in, one clear error per bad file."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from lrognav.inference.inputs import inputs_from_online_map
from lrognav.inference.onnx_model import ModelLoadError, ModelRunError, OnnxPotentialModel
from tests.bus.helpers import ROOT
from tests.onnx_models import SPEC, card, peak, write_model


def _inputs():
    channels = np.zeros((20, 240, 240), np.float32)
    channels[1, 100:140, 100:140] = 1.0
    o2r = np.zeros((15, 19), np.float32)
    inputs, _ = inputs_from_online_map(channels, 120.0, 120.0, 3, [(2, 0.8)], o2r, SPEC)
    return inputs


def test_a_model_loads_with_its_card_and_runs(tmp_path):
    values = {"object": peak("object", (2, 20), 0.9, channel=3)}
    path = write_model(tmp_path / "m.onnx", "lrognav", values)
    model = OnnxPotentialModel.load(path, threads=1)
    assert model.method == "lrognav"
    assert model.spec == SPEC
    assert set(model.outputs) == {"object", "area", "o2r"}
    assert model.card["training_commit"] == "test"
    assert model.input_names == ("map", "room_index", "room_weight", "target_index")
    assert "CPUExecutionProvider" in model.providers
    out = model.run(_inputs())
    assert out["object"].shape == (15, 24, 24) and out["area"].shape == (1, 24, 24)
    assert out["object"][3, 2, 20] == pytest.approx(0.9)
    assert out["o2r"].min() == -1.0


def test_a_process_opens_a_file_once_and_a_rewritten_file_again(tmp_path):
    path = write_model(tmp_path / "m.onnx", "lrognav", {"object": peak("object", (2, 20), 0.9, 3)})
    first = OnnxPotentialModel.load(path, threads=1)
    again = OnnxPotentialModel.load(path, threads=1)
    assert again.session is first.session  # an eval worker's next episode: no reload
    again.card["training_commit"] = "changed by one caller"
    assert OnnxPotentialModel.load(path, threads=1).card["training_commit"] == "test"
    assert OnnxPotentialModel.load(path, threads=2).session is not first.session
    write_model(path, "lrognav", {"object": peak("object", (5, 5), 0.7, 3)})  # same path, new file
    rewritten = OnnxPotentialModel.load(path, threads=1)
    assert rewritten.session is not first.session
    assert rewritten.run(_inputs())["object"][3, 5, 5] == pytest.approx(0.7)
    path.unlink()
    with pytest.raises(ModelLoadError, match="no such file"):
        OnnxPotentialModel.load(path, threads=1)


def test_cuda_falls_back_to_cpu_when_it_is_not_there(tmp_path):
    model = OnnxPotentialModel.load(write_model(tmp_path / "m.onnx", "poni"), device="cuda")
    assert model.providers[-1] == "CPUExecutionProvider"


def _bad(tmp_path, name: str):
    if name == "missing":
        return tmp_path / "absent.onnx", "no such file"
    if name == "not_onnx":
        path = tmp_path / "junk.onnx"
        path.write_bytes(b"definitely not protobuf \xff\xfe" * 10)
        return path, "not an ONNX model"
    if name == "no_card":
        return write_model(tmp_path / "nc.onnx", no_card=True), "no model card"
    if name == "bad_json":
        return write_model(tmp_path / "bj.onnx", model_card="{not json"), "not JSON"
    if name == "wrong_objects":
        c = card("lrognav", ["object", "area", "o2r"], objects=["chair", "couch"])
        return write_model(tmp_path / "wo.onnx", model_card=c), "objects"
    if name == "wrong_rooms":
        c = card("lrognav", ["object", "area", "o2r"], rooms=["kitchen"])
        return write_model(tmp_path / "wr.onnx", model_card=c), "rooms"
    if name == "missing_keys":
        c = card("lrognav", ["object", "area", "o2r"])
        del c["training_commit"], c["o2r_negative"]
        return write_model(tmp_path / "mk.onnx", model_card=c), "lacks training_commit"
    if name == "outputs_differ":
        c = card("lrognav", ["object", "area"])
        return write_model(tmp_path / "od.onnx", model_card=c), "outputs"
    if name == "map_rank":
        return write_model(tmp_path / "mr.onnx", map_rank=3), "rank 3"
    raise AssertionError(name)


@pytest.mark.parametrize(
    "name",
    [
        "missing",
        "not_onnx",
        "no_card",
        "bad_json",
        "wrong_objects",
        "wrong_rooms",
        "missing_keys",
        "outputs_differ",
        "map_rank",
    ],
)
def test_every_unusable_file_is_one_clear_error(tmp_path, name):
    path, problem = _bad(tmp_path, name)
    with pytest.raises(ModelLoadError) as info:
        OnnxPotentialModel.load(path)
    text = str(info.value)
    assert str(path) in text and problem in text
    assert "\n" not in text  # one line, not a traceback of onnxruntime's


def test_a_model_reading_only_the_map_is_fed_only_the_map(tmp_path):
    model = OnnxPotentialModel.load(write_model(tmp_path / "m.onnx", "poni", inputs=("map",)))
    assert model.input_names == ("map",)
    assert model.run(_inputs())["area"].shape == (1, 24, 24)


def test_an_output_of_the_wrong_shape_is_a_run_error(tmp_path):
    values = {"object": np.zeros((3, 24, 24), np.float32)}  # 3 planes, not 15
    c = card("poni", ["object", "area"])
    model = OnnxPotentialModel.load(write_model(tmp_path / "m.onnx", "poni", values, model_card=c))
    with pytest.raises(ModelRunError, match="'object' has shape"):
        model.run(_inputs())


def test_the_card_is_json_in_the_metadata(tmp_path):
    import onnx

    path = write_model(tmp_path / "m.onnx", "poni")
    props = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert json.loads(props["lrognav.model_card"])["method"] == "poni"


def test_the_runtime_modules_import_without_torch():
    """The goal predictor's runtime never imports torch (a blocked import would raise)."""
    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'torch' or name.startswith('torch.'):\n"
        "            raise ImportError('torch is blocked')\n"
        "sys.meta_path.insert(0, Block())\n"
        "import lrognav.inference.inputs, lrognav.inference.onnx_model, lrognav.inference.rooms\n"
        "import lrognav.planning.potential_policy, lrognav.perception.rooms\n"
        "import services.goal_predictor.service\n"
        "from lrognav import stages\n"
        "stages.build('goal', 'lrognav', {'model_path': '/nonexistent.onnx'})\n"
        "print('ok')\n"
    )
    env = {"PYTHONPATH": f"{ROOT / 'shared'}:{ROOT}"}
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().endswith("ok")

"""The networks and losses take what ``learning.examples`` builds from a real training sample."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from lrognav.inference.inputs import INPUT_NAMES, stack_inputs  # noqa: E402
from lrognav.knowledge.o2r import load_authors_gibson  # noqa: E402
from lrognav.learning.complete import house_maps  # noqa: E402
from lrognav.learning.config import DatasetConfig  # noqa: E402
from lrognav.learning.examples import inputs_from_sample, labels_from_sample  # noqa: E402
from lrognav.learning.sample import generate_sample  # noqa: E402
from lrognav.models import CONFIGS, build_model, loss_for  # noqa: E402
from lrognav.training.export import export_goal_predictor  # noqa: E402
from lrognav.world.procedural import generate_house  # noqa: E402

torch.set_num_threads(1)
LABEL_NAMES = ("object", "area", "o2r", "loss_mask", "support")


@pytest.fixture(scope="module")
def batch():
    cfg = DatasetConfig()
    maps = house_maps(generate_house(2), cfg)
    score = load_authors_gibson().score
    spec = CONFIGS["tiny"].input_spec()
    inputs, labels = [], []
    for index, (target, belief) in enumerate([(3, [(1, 0.6), (4, 0.3)]), (0, [])]):
        sample = generate_sample(maps, score, cfg, seed=1, sample_index=index)
        inputs.append(inputs_from_sample(sample, target, belief, score, spec))
        labels.append(labels_from_sample(sample, spec))
    x = {k: torch.from_numpy(v) for k, v in stack_inputs(inputs).items()}
    y = {k: torch.from_numpy(np.stack([getattr(lab, k) for lab in labels])) for k in LABEL_NAMES}
    return x, y, inputs


@pytest.mark.parametrize("name", ["tiny", "lrog-unet"])
def test_a_training_step_on_real_samples(batch, name):
    x, y, _ = batch
    config = CONFIGS[name]
    assert tuple(x) == INPUT_NAMES
    assert y["loss_mask"].any() and y["o2r"].min() < 0  # the O2R labels are signed
    torch.manual_seed(0)
    model = build_model(config)
    outputs = model(**x)
    total, terms = loss_for(config)(outputs, y, config)
    assert torch.isfinite(total) and all(torch.isfinite(t) for t in terms.values())
    total.backward()
    grads = [p.grad for p in model.parameters() if p.requires_grad]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)


@pytest.mark.parametrize("name", ["tiny", "poni"])
def test_the_runtime_feed_runs_the_exported_model(batch, name, tmp_path):
    # What the predictor service does: ModelInputs.feed(session input names) -> outputs.
    ort = pytest.importorskip("onnxruntime")
    x, _, items = batch
    torch.manual_seed(0)
    model = build_model(CONFIGS[name]).eval()
    path = export_goal_predictor(model, tmp_path / f"{name}.onnx", x)
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    names = tuple(i.name for i in session.get_inputs())
    got = session.run(None, items[0].feed(names))
    with torch.no_grad():
        want = model(**{k: v[:1] for k, v in x.items()})
    for key, value in zip(model.output_names, got, strict=True):
        assert np.abs(value - want[key].numpy()).max() <= 1e-4, key

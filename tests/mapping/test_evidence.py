"""The ``learned`` category profile: categories mapped from evidence over frames, not one frame."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lrognav.categories import LABEL_OFFSET, ONLINE_CATEGORY_OFFSET, object_index
from lrognav.mapping import MapperConfig, SemanticMapper
from lrognav.mapping.mapper import CategoryEvidence
from tests.mapping.scenes import Panel, render

GT = MapperConfig()
LEARNED = MapperConfig(category_profile="learned")
INTR = GT.intrinsics(160, 120)
CHAIR = LABEL_OFFSET + object_index("chair")
CHAIR_CH = ONLINE_CATEGORY_OFFSET + object_index("chair")
POSE = (0.0, 0.0, 0.0)


def scene(distance_m: float, label: int) -> list[Panel]:
    """A wall ``distance_m`` ahead with a 0.5 m wide patch on it at 0.3-0.8 m (``label``)."""
    wall = Panel(distance_m, -6.0, distance_m, 6.0)
    patch = Panel(distance_m - 0.001, -0.25, distance_m - 0.001, 0.25, 0.3, 0.8, label)
    return [wall, patch]


def look(m: SemanticMapper, distance_m: float, label: int) -> np.ndarray:
    depth, labels = render(scene(distance_m, label), *POSE, INTR, GT.camera_height_m)
    m.update(depth, labels, *POSE)
    return m.map[CHAIR_CH] > 0


def mapper(config: MapperConfig) -> SemanticMapper:
    m = SemanticMapper(config)
    m.reset(0.0, 0.0)
    return m


def test_one_frame_maps_with_gt_labels_but_not_with_the_learned_profile() -> None:
    gt, learned = mapper(GT), mapper(LEARNED)
    assert look(gt, 2.0, CHAIR).sum() >= 5
    assert not look(learned, 2.0, CHAIR).any()  # one frame is not evidence
    second = look(learned, 2.0, CHAIR)
    assert second.sum() >= 5
    # the same cells as SemExp's rule, up to the patch's label-edge cells
    assert (second & (gt.map[CHAIR_CH] > 0)).sum() >= 0.8 * second.sum()


def test_a_category_seen_wrong_once_is_lost_when_seen_right() -> None:
    m = mapper(LEARNED)
    look(m, 2.0, CHAIR)
    assert look(m, 2.0, CHAIR).any()
    # the same surface, now labelled nothing: hits stay, seen grows, the ratio falls
    for _ in range(3):
        mapped = look(m, 2.0, 0)
    assert not mapped.any()
    # SemExp's rule keeps it for good
    gt = mapper(GT)
    look(gt, 2.0, CHAIR)
    look(gt, 2.0, 0)
    assert (gt.map[CHAIR_CH] > 0).any()


def test_far_and_edge_points_weigh_less() -> None:
    ev = mapper(LEARNED)._evidence
    labels = np.zeros((3, 4), np.int64)
    labels[:, 2:] = CHAIR  # columns 1 and 2 are the label edge
    fwd = np.array([1.0, 2.0, 3.5, 5.0, 1.0, 1.0], np.float32)
    pixels = np.array([0, 4, 8, 3, 1, 6])  # (0,0) (1,0) (2,0) (0,3) edge (0,1), edge (1,2)
    w = ev.weights(fwd, pixels, labels)
    far = 1.0 - (1.5 / 3.0) * 0.75
    np.testing.assert_allclose(w, [1.0, 1.0, far, 0.25, 0.5, 0.5], rtol=1e-6)


def test_reset_clears_the_evidence() -> None:
    m = mapper(LEARNED)
    look(m, 2.0, CHAIR)
    m.reset(0.0, 0.0)
    assert not look(m, 2.0, CHAIR).any()  # the first frame of a new episode again


def test_profiles_are_checked() -> None:
    with pytest.raises(ValueError, match="category_profile must be one of gt, learned"):
        MapperConfig(category_profile="bayes")
    with pytest.raises(ValueError, match="min_ratio"):
        CategoryEvidence(min_ratio=1.5)
    assert dataclasses.replace(GT, category_profile="learned").evidence == CategoryEvidence()


def test_auto_is_gt_for_the_simulators_labels_and_learned_for_a_segmenters() -> None:
    import math

    from lrognav.agent import AgentConfig
    from lrognav.mapping.mapper import CATEGORY_PROFILE_DEFAULT, resolve_category_profile
    from lrognav.mapping.stage import mapper_config_for

    assert CATEGORY_PROFILE_DEFAULT == "auto"
    assert resolve_category_profile("auto", "gt") == "gt"
    for segmenter in ("rednet", "maskrcnn", ""):  # "": labels of unknown origin
        assert resolve_category_profile("auto", segmenter) == "learned"
    assert resolve_category_profile("gt", "rednet") == "gt"  # an explicit profile stays
    with pytest.raises(ValueError, match="gt, learned, auto"):
        resolve_category_profile("bayes", "gt")
    hfov = math.radians(79.0)
    assert mapper_config_for(hfov, 0.88).evidence is None
    assert mapper_config_for(hfov, 0.88, segmenter="rednet").evidence == CategoryEvidence()
    with pytest.raises(ValueError, match="category_profile must be one of"):
        AgentConfig(category_profile="bayes")


def test_fbe_does_not_head_for_a_target_one_wrong_frame_painted_and_drops_one_that_fades() -> None:
    from lrognav.messages import GoalSource
    from lrognav.planning import FrontierPolicy

    m = mapper(LEARNED)
    policy = FrontierPolicy()
    policy.reset(object_index("chair"))
    row, col = m.agent_cell()
    look(m, 2.0, CHAIR)  # a segmenter's one-frame mistake
    assert policy.select(m.map, row + 0.5, col + 0.5, 0.0, 0).source != GoalSource.TARGET
    look(m, 2.0, CHAIR)  # seen again: evidence
    assert policy.select(m.map, row + 0.5, col + 0.5, 0.0, 1).source == GoalSource.TARGET
    for _ in range(3):
        look(m, 2.0, 0)  # seen again, and again, without it: it fades
    assert policy.select(m.map, row + 0.5, col + 0.5, 0.0, 2).source != GoalSource.TARGET

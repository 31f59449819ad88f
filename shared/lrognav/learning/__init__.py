"""Training data for the goal predictor: PONI-style partial-map samples with frontier labels.

Consumes houses (:mod:`lrognav.world`) and an O2R matrix (:mod:`lrognav.knowledge.o2r`);
produces complete maps and FMM distances (:mod:`.complete`), random shortest paths and what is
seen along them (:mod:`.paths`), frontier labels (:mod:`.labels`: object, area and O2R
potentials), the extra input modalities from the partial map (:mod:`.modalities`), samples
(:mod:`.sample`), sharded compressed datasets (:mod:`.storage`, built by :mod:`.dataset`) and
pictures (:mod:`.draw`). No Zenoh, no environment variables. Spec: lrog_spec sections 3 and 4.2.
"""

from lrognav.learning.complete import HouseMaps, HouseMapsError, fmm_distances, house_maps
from lrognav.learning.config import DatasetConfig
from lrognav.learning.dataset import (
    BuildError,
    BuildResult,
    HousePaths,
    build_dataset,
    expand_house_specs,
)
from lrognav.learning.labels import Labels, frontier_labels, frontiers
from lrognav.learning.modalities import Modalities, extra_modalities
from lrognav.learning.paths import choose_start_goal, fmm_path, visibility_mask
from lrognav.learning.sample import PF_SCALE, Sample, generate_sample, make_sample
from lrognav.learning.storage import DatasetError, DatasetReader, decode_sample, encode_sample

__all__ = [
    "PF_SCALE",
    "BuildError",
    "BuildResult",
    "DatasetConfig",
    "DatasetError",
    "DatasetReader",
    "HouseMaps",
    "HouseMapsError",
    "HousePaths",
    "Labels",
    "Modalities",
    "Sample",
    "build_dataset",
    "choose_start_goal",
    "decode_sample",
    "encode_sample",
    "expand_house_specs",
    "extra_modalities",
    "fmm_distances",
    "fmm_path",
    "frontier_labels",
    "frontiers",
    "generate_sample",
    "house_maps",
    "make_sample",
    "visibility_mask",
]

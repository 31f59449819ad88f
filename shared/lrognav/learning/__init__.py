"""Training data for the goal predictor: PONI-style partial-map samples with frontier labels.

Consumes houses (:mod:`lrognav.world`) and an O2R matrix (:mod:`lrognav.knowledge.o2r`);
produces complete maps and FMM distances (:mod:`.complete`), random shortest paths and what is
seen along them (:mod:`.paths`), frontier labels (:mod:`.labels`: object, area and O2R
potentials), the extra input modalities from the partial map (:mod:`.modalities`), samples
(:mod:`.sample`), sharded compressed datasets (:mod:`.storage`, built by :mod:`.dataset`), the
network's training examples (:mod:`.examples`, on :mod:`lrognav.inference.inputs`), their flat
training cache (:mod:`.cache`) and pictures (:mod:`.draw`). Offline only: the run time never
imports this package, and importing it loads none of its modules (import the one you need).
No Zenoh, no environment variables. Spec: lrog_spec sections 3 and 4.2.
"""

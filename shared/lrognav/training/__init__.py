"""Training and export of the goal predictor (torch; not imported by the runtime).

Consumes training caches (:mod:`lrognav.learning.cache`) and model configurations
(:mod:`lrognav.models`); produces run folders with checkpoints and logs (:mod:`.trainer`) and
ONNX models with their model cards (:mod:`.export`). The data order and the examples' targets and
room beliefs depend only on the seed and the step (:mod:`.data`).
"""

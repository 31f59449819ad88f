"""Training loops and the one export module (torch; not imported by the runtime).

Consumes datasets of :mod:`lrognav.learning` (training caches, segmenter frames, room frames) and
the networks of :mod:`lrognav.models`; produces run folders with checkpoints and logs
(:mod:`.trainer`, the goal predictor; :mod:`.segmenter`, RedNet; :mod:`.rooms`, the room CNN)
and ONNX models with their model cards (:mod:`.export`, every network's export). The goal
predictor's data order and the examples' targets and room beliefs depend only on the seed and
the step (:mod:`.data`).
"""

"""The run-time model contract: what a learned network reads and how it is run, without torch.

:mod:`.onnx_model` opens every exported network in onnxruntime (goal predictor, segmenters, room
models) with its model card; :mod:`.inputs` builds the goal predictor's inputs from the online
map (the same code builds them from training samples) and maps its potentials back;
:mod:`.rooms` converts room beliefs to and from the pairs the model's tokens read, and simulates
the room classifier training and the ``gt`` backend share. The run time (perception, planning,
services) imports this package, never :mod:`lrognav.learning`, which imports it.
"""

"""The lrognav services: one package per process, each runnable as ``python -m services.<name>``."""

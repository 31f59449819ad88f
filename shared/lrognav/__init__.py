"""lrognav: LROGNav object-goal navigation as a library and a set of Zenoh services.

The library (everything here except :mod:`lrognav.transport` and the CLI tools that use it) is
pure: numpy in, numpy out, no Zenoh and no environment variables. Services in ``services/`` are
thin loops that read config, open the bus and call into it.
"""

__version__ = "0.1.0"


def models_dir():
    """Where the shipped goal-predictor models live (``lrognav/data/models``; the files are
    shipped by the training issue and may be absent in a source checkout)."""
    from pathlib import Path

    return Path(__file__).resolve().parent / "data" / "models"


# Whether the shipped LROGNav model beat frontier exploration on the development floors (its
# model card's evaluation). The stack defaults to a learned model only when it is better than the
# baseline it replaces: with the goal commitment of lrognav.planning.potential_policy the tiny
# model is, on the same 200 development-floor episodes (lrognav-tiny.md, 2026-12-18).
SHIPPED_LROGNAV_BEATS_FBE = True

# The goal backend of every default in code: AgentConfig, EvalConfig, the goal predictor service's
# `method` and `lrognav eval --method` (frontier exploration, the baseline). What a user gets
# without asking (`lrognav demo`) is default_goal_method(); docker-compose names `lrognav` itself.
DEFAULT_GOAL_METHOD = "fbe"


def default_goal_method() -> str:
    """The goal backend a user gets without asking: ``lrognav`` when its trained model is
    installed and measured better than FBE (:data:`SHIPPED_LROGNAV_BEATS_FBE`), else ``fbe``
    (:data:`DEFAULT_GOAL_METHOD`)."""
    installed = (models_dir() / "lrognav-tiny.onnx").is_file()
    return "lrognav" if installed and SHIPPED_LROGNAV_BEATS_FBE else DEFAULT_GOAL_METHOD

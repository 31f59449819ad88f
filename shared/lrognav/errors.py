"""The root of every error lrognav raises on purpose.

``except LrognavError`` catches them all (a service's ``main``, a CLI command, a user's script);
each error also keeps the builtin base it always had (``ValueError`` for bad input,
``RuntimeError`` for a failed operation, ``OSError`` for files), so handlers written for those
still hold. Nothing else lives here: a module defines its own errors beside the code that raises
them.
"""

from __future__ import annotations


class LrognavError(Exception):
    """An error lrognav raises on purpose, with a message meant for the person running it."""

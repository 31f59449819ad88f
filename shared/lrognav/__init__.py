"""lrognav: LROGNav object-goal navigation as a library and a set of Zenoh services.

The library (everything here except :mod:`lrognav.transport` and the CLI tools that use it) is
pure: numpy in, numpy out, no Zenoh and no environment variables. Services in ``services/`` are
thin loops that read config, open the bus and call into it.
"""

__version__ = "0.1.0"

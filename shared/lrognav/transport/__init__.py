"""Transport: the only package that imports Zenoh (sessions, service runner, router)."""

"""Bus tools behind the CLI (record, replay, monitor, launcher); they use lrognav.transport."""

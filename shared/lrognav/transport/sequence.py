"""Sequence numbers on every sample we publish, so subscribers count what the transport dropped.

A droppable topic's publisher uses Zenoh's congestion control DROP: when a link or a router's
queue is full, Zenoh discards the sample and tells nobody (``put`` returns nothing, and
zenoh-python 1.x has no drop counter; its ``AdvancedPublisher`` miss detection needs advanced
subscribers, heartbeats and extra keys the ACL would have to allow). So each
:class:`~lrognav.transport.bus.Publisher` attaches ``(source, seq)`` to every put: a random
64-bit id per publisher and a counter from 1. A subscriber keeps the last ``seq`` per source
and counts every gap as transport drops, wherever on the way they happened (the publisher's
queue, the router's, a link). Samples without our attachment (plain Zenoh tools, rmw_zenoh
publishers) are counted as received and nothing else.

What this cannot see: drops after the last sample a subscriber received (it learns of them with
the next one), and samples sent before it subscribed (the first sample from a source starts
its count).

Wire form of the attachment: 20 bytes, ``b"lrs1"``, the source id (8 bytes), ``seq`` (uint64,
little-endian).
"""

from __future__ import annotations

import collections
import os
import struct

MAGIC = b"lrs1"
_FORMAT = struct.Struct("<4s8sQ")
ATTACHMENT_SIZE = _FORMAT.size
# Sources remembered per subscription: a restarted publisher is a new source, and a hostile one
# inventing ids must not grow the table without bound.
MAX_SOURCES = 256


class SequenceStamper:
    """The attachment of each sample one publisher sends (not thread-safe: one per publisher)."""

    def __init__(self) -> None:
        self.source = os.urandom(8)
        self.seq = 0

    def next(self) -> bytes:
        self.seq += 1
        return _FORMAT.pack(MAGIC, self.source, self.seq)


def parse(attachment: bytes | None) -> tuple[bytes, int] | None:
    """``(source, seq)`` of one of our attachments, None for anything else."""
    if attachment is None or len(attachment) != ATTACHMENT_SIZE:
        return None
    magic, source, seq = _FORMAT.unpack(attachment)
    return (source, seq) if magic == MAGIC else None


class GapCounter:
    """Counts samples missing between the ones one subscription received (not thread-safe)."""

    def __init__(self) -> None:
        self.dropped = 0
        self._last: collections.OrderedDict[bytes, int] = collections.OrderedDict()

    def observe(self, attachment: bytes | None) -> int:
        """Note one received sample; returns how many of its source's samples were missed."""
        parsed = parse(attachment)
        if parsed is None:
            return 0
        source, seq = parsed
        last = self._last.pop(source, None)
        self._last[source] = seq
        if len(self._last) > MAX_SOURCES:
            self._last.popitem(last=False)
        # Zenoh keeps one publisher's order, so a seq at or below the last is a duplicate or a
        # forged id: it starts the count again rather than making up drops.
        gap = seq - last - 1 if last is not None and seq > last else 0
        self.dropped += gap
        return gap

"""A goal predictor for lrognav written against the wire format alone: eclipse-zenoh, msgpack
and the standard library (no lrognav, no numpy). Run it in place of ``services/goal_predictor``:

    LROGNAV_ZENOH_CONNECT=tcp/127.0.0.1:7447 python examples/goal_predictor_minimal.py

Reads ``lrognav/<robot>/map/semantic`` (SemanticMap/v1) and ``task/goal`` (TaskGoal/v1); answers
each map with ``goal/long_term`` (LongTermGoal/v1) carrying the map's ``seq`` and ``stamp_ns``
(lock-step pairs them by that). Policy: the mapped target cell nearest the agent once the target
is on the map, else the nearest frontier (a free cell beside an unexplored one) by breadth-first
search over free cells, kept for 10 maps or until reached.
"""

import json
import os
import queue
import re
import signal
import sys
import zlib
from collections import deque

import msgpack
import zenoh

ROBOT = os.environ.get("LROGNAV_ROBOT", "robot0")
CONNECT = os.environ.get("LROGNAV_ZENOH_CONNECT", "tcp/127.0.0.1:7447").split(",")
KEY = f"lrognav/{ROBOT}/"
GOAL_ENCODING = "application/msgpack;LongTermGoal/v1"
FREE = 128  # channels are uint8, value x 255: "explored" / "obstacle" when at least half
NEAR_CELLS = 12  # cells this close to the agent are never seen (depth starts at 0.5 m)
MIN_FRONTIER_CELLS = 20  # a frontier nearer than 1 m would only make the agent dither
REPLAN_EVERY = 10


def channels(msg: dict) -> tuple[bytes, int, int]:
    """The uint8 map stack as bytes (channel-major), and its height and width."""
    arr = msg["channels"]  # {"__nd__", "dtype", "shape", "order", "enc", "data"}
    if arr["dtype"] != "|u1" or arr["order"] != "C" or arr["enc"] not in ("raw", "zlib"):
        raise ValueError(f"unexpected map array {arr['dtype']} {arr['order']} {arr['enc']}")
    data = zlib.decompress(arr["data"]) if arr["enc"] == "zlib" else arr["data"]
    _, h, w = arr["shape"]
    return data, h, w


class Policy:
    def __init__(self) -> None:
        self.goal: tuple[int, int] | None = None
        self.age = 0

    def select(self, msg: dict, target: str) -> tuple[int, int, str, bool]:
        data, h, w = channels(msg)
        n = h * w
        names = list(msg["channel_names"])
        obstacle, explored = data[0:n], data[n : 2 * n]
        t = names.index(target)
        ar, ac = msg["agent_row"], msg["agent_col"]
        found = [m.start() for m in re.finditer(rb"[^\x00]", data[t * n : (t + 1) * n])]
        if found:
            i = min(found, key=lambda i: (i // w - ar) ** 2 + (i % w - ac) ** 2)
            return i // w, i % w, "target", True
        reached = self.goal is not None and abs(self.goal[0] - ar) + abs(self.goal[1] - ac) < 10
        if self.goal is None or reached or self.age >= REPLAN_EVERY:
            self.goal, self.age = self.nearest_frontier(obstacle, explored, h, w, ar, ac), 0
        self.age += 1
        return (*self.goal, "frontier", False)

    def nearest_frontier(self, obstacle, explored, h, w, ar, ac) -> tuple[int, int]:
        start = ar * w + ac
        dist = {start: 0}
        todo = deque([start])
        while todo:
            i = todo.popleft()
            r, c = divmod(i, w)
            near = abs(r - ar) + abs(c - ac) <= NEAR_CELLS
            for j, ok in ((i - w, r > 0), (i + w, r < h - 1), (i - 1, c > 0), (i + 1, c < w - 1)):
                if not ok or j in dist or obstacle[j] >= FREE:
                    continue
                if explored[j] >= FREE or near:
                    dist[j] = dist[i] + 1
                    todo.append(j)
                elif explored[i] >= FREE and dist[i] >= MIN_FRONTIER_CELLS:
                    return r, c  # i is free and j unexplored: i is on a frontier
        # Nothing left to explore that we can reach: look 2 m ahead of where we stand.
        return min(max(ar + 40, 0), h - 1), ac


def main() -> None:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps(CONNECT))
    conf.insert_json5("scouting/multicast/enabled", "false")
    inbox: queue.Queue = queue.Queue()
    with zenoh.open(conf) as session:
        pub = session.declare_publisher(
            KEY + "goal/long_term", encoding=zenoh.Encoding(GOAL_ENCODING)
        )
        subs = [  # noqa: F841 - held for the session's life
            session.declare_subscriber(
                KEY + topic, lambda s, t=topic: inbox.put((t, s.payload.to_bytes()))
            )
            for topic in ("map/semantic", "task/goal")
        ]
        # lrognav demo (and eval) wait for this token before they start an episode.
        token = session.liveliness().declare_token(KEY + "alive/goal_predictor")  # noqa: F841
        policy, task, episode, last = Policy(), None, None, None
        pending = None  # a map that came before its task
        while True:
            name, payload = inbox.get()
            msg = msgpack.unpackb(payload, raw=False)
            if name == "task/goal":
                task = msg
                if pending is None:
                    continue
                msg, pending = pending, None
            if task is None or (msg["seq"] == 0 and msg["stamp_ns"] != task["stamp_ns"]):
                pending = msg  # frame 0 carries its episode's task stamp
                continue
            frame = (msg["seq"], msg["stamp_ns"])
            if frame == (last or {}).get("frame"):
                pub.put(last["payload"])  # a resent frame: the same answer
                continue
            if task["stamp_ns"] != episode:
                policy, episode = Policy(), task["stamp_ns"]
            row, col, source, found = policy.select(msg, task["target"])
            res = msg["resolution_m"]
            goal = {
                "_schema": "LongTermGoal/v1",
                "stamp_ns": msg["stamp_ns"],
                "seq": msg["seq"],
                "row": row,
                "col": col,
                "x_m": msg["origin_x_m"] + (col + 0.5) * res,
                "y_m": msg["origin_y_m"] + (row + 0.5) * res,
                "source": source,
                "target": task["target"],
                "target_found": found,
            }
            last = {"frame": frame, "payload": msgpack.packb(goal, use_bin_type=True)}
            pub.put(last["payload"])


if __name__ == "__main__":
    # Leave through the with-block on SIGTERM too: it closes the session and drops the token.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    try:
        main()
    except KeyboardInterrupt:
        pass

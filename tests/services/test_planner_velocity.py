"""The planner service in velocity mode (a real base): bounded velocities toward the goal, no
SemExp collision marking from a base that moves a few cm per frame, and at the goal a zero
``cmd/vel`` plus a ``cmd/action`` STOP for that frame."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from lrognav import messages as m
from lrognav.categories import (
    ONLINE_CATEGORY_OFFSET,
    ONLINE_EXPLORED,
    ONLINE_MAP_CHANNELS,
    goal_index,
)
from lrognav.topics import topic
from tests.bus.helpers import running_service, wait_for

N = 160  # cells of 5 cm
RES_M = 0.05
ORIGIN_M = -4.0
Y_M = 0.025  # the centre of row 80: the controller steers for cell centres


def _map(seq: int, stamp_ns: int, x_m: float, chair_at_agent: bool = False) -> m.SemanticMap:
    channels = np.zeros((len(ONLINE_MAP_CHANNELS), N, N), np.uint8)
    channels[ONLINE_EXPLORED] = 255  # open floor everywhere, no obstacle
    row, col = int((Y_M - ORIGIN_M) / RES_M), int((x_m - ORIGIN_M) / RES_M)
    if chair_at_agent:
        channels[
            ONLINE_CATEGORY_OFFSET + goal_index("chair"), row - 2 : row + 3, col + 3 : col + 8
        ] = 255
    return m.SemanticMap(
        stamp_ns=stamp_ns,
        seq=seq,
        channels=channels,
        channel_names=ONLINE_MAP_CHANNELS,
        resolution_m=RES_M,
        origin_x_m=ORIGIN_M,
        origin_y_m=ORIGIN_M,
        agent_pose=m.Pose2D(x_m=x_m, y_m=Y_M, yaw_rad=0.0),
        agent_row=row,
        agent_col=col,
    )


def _goal(msg: m.SemanticMap, x_m: float, found: bool) -> m.LongTermGoal:
    col = int((x_m - ORIGIN_M) / RES_M)
    return m.LongTermGoal(
        stamp_ns=msg.stamp_ns,
        seq=msg.seq,
        row=msg.agent_row,
        col=col,
        x_m=x_m,
        y_m=Y_M,
        source=m.GoalSource.TARGET if found else m.GoalSource.FRONTIER,
        target="chair",
        target_found=found,
    )


@pytest.fixture
def planner(router, port):
    # Frames here come as fast as the test sends them: no stop for a map that is late.
    with running_service(
        port, "planner", "--command-mode", "velocity", "--map-input", "full",
        "--map-timeout-s", "5",
    ) as running:  # fmt: skip
        yield running


def test_velocity_mode_drives_straight_on_a_creeping_base_and_stops_at_the_goal(planner):
    bus, _out = planner
    lock = threading.Lock()
    vel: dict[int, m.VelocityCommand] = {}
    actions: list[m.ActionCommand] = []

    def on_vel(v, _raw):
        with lock:
            vel[v.seq] = v

    def on_action(a, _raw):
        with lock:
            actions.append(a)

    bus.subscribe(topic("cmd/vel"), on_vel)
    bus.subscribe(topic("cmd/action"), on_action)
    maps, goals = bus.publisher(topic("map/semantic")), bus.publisher(topic("goal/long_term"))
    assert maps.wait_for_subscribers(5.0) and goals.wait_for_subscribers(5.0)

    t = time.time_ns()
    # A base accelerating from rest moves ~1 cm per frame: the discrete collision rule would
    # read each frame as a bump and wall off the way ahead.
    for seq in range(15):
        msg = _map(seq, t + seq, x_m=0.01 * seq)
        maps.put(msg)
        goals.put(_goal(msg, x_m=2.0, found=False))
        wait_for(lambda s=seq: s in vel, what=f"cmd/vel for frame {seq}")
        time.sleep(0.1)
    with lock:
        ahead = [vel[s] for s in range(15)]
        assert not actions
    assert all(abs(v.angular_radps) < 0.05 for v in ahead)  # straight on, nothing in the way
    assert ahead[-1].linear_mps > ahead[1].linear_mps > 0.0  # ramping up within its bounds
    assert max(v.linear_mps for v in ahead) <= 0.25 + 1e-9

    # At the chair, with the target found: zero at once (not a braking ramp) and STOP.
    seq = 15
    msg = _map(seq, t + seq, x_m=0.15, chair_at_agent=True)
    maps.put(msg)
    goals.put(_goal(msg, x_m=0.4, found=True))
    wait_for(lambda: actions, what="cmd/action STOP")
    wait_for(lambda: seq in vel, what="cmd/vel at the goal")
    with lock:
        assert [(a.seq, a.action) for a in actions] == [(seq, m.DiscreteAction.STOP)]
        assert (vel[seq].linear_mps, vel[seq].angular_radps) == (0.0, 0.0)


def test_velocity_mode_commands_zero_once_no_map_comes(router, port):
    """Perception gone (the mapper skips its frames) or the mapper gone: no map, no goal. The
    planner says zero after ``map_timeout_s`` (0.2 s) instead of leaving the base on its last
    command until the base's own watchdog (0.5 s on a Kobuki) on top of the mapper's label age."""
    with running_service(port, "planner", "--command-mode", "velocity", "--map-input", "full") as (
        bus,
        out,
    ):
        lock = threading.Lock()
        vel: list[tuple[float, m.VelocityCommand]] = []

        def on_vel(v, _raw):
            with lock:
                vel.append((time.monotonic(), v))

        bus.subscribe(topic("cmd/vel"), on_vel)
        maps, goals = bus.publisher(topic("map/semantic")), bus.publisher(topic("goal/long_term"))
        assert maps.wait_for_subscribers(5.0) and goals.wait_for_subscribers(5.0)
        t = time.time_ns()
        for seq in range(8):  # 10 Hz, as the camera sends
            msg = _map(seq, t + seq, x_m=0.01 * seq)
            maps.put(msg)
            goals.put(_goal(msg, x_m=2.0, found=False))
            time.sleep(0.1)
        wait_for(lambda: len(vel) >= 8, what="a command per frame")
        with lock:
            last_s, last = vel[7]
        assert last.linear_mps > 0.0  # moving
        wait_for(lambda: len(vel) >= 9, timeout_s=2.0, what="a zero once no map came")
        with lock:
            stop_s, stop = vel[8]
        assert (stop.linear_mps, stop.angular_radps) == (0.0, 0.0) and stop.seq == last.seq
        print(f"zero {stop_s - last_s:.3f} s after the last command")
        assert 0.2 <= stop_s - last_s < 0.4
        time.sleep(0.5)
        assert len(vel) == 9  # said once, not repeated while no map comes
        out.wait_for("base stopped (1 such stops so far)")

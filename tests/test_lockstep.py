"""The lock-step and free-running pairing and the side-input join, in process: plain messages in,
a list of what the service would map or decide out (the list stands in for the bus)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from lrognav.lockstep import FreeRunningJoiner, JoinEvent, SeqJoiner, SideInputJoiner

SHAPE = (12, 16)


def _frame(seq: int, stamp: int, shape: tuple[int, int] = SHAPE) -> SimpleNamespace:
    return SimpleNamespace(seq=seq, stamp_ns=stamp, depth_m=np.zeros(shape, np.float32))


def _labels(frame: SimpleNamespace, shape: tuple[int, int] = SHAPE) -> SimpleNamespace:
    return SimpleNamespace(seq=frame.seq, stamp_ns=frame.stamp_ns, labels=np.zeros(shape))


def _free(max_age_ns: int | None = None):
    pairs: list[tuple[JoinEvent, object, object]] = []
    joiner = FreeRunningJoiner(
        lambda event, frame, labels: pairs.append((event, frame, labels)),
        fits=lambda frame, labels: labels.labels.shape == frame.depth_m.shape,
        max_age_ns=max_age_ns,
    )
    return joiner, pairs


def test_a_frame_whose_stage_raised_is_run_again_when_resent_and_the_next_frame_acts():
    j = SeqJoiner(("map", "goal"))
    old = _frame(7, 500)  # the previous episode's last frame, handled
    j.add("map", old)
    assert j.add("goal", old)[0] == JoinEvent.NEW
    f0 = _frame(0, 1000)
    j.add("map", f0)
    assert j.add("goal", f0)[0] == JoinEvent.NEW_EPISODE
    j.failed((0, 1000))  # its stage raised: nothing was answered
    j.add("map", f0)
    assert j.add("goal", f0)[0] == JoinEvent.NEW_EPISODE  # the resend runs it again ...
    j.add("map", f0)
    assert j.add("goal", f0)[0] == JoinEvent.REPEAT  # ... and, handled now, repeats
    f1 = _frame(1, 1100)
    j.add("map", f1)
    assert j.add("goal", f1)[0] == JoinEvent.NEW
    j.failed((1, 1100))
    f2 = _frame(2, 1200)  # the next frame acts, as if the failed one had not come
    j.add("map", f2)
    assert j.add("goal", f2)[0] == JoinEvent.NEW
    j.failed((1, 1100))  # not the frame just joined: changes nothing
    j.add("map", f2)
    assert j.add("goal", f2)[0] == JoinEvent.REPEAT


def test_a_new_episode_drops_the_parts_left_open_before_it():
    drops: list[str] = []
    j = SeqJoiner(("map", "goal"), on_drop=drops.append)
    stray = _frame(3, 900)  # a map of no frame of ours: its goal never comes
    assert j.add("map", stray) is None
    assert j.open_frames() == [(3, 900)]
    f0 = _frame(0, 1000)
    j.add("map", f0)
    assert j.add("goal", f0)[0] == JoinEvent.NEW_EPISODE
    assert j.open_frames() == [] and drops == ["map"]


def test_free_running_labels_older_than_the_bound_are_not_fused_and_both_kinds_are_counted():
    j, pairs = _free(max_age_ns=250)
    f = [_frame(i, 1000 + 100 * i) for i in range(8)]
    j.add_frame(f[0])
    j.add_side(_labels(f[0]))  # its own labels: fused
    j.add_frame(f[1])  # no labels of its own come (perception stopped after frame 0)
    j.add_frame(f[2])  # frame 1 goes with frame 0's labels, 200 ns old as of frame 2: fused late
    assert [p[1] for p in pairs] == [f[0], f[1]] and j.late == 1
    for frame in f[3:]:  # as of frame 3 on, frame 0's labels are older than 250: not fused
        j.add_frame(frame)
    assert [p[1] for p in pairs] == [f[0], f[1]]
    assert j.skipped == {"old": 5} and j.late == 1  # frames 2..6 (7 still waits)
    j.add_side(_labels(f[7]))  # perception is back: its frame is fused with its own labels
    assert pairs[-1][1] is f[7] and j.late == 1
    # ... and labels of a frame far ahead of the one waiting are too far from it as well
    j.add_frame(_frame(8, 2000))
    j.add_side(_labels(_frame(9, 2400)))
    j.add_frame(_frame(10, 2450))
    assert pairs[-1][1] is f[7] and j.skipped == {"old": 6}


def test_a_frame_waits_for_its_own_labels_until_the_next_frame_comes():
    j, pairs = _free()
    a0 = _frame(0, 1000)
    j.add_frame(a0)
    assert pairs == []  # it waits for its labels ...
    la0 = _labels(a0)
    j.add_side(la0)
    assert pairs == [(JoinEvent.NEW_EPISODE, a0, la0)]  # ... and is paired with them
    # Labels whose frame never came keep the newest; the next frame releases the waiting one.
    a1, a2 = _frame(1, 2000), _frame(2, 3000)
    j.add_frame(a1)
    assert len(pairs) == 1
    j.add_frame(a2)
    assert pairs[-1] == (JoinEvent.NEW, a1, la0)  # a0's labels, the newest of the episode
    la2 = _labels(a2)
    j.add_side(la2)
    assert pairs[-1] == (JoinEvent.NEW, a2, la2)
    # Labels may overtake their (larger) frame.
    a3 = _frame(3, 4000)
    la3 = _labels(a3)
    j.add_side(la3)
    j.add_frame(a3)
    assert pairs[-1] == (JoinEvent.NEW, a3, la3) and len(pairs) == 4


def test_another_episodes_labels_are_never_used_and_a_seq_going_back_starts_one():
    j, pairs = _free()
    a0 = _frame(0, 1000)
    j.add_frame(a0)
    j.add_side(_labels(a0))
    # Episode B: frame 0 without labels is released by frame 1, but A's labels do not fit it.
    b0, b1 = _frame(0, 10_000), _frame(1, 11_000)
    j.add_frame(b0)
    j.add_frame(b1)
    assert len(pairs) == 1
    lb1 = _labels(b1)
    j.add_side(lb1)
    assert pairs[-1] == (JoinEvent.NEW_EPISODE, b1, lb1)  # B's first map
    b5 = _frame(5, 15_000)
    j.add_frame(b5)
    j.add_side(_labels(b5))
    assert pairs[-1][0] == JoinEvent.NEW
    # Episode C lost its first two frames: the frame number going back starts it all the same.
    c2 = _frame(2, 20_000)
    lc2 = _labels(c2)
    j.add_side(lc2)
    j.add_frame(c2)
    assert pairs[-1] == (JoinEvent.NEW_EPISODE, c2, lc2)


def test_labels_that_do_not_fit_the_frame_are_not_used():
    j, pairs = _free()
    a0 = _frame(0, 1000)
    j.add_frame(a0)
    j.add_side(_labels(a0, shape=(6, 8)))  # another camera's size
    assert pairs == []
    j.add_frame(_frame(1, 2000))  # a0 released with the newest labels: still the wrong size
    assert pairs == []


def _map(seq: int, stamp: int) -> SimpleNamespace:
    return SimpleNamespace(seq=seq, stamp_ns=stamp)


def _belief(seq: int, stamp: int, room: str = "kitchen") -> SimpleNamespace:
    return SimpleNamespace(seq=seq, stamp_ns=stamp, room=room)


def test_free_running_side_input_is_the_latest_at_once():
    j = SideInputJoiner(join=False, wait_s=1.0)
    assert j.side_input(_map(0, 100)) == (True, None)
    b = _belief(7, 50)
    assert j.add(b) is None
    assert j.side_input(_map(1, 200)) == (True, b)


def test_lockstep_a_map_waits_for_the_belief_of_its_own_frame():
    now = [0.0]
    j = SideInputJoiner(join=True, wait_s=1.0, clock=lambda: now[0])
    decided: list[tuple[object, object]] = []  # what the service would decide with

    def on_map(msg: SimpleNamespace, wait: bool = True) -> None:
        ready, belief = j.side_input(msg, wait=wait)
        if ready:
            decided.append((msg, belief))

    m0 = _map(0, 1000)
    on_map(m0)
    assert decided == []
    assert j.add(_belief(1, 999)) is None  # another frame's belief: the map keeps waiting
    own = _belief(0, 1000)
    released = j.add(own)
    assert released is m0
    on_map(released)
    assert decided == [(m0, own)]
    # A map whose belief has come already is decided at once with it.
    b1 = _belief(1, 2000)
    j.add(b1)
    on_map(_map(1, 2000))
    assert decided[-1][1] is b1


def test_lockstep_a_map_goes_on_with_the_latest_belief_after_wait_s():
    now = [10.0]
    j = SideInputJoiner(join=True, wait_s=1.0, clock=lambda: now[0])
    latest = _belief(3, 500)
    j.add(latest)
    m4 = _map(4, 600)
    assert j.side_input(m4) == (False, None)
    now[0] = 10.5
    assert j.side_input(m4) == (False, None)  # the same map again: its wait goes on
    assert j.expired() is None
    now[0] = 11.0
    assert j.expired() is m4
    assert j.expired() is None
    assert j.side_input(m4, wait=False) == (True, latest)
    # A newer map replaces an older one that waits.
    m5, m6 = _map(5, 700), _map(6, 800)
    j.side_input(m5)
    j.side_input(m6)
    assert j.waiting[0] is m6
    assert j.add(_belief(5, 700)) is None  # m5 is no longer waiting


def test_lockstep_keeps_the_newest_window_beliefs():
    j = SideInputJoiner(join=True, wait_s=1.0, window=3)
    for i in range(6):
        j.add(_belief(i, 100 * i))
    assert sorted(j.by_frame) == [(3, 300), (4, 400), (5, 500)]
    assert j.side_input(_map(1, 100)) == (False, None)  # evicted: it waits

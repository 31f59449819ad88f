"""The laptop/robot split on an emulated network (issue 11): two network namespaces made here,
joined by a veth pair; the router and the base side (sim, mapper, planner) in "robot", the goal
predictor and perception in "laptop", connected through the deploy configs
(``deploy/zenoh/router.json5``, ``deploy/zenoh/laptop-client.json5``) across the link emulator.
The harness is ``benchmarks/link.py`` (its docstring says what runs where).

The default suite runs one free-running episode (the sim ticks at 10 Hz, the planner drives by
velocity, the sim's watchdog zeroes a command older than 0.4 s) on the "bad" link (100 ms,
5 Mbit/s, a 3 s stall and one cut): the base must stop within 0.5 s of each outage's start and
move again afterwards. The full comparison (loopback, home Wi-Fi, bad, lock-step: the same
episodes and the same actions on every link, SR / SPL / step time) is slow:

    LROGNAV_SLOW=1 pytest -m slow tests/test_link_split.py
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess

import pytest

from tests.bus.helpers import ROOT

_spec = importlib.util.spec_from_file_location("bench_link", ROOT / "benchmarks" / "link.py")
link = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(link)

STOP_WITHIN_S = 0.5


def _why_no_namespaces() -> str | None:
    if shutil.which("ip") is None:
        return "no ip command (iproute2)"
    if os.geteuid() != 0:
        return "network namespaces need root"
    res = subprocess.run(
        ["ip", "netns", "add", f"lrn-probe{os.getpid()}"], capture_output=True, text=True
    )
    if res.returncode != 0:
        return f"the kernel refuses network namespaces here: {res.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", f"lrn-probe{os.getpid()}"], capture_output=True)
    return None


_REASON = _why_no_namespaces()
needs_netns = pytest.mark.skipif(_REASON is not None, reason=f"cannot emulate the split: {_REASON}")


def _check_outages(result: dict, expected: int) -> None:
    assert len(result["outages"]) == expected, result["outages"]
    for o in result["outages"]:
        assert o["stop_s"] <= STOP_WITHIN_S, o  # the base stopped while the link was out
        assert o["continued"], o  # and moved again once it came back


@needs_netns
@pytest.mark.timeout(280)
def test_the_base_stops_in_an_outage_and_the_episode_goes_on():
    with link.namespaces() as (robot_ns, laptop_ns):
        r = link.run_profile(
            "bad", robot_ns, laptop_ns, episodes=1, max_steps=300, timeout_s=200, free_running=True
        )
    assert r["episodes"] == 1, r  # the episode ran to its end (it raises otherwise)
    _check_outages(r, expected=2)


@needs_netns
@pytest.mark.slow
@pytest.mark.skipif(
    not os.environ.get("LROGNAV_SLOW"), reason="long: LROGNAV_SLOW=1 pytest -m slow"
)
@pytest.mark.timeout(1500)
def test_same_episodes_same_actions_on_every_link():
    results = []
    with link.namespaces() as (robot_ns, laptop_ns):
        for name in ("loopback", "wifi", "bad"):
            results.append(link.run_profile(name, robot_ns, laptop_ns, episodes=2, max_steps=100))
    link.print_table(results)
    base = results[0]
    for r in results[1:]:
        assert r["actions"] == base["actions"], r["profile"]  # lock-step: the link only slows it
        assert (r["sr"], r["spl"]) == (base["sr"], base["spl"])
    _check_outages(results[2], expected=2)

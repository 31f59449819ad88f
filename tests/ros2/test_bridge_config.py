"""The bridge's config: flags and environment as every service, refused early when wrong."""

from __future__ import annotations

import subprocess
import sys

import pytest

from lrognav.config import load_config
from lrognav.ros2.wire import QoS, Reliability, parse_qos, parse_qos_overrides
from services.ros2_bridge.service import NAME, Ros2BridgeConfig
from tests.bus.helpers import ROOT


def test_flags_and_environment():
    env = {"LROGNAV_ROS2_BRIDGE_DISTRO": "humble", "LROGNAV_ROS2_BRIDGE_NAMESPACE": "/robot1"}
    cfg, _ = load_config(
        Ros2BridgeConfig,
        NAME,
        ["--qos", "odom=best_effort/10,camera/color/image_raw=sensor_data", "--domain-id", "9"],
        env,
    )
    assert (cfg.distro, cfg.namespace, cfg.domain_id) == ("humble", "/robot1", 9)
    assert parse_qos_overrides(cfg.qos) == {
        "odom": QoS(reliability=Reliability.BEST_EFFORT, depth=10),
        "camera/color/image_raw": parse_qos("sensor_data"),
    }


def test_domain_id_falls_back_to_ros_domain_id(monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", "42")
    assert Ros2BridgeConfig().resolved_domain_id() == 42
    assert Ros2BridgeConfig(domain_id=3).resolved_domain_id() == 3
    monkeypatch.setenv("ROS_DOMAIN_ID", "")
    assert Ros2BridgeConfig().resolved_domain_id() == 0
    monkeypatch.setenv("ROS_DOMAIN_ID", "999")
    with pytest.raises(ValueError, match="ROS_DOMAIN_ID"):
        Ros2BridgeConfig().resolved_domain_id()


@pytest.mark.parametrize(
    "bad",
    [
        {"namespace": "robot1"},
        {"node_name": "my-node"},
        {"domain_id": 300},
        {"qos": ("odometry=best_effort",)},
        {"qos": ("odom=fastest",)},
    ],
)
def test_bad_settings_are_refused(bad):
    with pytest.raises(ValueError):
        Ros2BridgeConfig(**bad)


def test_the_process_says_what_is_wrong_and_exits_1():
    res = subprocess.run(
        [sys.executable, "-m", "services.ros2_bridge", "--namespace", "robot1"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 1
    assert "namespace 'robot1' must be '/'" in res.stderr

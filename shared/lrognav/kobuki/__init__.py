"""Kobuki (TurtleBot 2) base support: protocol, kinematics, odometry, bridge core, serial link,
a thread-running driver and a virtual Kobuki on a pty. No Zenoh here; the service wraps it.

Typical use (see :mod:`lrognav.kobuki.driver`)::

    from lrognav.kobuki import KobukiDriver, KobukiDriverConfig, SerialLinkConfig

    config = KobukiDriverConfig(link=SerialLinkConfig(device_path="/dev/kobuki"))
    with KobukiDriver(config, on_output=publish) as driver:
        driver.set_velocity(0.2, 0.0)

Sources: the reference specs/kobuki_ros.md parts A, B and D.
"""

from lrognav.kobuki.battery import BatteryLevel, BatteryMonitor, BatteryStatus, BatteryThresholds
from lrognav.kobuki.bridge import (
    SAFETY_EVENTS,
    ActionOutcome,
    ActionResult,
    BridgeConfig,
    BridgeEvent,
    BridgeOutput,
    CommandOutcome,
    CommandSource,
    DiscreteMoveConfig,
    EventKind,
    KobukiBridge,
    KobukiState,
    Led,
    LedColour,
    OdometrySample,
)
from lrognav.kobuki.driver import KobukiDriver, KobukiDriverConfig
from lrognav.kobuki.kinematics import (
    AccelerationLimiter,
    AccelerationLimits,
    VelocityLimits,
    base_control_to_velocity,
    velocity_to_base_control,
)
from lrognav.kobuki.odometry import HeadingSource, OdometryConfig, OdometryIntegrator, OdometryState
from lrognav.kobuki.protocol import (
    BaseControl,
    FeedbackFrame,
    Packet,
    PacketDirection,
    PacketParser,
    ParserStats,
    encode_command,
    encode_packet,
)
from lrognav.kobuki.serial_link import (
    DeviceInfo,
    LinkEvent,
    LinkState,
    LinkStats,
    SerialLink,
    SerialLinkConfig,
)
from lrognav.kobuki.virtual import FaultConfig, VirtualKobuki, VirtualKobukiConfig, VirtualPose

__all__ = [
    "SAFETY_EVENTS",
    "AccelerationLimiter",
    "AccelerationLimits",
    "ActionOutcome",
    "ActionResult",
    "BaseControl",
    "KobukiState",
    "BatteryLevel",
    "BatteryMonitor",
    "BatteryStatus",
    "BatteryThresholds",
    "BridgeConfig",
    "BridgeEvent",
    "BridgeOutput",
    "CommandOutcome",
    "CommandSource",
    "DeviceInfo",
    "PacketDirection",
    "DiscreteMoveConfig",
    "EventKind",
    "FaultConfig",
    "FeedbackFrame",
    "HeadingSource",
    "KobukiBridge",
    "KobukiDriver",
    "KobukiDriverConfig",
    "Led",
    "LedColour",
    "LinkEvent",
    "LinkState",
    "LinkStats",
    "OdometryIntegrator",
    "OdometryConfig",
    "OdometrySample",
    "OdometryState",
    "Packet",
    "PacketParser",
    "ParserStats",
    "SerialLink",
    "SerialLinkConfig",
    "VelocityLimits",
    "VirtualKobuki",
    "VirtualKobukiConfig",
    "VirtualPose",
    "base_control_to_velocity",
    "encode_command",
    "encode_packet",
    "velocity_to_base_control",
]

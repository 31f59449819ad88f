"""Kobuki battery level from the core sensor byte, as kobuki_core reports it.

Consumes the battery voltage (``battery_dv`` / 10) and the charger state of each core packet;
produces :class:`BatteryStatus` (volts, percent, level). Source: the reference specs/kobuki_ros.md A.9.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from lrognav.kobuki.protocol import ChargerState


class BatteryLevel(Enum):
    MAXIMUM = "maximum"  # the charger says charged
    HEALTHY = "healthy"
    LOW = "low"
    DANGEROUS = "dangerous"


@dataclass(frozen=True, slots=True)
class BatteryThresholds:
    capacity_v: float = 16.5
    low_v: float = 14.0
    dangerous_v: float = 13.2

    def __post_init__(self) -> None:
        if not self.dangerous_v < self.low_v < self.capacity_v:
            raise ValueError(
                "battery thresholds must satisfy dangerous_v < low_v < capacity_v, got "
                f"{self.dangerous_v}, {self.low_v}, {self.capacity_v}"
            )


@dataclass(frozen=True, slots=True)
class BatteryStatus:
    voltage_v: float
    percent: float
    level: BatteryLevel


class BatteryMonitor:
    """Percent = clamp(5 + 95 (V - dangerous) / (capacity - dangerous), 0, 100).

    Like the driver, a "charged" report makes the measured voltage the new full capacity, and
    that capacity is kept for later packets.
    """

    def __init__(self, thresholds: BatteryThresholds | None = None) -> None:
        self.thresholds = thresholds or BatteryThresholds()
        self.capacity_v = self.thresholds.capacity_v

    def update(self, voltage_v: float, charger_state: ChargerState | None) -> BatteryStatus:
        th = self.thresholds
        if charger_state is ChargerState.CHARGED and voltage_v > th.dangerous_v:
            self.capacity_v = voltage_v
        span = self.capacity_v - th.dangerous_v
        percent = 5.0 + 95.0 * (voltage_v - th.dangerous_v) / span if span > 0 else 100.0
        percent = min(max(percent, 0.0), 100.0)
        if charger_state is ChargerState.CHARGED:
            level = BatteryLevel.MAXIMUM
        elif voltage_v > th.low_v:
            level = BatteryLevel.HEALTHY
        elif voltage_v > th.dangerous_v:
            level = BatteryLevel.LOW
        else:
            level = BatteryLevel.DANGEROUS
        return BatteryStatus(voltage_v, percent, level)

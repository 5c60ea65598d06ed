"""The vehicle's battery: a 4S pack drained by the collective thrust (crude; for SYS_STATUS and
BATTERY_STATUS, which PX4 sends and MAVSDK reads; nothing in the mock flies on it)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class Battery:
    """Capacity and drawn charge in mAh, current in A; ``update`` per inner-loop step."""

    capacity_mah: float = 5000.0
    consumed_mah: float = 0.0
    current_a: float = 0.5

    @property
    def remaining(self) -> float:
        return max(0.0, 1.0 - self.consumed_mah / self.capacity_mah)

    @property
    def voltage_v(self) -> float:
        return 4 * (3.6 + 0.6 * self.remaining) - 0.01 * self.current_a

    def update(self, thrust_norm: float, dt_s: float) -> None:
        self.current_a = 0.5 + 40.0 * thrust_norm**1.5
        self.consumed_mah += self.current_a * dt_s / 3.6

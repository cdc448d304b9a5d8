"""What a VESC measures and reports, as a pure model: battery, duty, currents, tachometer.

The fake VESC answers GET_VALUES from it over its pty, and the fast simulator reads the
same numbers in process, so the supervisor's battery filter and a driver's odometry see
one simulated VESC in every mode.
"""

from __future__ import annotations

from dataclasses import dataclass

from carctl.hw import vesc_codec as codec


@dataclass(frozen=True)
class PlantReadings:
    """What the VESC measures on the motor."""

    erpm: float
    motor_current: float


class Battery:
    """A LiPo pack: open-circuit voltage falls with charge used, sags by I·R under load."""

    def __init__(
        self,
        cells: int = 3,
        capacity_ah: float = 5.0,
        internal_resistance: float = 0.03,
        state_of_charge: float = 1.0,
    ) -> None:
        self.cells = cells
        self.capacity_ah = capacity_ah
        self.resistance = internal_resistance
        self.soc = state_of_charge
        self.amp_hours = 0.0
        self.amp_hours_charged = 0.0
        self.watt_hours = 0.0
        self.watt_hours_charged = 0.0

    def open_circuit_voltage(self) -> float:
        """4.2 V per cell full, 3.3 V empty, a little steeper at both ends."""
        s = min(1.0, max(0.0, self.soc))
        per_cell = 3.3 + 0.75 * s + 0.15 * s**4 - 0.2 * (1.0 - s) ** 6
        return self.cells * max(per_cell, 3.0)

    def voltage(self, current: float) -> float:
        return self.open_circuit_voltage() - self.resistance * current

    def draw(self, current: float, dt: float) -> None:
        ah = current * dt / 3600.0
        v = self.voltage(current)
        if ah >= 0:
            self.amp_hours += ah
            self.watt_hours += ah * v
        else:
            self.amp_hours_charged -= ah
            self.watt_hours_charged -= ah * v
        self.soc = min(1.0, max(0.0, self.soc - ah / self.capacity_ah))


class VescElectrics:
    """Battery, duty cycle, input current and tachometer from the motor's readings."""

    def __init__(self, battery: Battery, erpm_per_volt: float = 3200.0) -> None:
        self.battery = battery
        self.erpm_per_volt = erpm_per_volt
        self.tacho = 0.0
        self.tacho_abs = 0.0
        self.input_current = 0.0
        self.duty = 0.0

    def update(self, r: PlantReadings, dt: float, fault: int = 0) -> codec.Values:
        """Advance by ``dt`` seconds at the readings ``r``; the values a GET_VALUES reports."""
        v_oc = self.battery.open_circuit_voltage()
        self.duty = max(-1.0, min(1.0, r.erpm / (self.erpm_per_volt * max(v_oc, 1.0))))
        self.input_current = r.motor_current * abs(self.duty)
        self.battery.draw(self.input_current, dt)
        revs = r.erpm / 60.0 * dt * 6.0  # the tachometer counts 6 steps per electrical turn
        self.tacho += revs
        self.tacho_abs += abs(revs)
        b = self.battery
        return codec.Values(
            temp_fet=30.0 + 0.2 * abs(r.motor_current),
            temp_motor=35.0 + 0.3 * abs(r.motor_current),
            motor_current=r.motor_current,
            input_current=self.input_current,
            id_current=0.0,
            iq_current=r.motor_current,
            duty=self.duty,
            erpm=r.erpm,
            v_in=b.voltage(self.input_current),
            amp_hours=b.amp_hours,
            amp_hours_charged=b.amp_hours_charged,
            watt_hours=b.watt_hours,
            watt_hours_charged=b.watt_hours_charged,
            tachometer=round(self.tacho),
            tachometer_abs=round(self.tacho_abs),
            fault=fault,
            status=0,
        )

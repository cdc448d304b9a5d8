"""The runtime's per-scan step, as one object the runtime and ``carctl replay`` share.

Replay reproduces the car's outputs exactly only if it runs the very same sequence: swap
the driver when the ``driver`` parameter changes, step it, and after an exception or a
non-finite request forget the driver's controller state. Keeping that here, not inline
in the runtime, makes the replay run the car's code instead of a copy of it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from carctl.config import CarConfig, LidarConfig
from carctl.messages import DriveRequest, Scan, finite_request
from carctl.params import LiveParams
from carctl.pipeline.base import Driver, VehicleEstimate
from carctl.pipeline.racing.layer import RacingLayer
from carctl.pipeline.registry import make_driver

DEFAULT_MOUNT_X = LidarConfig().mount_x

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StepOutcome:
    """One scan's result: the request, or why there is none (``error``)."""

    driver: str
    request: DriveRequest | None
    error: str = ""
    friction: float | None = None  # the adapted dynamic_friction the driver had (grip)


class ScanStepper:
    """Holds the current driver and runs one scan through it, faults included."""

    def __init__(
        self,
        car: CarConfig,
        driver_name: str,
        driver: Driver | None = None,
        *,
        lockstep: bool = False,
        mount_x: float = DEFAULT_MOUNT_X,
    ) -> None:
        """``driver``: an instance to start with (e.g. a timed or trained one); it is
        swapped like any other when the ``driver`` parameter names another. ``lockstep``
        (the fast simulator, whose clock runs only when the pipeline does): a driver's
        background work is adopted at fixed scan times, not whenever its thread is done,
        so a run is the same whatever the host's load."""
        self.car = car
        self.lockstep = lockstep
        self.driver: Driver = self._prepare(
            driver if driver is not None else make_driver(driver_name, car)
        )
        self.steps_since_reset = 0  # 0: the driver has no controller state yet
        # Tracking and behaviour around the driver while ``racing.enabled`` is on.
        self.racing = RacingLayer(car, mount_x)
        self._racing_on = False

    def _prepare(self, driver: Driver) -> Driver:
        if self.lockstep and hasattr(driver, "lockstep"):
            driver.lockstep = True
        return driver

    def use(self, driver: Driver) -> None:
        """Drive with ``driver`` from the next scan (its name should be the ``driver``
        parameter's, or the next step swaps it for the registry's)."""
        self.driver = self._prepare(driver)
        self.steps_since_reset = 0

    def step(self, scan: Scan, params: LiveParams, est: VehicleEstimate) -> StepOutcome:
        """Never raises for a driver's fault: the outcome carries it and the driver is reset."""
        try:
            if params.general.driver != self.driver.name:
                self.driver = self._prepare(make_driver(params.general.driver, self.car))
                self.steps_since_reset = 0
            self.steps_since_reset += 1
            if params.racing.enabled:
                if not self._racing_on:
                    self.racing.reset()
                    self._racing_on = True
                req = self.racing.step(self.driver, scan, params, est)
            else:
                self._racing_on = False
                req = self.driver.step(scan, params, est)
        except Exception as exc:
            log.exception("driver %s failed on a scan; braking", self.driver.name)
            return self._fault(f"{type(exc).__name__}: {exc}")
        if not finite_request(req):
            log.error("driver %s asked for %r; braking", self.driver.name, req)
            return self._fault("non-finite drive request")
        return StepOutcome(self.driver.name, req)

    def _fault(self, what: str) -> StepOutcome:
        name = self.driver.name
        self.driver.reset()
        self.racing.reset()
        self.steps_since_reset = 0
        return StepOutcome(name, None, what)

"""Driver names as the command line and the live parameter ``driver`` know them."""

from __future__ import annotations

from collections.abc import Callable

from carctl.config import CarConfig
from carctl.pipeline.base import Driver
from carctl.pipeline.calibration import CalibrationDriver
from carctl.pipeline.disparity import DisparityDriver
from carctl.pipeline.learned.drivers import ImitationDriver, QlDriver
from carctl.pipeline.race.driver import RaceDriver
from carctl.pipeline.wf2 import Wf2Driver
from carctl.pipeline.wf5 import Wf5Driver

DRIVERS: dict[str, Callable[[CarConfig], Driver]] = {
    "wf5": Wf5Driver,
    "wf2": Wf2Driver,
    "disparity": DisparityDriver,
    "imitation": ImitationDriver,
    "ql": QlDriver,
    "race": RaceDriver,
    "calibrate": CalibrationDriver,
}


def make_driver(name: str, car: CarConfig) -> Driver:
    try:
        factory = DRIVERS[name]
    except KeyError:
        raise ValueError(f"unknown driver {name!r} (known: {', '.join(DRIVERS)})") from None
    return factory(car)

"""The package's shape: layer contracts and the car's process free of the simulator."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_car_process_never_loads_the_simulator() -> None:
    # What `carctl run` imports: the whole command line (its parser has every subcommand),
    # the car's stack, the runtime, the HUD. Not one module of carctl.sim.
    code = (
        "import sys; import carctl.cli as cli; cli.build_parser();"
        "import carctl.cli.run, carctl.stack.car, carctl.web.service;"
        "print(sorted(m for m in sys.modules if m.startswith('carctl.sim')))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"


def test_the_calibration_drive_on_the_car_never_loads_the_simulator() -> None:
    # `carctl calibrate` drives with these; the fit (carctl.sysid, which steps the
    # simulator's vehicle) is imported only after the car is braked and its devices closed.
    code = (
        "import sys; import carctl.cli.calibrate, carctl.stack.calibrate, carctl.stack.car;"
        "import carctl.pipeline.calibration, carctl.pipeline.grip;"
        "print(sorted(m for m in sys.modules if m.startswith(('carctl.sim', 'carctl.sysid'))))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"


def test_layer_contracts_hold() -> None:
    lint = Path(sys.executable).with_name("lint-imports")
    done = subprocess.run(
        [str(lint), "--no-cache"], cwd=ROOT, capture_output=True, text=True, check=False
    )
    assert done.returncode == 0, done.stdout[-3000:]

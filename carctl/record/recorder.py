"""RunRecorder: records a running car into MCAP, started and stopped at any time.

The car's core (:class:`carctl.runtime.core.CarCore`, in every mode) calls :meth:`on_step`
after each pipeline step and :meth:`on_tick` after each control tick; both do nothing
while no recording runs, and otherwise only encode and queue (carctl.record.writer).
Starting and stopping come from ``--record FILE``, the gamepad's ``record_button``
(toggles; a button held at start does not count), and the HUD. The parameter store is
watched all the time, so every accepted change lands in the recording at the moment the
pipeline starts using it.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import asdict
from datetime import datetime
from pathlib import Path
from typing import Any

from carctl.config import Config
from carctl.errors import UsageError
from carctl.hw.gamepad import GamepadState
from carctl.hw.vesc import VescState
from carctl.messages import Scan
from carctl.params import LiveParams, ParamStore
from carctl.pipeline.base import VehicleEstimate
from carctl.pipeline.step import StepOutcome
from carctl.record import schemas
from carctl.record.writer import McapRecorder, RecorderStats
from carctl.safety.status import ControlStatus

log = logging.getLogger(__name__)


def flat_params(values: LiveParams) -> dict[str, Any]:
    return {f"{g}.{k}": v for g, group in values.model_dump().items() for k, v in group.items()}


def _pad_json(pad: GamepadState) -> dict[str, Any]:
    return {
        "connected": pad.connected,
        "stamp": pad.stamp,
        "name": pad.name,
        "left_x": pad.left_x,
        "left_y": pad.left_y,
        "right_x": pad.right_x,
        "right_y": pad.right_y,
        "left_trigger": pad.left_trigger,
        "right_trigger": pad.right_trigger,
        "buttons": sorted(pad.buttons),
    }


def _vesc_json(v: VescState) -> dict[str, Any]:
    d = asdict(v)
    return {k: schemas.num(x) if isinstance(x, float) else x for k, x in d.items()}


class RunRecorder:
    """The car's recording switch; one recording at a time, as many as wanted per run."""

    def __init__(
        self,
        config: Config,
        store: ParamStore,
        clock: Callable[[], float],
        *,
        wall: Callable[[], datetime] = datetime.now,
        lossless: bool = False,
    ) -> None:
        """``lossless``: ``clock`` is simulated (the fast simulator), so a writer that falls
        behind makes the run wait instead of dropping what its replay needs."""
        self.config = config
        self.store = store
        self.clock = clock
        self.wall = wall
        self.lossless = lossless
        self.active: McapRecorder | None = None
        self.last_path: Path | None = None
        self.last_stats: RecorderStats | None = None
        self.finished: list[McapRecorder] = []  # stopped, maybe still writing their summary
        self.driver_fresh: Callable[[], bool] = lambda: True
        self._params = flat_params(store.current)
        self._button = config.gamepad.record_button
        self._button_was: bool | None = None  # None: not seen yet (held at start: no toggle)
        self._pad: GamepadState | None = None
        self._vesc: VescState | None = None
        self._control: tuple[str, str] | None = None
        self._unsubscribe: Callable[[], None] | None = store.subscribe(self._on_params)

    @property
    def recording(self) -> bool:
        return self.active is not None

    def default_path(self) -> Path:
        r = self.config.record
        folder = r.resolved_dir(self.config.paths)
        base = f"{r.prefix}-{self.wall():%Y%m%d-%H%M%S}"
        path = folder / f"{base}.mcap"
        n = 2
        while path.exists():
            path = folder / f"{base}_{n}.mcap"
            n += 1
        return path

    def start(self, path: Path | None = None) -> Path:
        """Start recording (to ``path`` or a new file under the data directory)."""
        if self.active is not None:
            return self.active.path
        target = path or self.default_path()
        r = self.config.record
        meta = {
            "started": self.wall().isoformat(timespec="seconds"),
            "clock_start": repr(self.clock()),
            "driver_fresh": "true" if self.driver_fresh() else "false",
            "car": self.config.car.model_dump_json(),
        }
        self.active = McapRecorder(
            target,
            metadata=meta,
            max_queue=r.max_queue,
            flush_interval=r.flush_interval,
            min_free_bytes=int(r.min_free_mb * 1e6),
            compression=r.compression,
            lossless=self.lossless,
        )
        if self._unsubscribe is None:  # started again after close()
            self._unsubscribe = self.store.subscribe(self._on_params)
        self._params = flat_params(self.store.current)
        self._put_params("snapshot", self._params)
        self._pad = self._vesc = None
        self._control = None
        self.last_path = target
        log.info("recording to %s", target)
        return target

    def stop(self) -> Path | None:
        """Stop recording; the writer thread finishes the file on its own (no blocking)."""
        rec, self.active = self.active, None
        if rec is None:
            return None
        rec.stop()
        self.finished.append(rec)
        self.last_stats = rec.stats
        log.info("recording %s stopped", rec.path)
        return rec.path

    def toggle(self) -> Path | None:
        if self.active is not None:
            return self.stop()
        return self.start()

    def close(self, timeout: float = 10.0) -> None:
        """Stop, wait until every file is complete (blocks: call at shutdown), and stop
        watching the parameter store."""
        self.stop()
        unsubscribe, self._unsubscribe = self._unsubscribe, None
        if unsubscribe is not None:
            unsubscribe()
        for rec in self.finished:
            rec.close(timeout)
        self.finished.clear()

    def status(self) -> dict[str, Any]:
        rec = self.active
        stats = rec.stats if rec else self.last_stats
        return {
            "recording": rec is not None,
            "path": str(rec.path if rec else self.last_path or ""),
            "stats": stats.as_dict() if stats else None,
        }

    # ---- hooks the runtime calls --------------------------------------------------

    def on_step(self, step: int, scan: Scan, est: VehicleEstimate, outcome: StepOutcome) -> None:
        """After each pipeline step: the scan, the estimate passed and the outcome."""
        if self.active is None:
            return
        try:
            self._on_step(self.active, step, scan, est, outcome)
        except Exception as exc:  # a recording never takes the car down with it
            self._fail(exc)

    def on_tick(
        self, pad: GamepadState | None, vesc: VescState | None, status: ControlStatus
    ) -> None:
        """After each control tick: the button, new pad/VESC states, mode changes."""
        try:
            self._check_button(pad)
            if self.active is not None:
                self._on_tick(self.active, pad, vesc, status)
        except Exception as exc:
            self._fail(exc)

    def _fail(self, exc: Exception) -> None:
        log.exception("recording stopped after an error")
        rec = self.active
        if rec is not None:
            rec.stats.problem = f"{type(exc).__name__}: {exc}"
        self.stop()

    def _on_step(
        self, rec: McapRecorder, step: int, scan: Scan, est: VehicleEstimate, outcome: StepOutcome
    ) -> None:
        out = schemas.encode_driver(
            step, outcome.driver, est, outcome.request, outcome.error, outcome.friction
        )
        rec.put_many(
            ((schemas.SCAN, schemas.encode_scan(scan, step)), (schemas.DRIVER, out)),
            scan.stamp,
        )

    def _on_tick(
        self,
        rec: McapRecorder,
        pad: GamepadState | None,
        vesc: VescState | None,
        status: ControlStatus,
    ) -> None:
        now = status.time
        if pad is not None and pad is not self._pad:
            self._pad = pad
            rec.put(schemas.GAMEPAD, now, schemas.dumps(_pad_json(pad)))
        if vesc is not None and vesc is not self._vesc:
            self._vesc = vesc
            rec.put(schemas.VESC, now, schemas.dumps(_vesc_json(vesc)))
        cmd = status.command
        if cmd is not None:
            payload = schemas.encode_command(cmd.servo, cmd.erpm, cmd.brake_current, status.sent)
            rec.put(schemas.COMMAND, now, payload)
        key = (status.mode, status.reason)
        if key != self._control:
            self._control = key
            msg = {
                "mode": status.mode,
                "reason": status.reason,
                "speed": schemas.num(status.speed),
                "steering": schemas.num(status.steering),
                "braking": status.braking,
                "filters": dict(status.filters),
            }
            rec.put(schemas.CONTROL, now, schemas.dumps(msg), droppable=False)

    def _check_button(self, pad: GamepadState | None) -> None:
        if not self._button:
            return
        held = pad is not None and pad.pressed(self._button)
        was, self._button_was = self._button_was, held
        if was is False and held:
            self.toggle()
            log.info("gamepad %s: recording %s", self._button, "on" if self.active else "off")

    def _on_params(self, new: LiveParams, flat: dict[str, Any]) -> None:
        changed = {k: v for k, v in flat.items() if self._params.get(k) != v}
        self._params = dict(flat)
        if changed and self.active is not None:
            self._put_params("change", changed)

    def _put_params(self, kind: str, values: dict[str, Any]) -> None:
        rec = self.active
        if rec is None:
            return
        try:
            payload = schemas.encode_params(kind, values)
        except (TypeError, ValueError) as exc:  # never let a recording refuse a change
            rec.stats.problem = f"parameters not recordable: {exc}"
            return
        rec.put(schemas.PARAMS, self.clock(), payload, droppable=False)


def check_record_path(path: Path) -> None:
    """Refuse a ``--record FILE`` that cannot be written before anything starts (exit 2),
    instead of a recording thread that fails silently once the car drives."""
    if path.is_dir():
        raise UsageError("--record", str(path), "is a directory; give a file name")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("ab"):
            pass
    except OSError as exc:
        raise UsageError("--record", str(path), f"cannot write: {exc.strerror or exc}") from None

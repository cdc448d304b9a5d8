"""Static configuration: device addresses, car constants, simulator physics, paths.

Loaded once from TOML and validated by pydantic; unknown keys, wrong types and values out
of range stop the start with the file, the key and the reason. Live (tunable) parameters
are in :mod:`carctl.params`, not here.
"""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StringConstraints,
    ValidationError,
    model_validator,
)

from carctl.errors import ConfigError

FileStem = Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$", max_length=64)]
"""A file name prefix: starts with a letter or digit, no path separators."""
SubFolder = Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9_.-]*$", max_length=64)]
"""One folder name under the data directory (empty: the data directory itself)."""


class _Section(BaseModel):
    # Strict: TOML ``true`` is not a wheelbase and "3" is not a port.
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class CarConfig(_Section):
    """Constants of the car (docs/algorithms.md#the-car-and-its-constants); shared by the
    controller and the simulator."""

    wheelbase: float = Field(0.325, gt=0.05, le=2.0, description="m, front to rear axle")
    mass: float = Field(3.5, gt=0.1, le=100.0, description="kg")
    length: float = Field(0.55, gt=0.05, le=3.0, description="m, footprint incl. mounts")
    width: float = Field(0.30, gt=0.05, le=2.0, description="m, footprint incl. mounts")
    cg_to_front_axle: float = Field(0.15, gt=0.0, le=2.0, description="m")
    max_steering_angle_deg: float = Field(30.0, gt=1.0, le=60.0, description="mechanical limit")
    speed_to_erpm_gain: float = Field(3465.0, gt=0.0, description="ERPM per m/s")
    max_erpm: float = Field(35000.0, gt=0.0, description="VESC speed limit, sets top speed")
    servo_center: float = Field(0.5, ge=0.0, le=1.0, description="servo position, straight")
    servo_gain: float = Field(-0.9549, description="servo position per radian (sign = wiring)")
    servo_min: float = Field(0.0, ge=0.0, le=1.0)
    servo_max: float = Field(1.0, ge=0.0, le=1.0)
    max_brake_current: float = Field(20.0, gt=0.0, le=200.0, description="A")

    @model_validator(mode="after")
    def _check(self) -> CarConfig:
        if self.servo_min >= self.servo_max:
            raise ValueError("servo_min must be below servo_max")
        if self.cg_to_front_axle >= self.wheelbase:
            raise ValueError("cg_to_front_axle must be shorter than the wheelbase")
        if self.servo_gain == 0:
            raise ValueError("servo_gain must not be 0")
        return self

    @property
    def max_steering_angle(self) -> float:
        return math.radians(self.max_steering_angle_deg)

    @property
    def top_speed(self) -> float:
        return self.max_erpm / self.speed_to_erpm_gain

    def speed_to_erpm(self, speed: float) -> float:
        return max(-self.max_erpm, min(self.max_erpm, speed * self.speed_to_erpm_gain))

    def erpm_to_speed(self, erpm: float) -> float:
        return erpm / self.speed_to_erpm_gain

    def steering_to_servo(self, angle: float) -> float:
        servo = self.servo_center + self.servo_gain * angle
        return max(self.servo_min, min(self.servo_max, servo))

    def servo_to_steering(self, servo: float) -> float:
        angle = (servo - self.servo_center) / self.servo_gain
        limit = self.max_steering_angle
        return max(-limit, min(limit, angle))


class LidarConfig(_Section):
    """Where the Hokuyo is on the network and on the car."""

    host: str = "192.168.0.10"
    port: int = Field(10940, ge=1, le=65535)
    mount_x: float = Field(0.20, ge=-2.0, le=2.0, description="m ahead of the centre of mass")
    scan_timeout: float = Field(
        0.5, gt=0.05, le=10.0, description="s without data before the link counts as lost"
    )
    reconnect_max: float = Field(
        5.0, gt=0.0, le=60.0, description="s, longest wait between reconnection attempts"
    )


class VescConfig(_Section):
    """The FOCBOX's serial port."""

    port: str = "/dev/vesc"
    baudrate: int = Field(115200, gt=0)
    poll_rate: float = Field(50.0, ge=20.0, le=500.0, description="Hz, GET_VALUES requests")
    reply_timeout: float = Field(
        0.5, gt=0.01, le=10.0, description="s without a reply before the link counts as lost"
    )
    reconnect_max: float = Field(
        2.0, gt=0.0, le=60.0, description="s, longest wait between attempts to reopen the port"
    )


ButtonName = Literal[
    "a", "b", "x", "y", "lb", "rb", "view", "menu", "xbox", "left_stick", "right_stick"
]


class GamepadConfig(_Section):
    """Which evdev device is the gamepad and how its axes map (docs/protocols.md)."""

    name: str = Field("", description="substring of the device name; empty = any gamepad")
    uniq: str = Field("", description="exact uniq (Bluetooth MAC); empty = any")
    profile: Literal["auto", "xpadneo", "xpad", "bluetooth"] = Field(
        "auto", description="axis/button mapping; auto picks it from the capabilities"
    )
    dead_zone: float = Field(0.08, ge=0.0, le=0.5, description="stick fraction read as 0")
    rescan_interval: float = Field(
        1.0, gt=0.0, le=60.0, description="s between searches while no pad is connected"
    )
    record_button: ButtonName | Literal[""] = Field(
        "view", description="press to start/stop a recording; empty = no button"
    )


class TyreConfig(_Section):
    """Simulated tyres and body (single-track model)."""

    cornering_stiffness_front: float = Field(
        4.718, gt=0.0, description="lateral force per normal force per rad of slip"
    )
    cornering_stiffness_rear: float = Field(5.456, gt=0.0)
    yaw_inertia: float = Field(0.047, gt=0.0, description="kg m^2")
    kinematic_below: float = Field(0.6, ge=0.05, le=5.0, description="m/s, blend to kinematic")
    rear_grip: float = Field(
        1.2, ge=0.5, le=2.0, description="rear/front friction ratio; > 1 is a stable setup"
    )
    cg_height: float = Field(0.05, ge=0.0, le=0.5, description="m, for load transfer")


class PlantConfig(_Section):
    """Where the simulated car differs from what ``[car]`` says it is: a car whose constants
    are to be identified (``carctl sysid``). Unset keys are the ``[car]`` values."""

    speed_to_erpm_gain: float | None = Field(
        None, gt=0.0, description="ERPM per m/s the simulated drivetrain really has"
    )
    servo_center: float | None = Field(
        None, ge=0.0, le=1.0, description="servo position that really steers straight"
    )

    def car(self, car: CarConfig) -> CarConfig:
        """``car`` with these overrides: the constants the simulated car obeys."""
        changes = {k: v for k, v in self.model_dump().items() if v is not None}
        return car.model_copy(update=changes) if changes else car


class MuPatch(_Section):
    """A round region of the simulated floor with its own friction (a wet patch)."""

    x: float = Field(description="m, centre in track coordinates")
    y: float = Field(description="m")
    radius: float = Field(gt=0.0, le=1000.0, description="m")
    mu: float = Field(gt=0.0, le=2.0, description="friction coefficient inside")
    start: float = Field(0.0, ge=0.0, description="s of simulated time the patch appears at")
    end: float | None = Field(None, gt=0.0, description="s it is gone at (None: never)")

    @model_validator(mode="after")
    def _ends_after_start(self) -> MuPatch:
        if self.end is not None and self.end <= self.start:
            raise ValueError(f"end ({self.end}) must be after start ({self.start})")
        return self


class SimConfig(_Section):
    """The built-in simulator's physics and sensors."""

    mu: float = Field(0.9, gt=0.0, le=2.0, description="tyre/floor friction coefficient")
    physics_dt: float = Field(0.002, gt=0.0, le=0.01, description="s, integration step")
    motor_accel_max: float = Field(7.0, gt=0.0, le=50.0, description="m/s^2 the motor can give")
    brake_decel_per_amp: float = Field(0.5, gt=0.0, description="m/s^2 per A of brake current")
    speed_loop_gain: float = Field(12.0, gt=0.0, description="1/s, VESC ERPM loop stiffness")
    drag: float = Field(0.02, ge=0.0, description="1/m, aerodynamic drag per mass (a = c v^2)")
    rolling_resistance: float = Field(0.2, ge=0.0, description="m/s^2")
    servo_rate: float = Field(6.0, gt=0.0, description="rad/s steering slew rate")
    actuation_delay: float = Field(0.02, ge=0.0, le=0.5, description="s, command to actuator")
    lidar_rate: float = Field(40.0, gt=0.0, le=200.0, description="Hz")
    lidar_noise: float = Field(0.01, ge=0.0, le=1.0, description="m, Gaussian range noise (1σ)")
    lidar_dropout: float = Field(0.0, ge=0.0, le=1.0, description="fraction of invalid returns")
    lidar_spurious: float = Field(
        0.0, ge=0.0, le=1.0, description="fraction of beams with a short spurious return"
    )
    odometry_scale: float = Field(
        1.0,
        gt=0.5,
        le=1.5,
        description="wheel speed the simulated VESC reports per true m/s (1.05 = 5 % over)",
    )
    tyres: TyreConfig = TyreConfig()
    plant: PlantConfig = PlantConfig()
    mu_patches: list[MuPatch] = Field(
        default_factory=list, description="regions with their own μ; the last one that holds wins"
    )


class PathsConfig(_Section):
    """Where carctl keeps what it records and the live parameters it persists."""

    data_dir: str = "~/.local/share/carctl"
    params_file: str = "params.json"
    sim_params_file: str = "sim-params.json"

    def resolved_data_dir(self) -> Path:
        return Path(self.data_dir).expanduser()

    def under(self, name: str) -> Path:
        """``name`` as given when absolute (``~`` expanded), else under the data dir."""
        p = Path(name).expanduser()
        return p if p.is_absolute() else self.resolved_data_dir() / p

    def resolved_params_file(self) -> Path:
        return self.under(self.params_file)

    def resolved_sim_params_file(self) -> Path:
        return self.under(self.sim_params_file)


class TelemetryConfig(_Section):
    """The run's telemetry CSV (carctl.telemetry): windows, file naming, rotation, disk floor."""

    enabled: bool = Field(True, description="write a CSV per run under paths.data_dir")
    prefix: FileStem = Field(
        "telemetry", description="file name prefix: {prefix}-{YYYYmmdd-HHMMSS}.csv"
    )
    subdir: SubFolder = Field(
        "telemetry", description="folder under paths.data_dir; empty = data_dir itself"
    )
    interval: float = Field(0.05, ge=0.01, le=1.0, description="s between samples (seed: 0.05)")
    length: int = Field(100, ge=1, le=100000, description="samples in the ...Time windows")
    smooth: int = Field(10, ge=1, le=10000, description="samples in the ...Smooth windows")
    rotate_mb: float = Field(64.0, ge=0.1, le=4096.0, description="MB per file before -part2")
    min_free_mb: float = Field(
        200.0, ge=0.0, le=100000.0, description="MB free below which writing stops"
    )
    flush_interval: float = Field(
        0.5, gt=0.0, le=1.0, description="s between writes to the file (kill -9 loses less)"
    )

    def resolved_dir(self, paths: PathsConfig) -> Path:
        return paths.resolved_data_dir() / self.subdir

    @property
    def rotate_bytes(self) -> int:
        return int(self.rotate_mb * 1e6)

    @property
    def min_free_bytes(self) -> int:
        return int(self.min_free_mb * 1e6)


class SafetyConfig(_Section):
    """The safety supervisor (carctl.safety): dead-man roles, teleop caps, filter limits."""

    manual_button: ButtonName = Field("lb", description="gamepad dead-man for teleoperation")
    autonomous_button: ButtonName = Field("rb", description="gamepad dead-man for the driver")
    heartbeat_expiry: float = Field(
        0.2, gt=0.0, le=1.0, description="s a HUD hold-to-drive beat stays valid"
    )
    scan_max_age: float = Field(0.1, gt=0.0, le=1.0, description="s before a scan is stale")
    vesc_max_age: float = Field(0.2, gt=0.0, le=1.0, description="s before the VESC state is stale")
    manual_max_speed: float = Field(
        2.0, ge=0.0, le=20.0, description="m/s, teleop speed at full throttle"
    )
    manual_reverse_speed: float = Field(
        1.0, ge=0.0, le=5.0, description="m/s, teleop reverse speed at full left trigger"
    )
    crawl_speed: float = Field(
        0.5, ge=0.0, le=2.0, description="m/s, teleop cap once the battery is at cut-off"
    )
    emergency_stop: bool = Field(
        True,
        description="autonomous: brake for objects in the corridor within stopping distance",
    )
    estop_margin: float = Field(
        0.3, ge=0.0, le=5.0, description="m added to the stopping distance v^2/(2 mu g)"
    )
    estop_side_margin: float = Field(
        0.02, ge=0.0, le=1.0, description="m added to each side of the car's width"
    )
    estop_hold: float = Field(
        3.0, ge=0.0, le=30.0, description="s the corridor must stay clear before driving on"
    )
    estop_min_speed: float = Field(
        0.3, ge=0.0, le=5.0, description="m/s below which the emergency stop does not trigger"
    )
    estop_min_beams: int = Field(
        3,
        ge=1,
        le=10,
        description="adjacent beams that must see an object before it can stop the car; "
        "1 = any single return",
    )
    battery_cells: int = Field(0, ge=0, le=12, description="LiPo cells; 0 = detect at start")
    battery_warn_cell: float = Field(3.7, ge=3.0, le=4.2, description="V per cell, HUD warning")
    battery_cutoff_cell: float = Field(
        3.6, ge=3.0, le=4.2, description="V per cell, refuse autonomous, teleop crawls"
    )
    battery_filter: float = Field(
        1.0, gt=0.0, le=30.0, description="s, low-pass time constant against load sag"
    )
    battery_sustain: float = Field(
        2.0, ge=0.0, le=60.0, description="s below the cut-off before it counts"
    )

    @model_validator(mode="after")
    def _check(self) -> SafetyConfig:
        if self.manual_button == self.autonomous_button:
            raise ValueError("manual_button and autonomous_button must differ")
        if self.battery_cutoff_cell > self.battery_warn_cell:
            raise ValueError("battery_cutoff_cell must not be above battery_warn_cell")
        return self


class WebConfig(_Section):
    """The HUD: where it listens and who may change things."""

    enabled: bool = Field(True, description="serve the HUD")
    host: str = Field("127.0.0.1", description="bind address; 0.0.0.0 for the track's Wi-Fi")
    port: int = Field(8080, ge=0, le=65535, description="TCP port (0 = any free port)")
    token: str = Field(
        "", description="access token; empty = generated at first start, kept in token_file"
    )
    token_file: str = Field(
        "hud-token", min_length=1, description="the generated token, under data_dir (0600)"
    )
    tls_cert: str = Field(
        "", description="PEM certificate (carctl cert), under data_dir; empty = plain http"
    )
    tls_key: str = Field("", description="PEM private key of tls_cert, under data_dir")
    allowed_origins: list[str] = Field(
        default_factory=list, description="websocket/POST origins; empty = the page's own host"
    )
    presets_dir: str = Field("presets", description="parameter presets, under data_dir")
    telemetry_hz: float = Field(30.0, gt=0.0, le=100.0, description="per-client send cap")
    scan_hz: float = Field(15.0, gt=0.0, le=40.0, description="per-client scan send cap")
    scan_points: int = Field(360, ge=10, le=1081, description="scan points sent to the HUD")
    feed_interval: float = Field(
        0.04, gt=0.0, le=0.05, description="s between HUD rows (<= 0.05 for >= 20 Hz)"
    )
    # What one client may cost the car's event loop (docs/hud.md).
    spectator_token: str = Field(
        "", description="read-only token for spectators (16-256 URL-safe chars); empty = none"
    )
    max_clients: int = Field(8, ge=1, le=64, description="websocket clients at once")
    max_connections: int = Field(512, ge=8, le=768, description="TCP connections at once")
    ws_rate: float = Field(
        50.0, ge=5.0, le=500.0, description="messages/s per websocket (burst: 2 s worth)"
    )
    http_rate: float = Field(
        20.0, ge=1.0, le=1000.0, description="requests/s per client address (burst: 2 s worth)"
    )
    auth_timeout: float = Field(
        5.0, ge=0.5, le=60.0, description="s a new websocket has to send its token"
    )
    idle_timeout: float = Field(
        10.0, ge=1.0, le=300.0, description="s for a request head, after connecting or a reply"
    )
    report_jobs: int = Field(1, ge=1, le=4, description="reports rendered at once (processes)")
    record_debounce: float = Field(
        1.0, ge=1.0, le=60.0, description="s between two record switches from the HUD"
    )

    def resolved_presets_dir(self, paths: PathsConfig) -> Path:
        return paths.under(self.presets_dir)

    @model_validator(mode="after")
    def _check(self) -> WebConfig:
        if bool(self.tls_cert) != bool(self.tls_key):
            raise ValueError("tls_cert and tls_key must be set together (or both left empty)")
        if self.spectator_token:
            if not re.fullmatch(r"[A-Za-z0-9_\-.~]{16,256}", self.spectator_token):
                raise ValueError("spectator_token must be 16-256 URL-safe characters")
            if self.spectator_token == self.token:
                raise ValueError("spectator_token must differ from token")
        return self

    def resolved_token_file(self, paths: PathsConfig) -> Path:
        return paths.under(self.token_file)

    def resolved_tls(self, paths: PathsConfig) -> tuple[Path, Path] | None:
        """(certificate, key) when TLS is configured, else None."""
        if not self.tls_cert:
            return None
        return paths.under(self.tls_cert), paths.under(self.tls_key)


LogLevel = Literal["debug", "info", "warning", "error"]


class LogConfig(_Section):
    """Logging: one line per event; under systemd the journal keeps them."""

    level: LogLevel = Field("info", description="level for all of carctl")
    levels: dict[str, LogLevel] = Field(
        default_factory=dict,
        description='per logger, e.g. {"carctl.hw.vesc" = "debug"}',
    )


class ServiceConfig(_Section):
    """Running as a systemd service (``Type=notify``)."""

    ready_timeout: float = Field(
        20.0,
        gt=0.0,
        le=600.0,
        description="s to wait for the LiDAR and the VESC before READY=1 anyway (degraded)",
    )


class RecordConfig(_Section):
    """MCAP recordings (carctl.record): where, how they are named, how the writer buffers."""

    subdir: SubFolder = Field(
        "recordings", description="folder under paths.data_dir; empty = data_dir itself"
    )
    prefix: FileStem = Field("run", description="file name prefix: {prefix}-{YYYYmmdd-HHMMSS}.mcap")
    compression: Literal["lz4", "zstd", "none"] = Field("lz4", description="chunk compression")
    max_queue: int = Field(
        512, ge=16, le=100000, description="scans/states waiting for the writer before drops"
    )
    flush_interval: float = Field(
        0.5, gt=0.0, le=5.0, description="s between writes to the file (a crash loses less)"
    )
    min_free_mb: float = Field(
        200.0, ge=0.0, le=100000.0, description="MB free below which recording stops"
    )

    def resolved_dir(self, paths: PathsConfig) -> Path:
        return paths.resolved_data_dir() / self.subdir


class Config(_Section):
    """The whole static configuration (config.toml)."""

    car: CarConfig = CarConfig()
    lidar: LidarConfig = LidarConfig()
    vesc: VescConfig = VescConfig()
    gamepad: GamepadConfig = GamepadConfig()
    sim: SimConfig = SimConfig()
    paths: PathsConfig = PathsConfig()
    telemetry: TelemetryConfig = TelemetryConfig()
    safety: SafetyConfig = SafetyConfig()
    web: WebConfig = WebConfig()
    record: RecordConfig = RecordConfig()
    log: LogConfig = LogConfig()
    service: ServiceConfig = ServiceConfig()

    @model_validator(mode="after")
    def _check_record_button(self) -> Config:
        b = self.gamepad.record_button
        if b and b in (self.safety.manual_button, self.safety.autonomous_button):
            raise ValueError(f"gamepad.record_button {b!r} is a dead-man button")
        return self


def _format_loc(loc: tuple[int | str, ...]) -> str:
    return ".".join(str(part) for part in loc) or "(top level)"


def parse_config(data: dict[str, Any], source: str = "<config>") -> Config:
    """Validate a configuration mapping; the first error names the key and the reason."""
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        problems = [
            (
                _format_loc(tuple(e["loc"])),
                "unknown key" if e["type"] == "extra_forbidden" else e["msg"],
            )
            for e in exc.errors()
        ]
        key, reason = problems[0]
        for other_key, other_reason in problems[1:]:
            reason += f"; {other_key}: {other_reason}"
        raise ConfigError(source, key, reason) from None


def load_config(path: Path | None) -> Config:
    """Read and validate a TOML file; ``None`` gives the built-in defaults."""
    if path is None:
        return Config()
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(str(path), "", f"cannot read: {exc.strerror}") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(str(path), "", f"not valid TOML: {exc}") from None
    return parse_config(data, str(path))

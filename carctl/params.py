"""Live parameters: the dynamic-reconfigure set.

Each parameter is a pydantic field with default, range, step, unit, description and group;
the schema the HUD renders is generated from these models. :class:`ParamStore` holds one
immutable, validated snapshot; the pipeline reads ``store.current`` once per cycle, so a
change applies atomically within one cycle and an invalid change applies nothing.

Values are checked strictly against their JSON type: a float takes a JSON number (an
integer too), never ``true`` or ``"5"``; a bool only ``true``/``false``; an integer or a
numbered choice only an integer. Guessing what a client meant is how ``use_voxel: "no"``
would switch the voxels on.
"""

from __future__ import annotations

import asyncio
import json
import re
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Annotated, Any, Literal, get_args

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError

from carctl.errors import UsageError
from carctl.files import sweep_temp_files, write_atomically

DriverName = Literal["wf5", "wf2", "disparity", "imitation", "ql", "race", "calibrate"]
DRIVER_LABELS = {
    "wf5": "WF5: wall following 5",
    "wf2": "WF2: wall following 2",
    "disparity": "disparity extender",
    "imitation": "imitation: MLP trained on WF5",
    "ql": "QL hybrid: WF5 + learned deltas",
    "race": "race: map the track, then race the raceline",
    "calibrate": "calibrate: the scripted calibration drive (open floor only; stops by itself)",
}


def _int_choice(value: Any) -> Any:
    """``true`` equals 1 in Python and ``1.0`` equals 1, but neither is a numbered choice:
    refuse them instead of guessing."""
    if isinstance(value, bool):
        raise ValueError("expected one of the choices, not true/false")
    if not isinstance(value, int):
        raise ValueError(f"expected one of the numbered choices, not {json_type(value)}")
    return value


def json_type(value: Any) -> str:
    """What a refused value was, in JSON's words, for a one-line reason."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return "an integer"
    if isinstance(value, float):
        return "a number with a fraction"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list | tuple):
        return "a list"
    if isinstance(value, dict):
        return "an object"
    return type(value).__name__


TargetMethod = Annotated[Literal[0, 1, 2], BeforeValidator(_int_choice)]
TARGET_METHOD_LABELS = {
    0: "0: track centre",
    1: "1: tangents to the widened wall circles",
    2: "2: farthest straight line to a centre point",
}


def param(
    default: Any,
    description: str,
    *,
    ge: float | None = None,
    le: float | None = None,
    step: float | None = None,
    unit: str = "",
    labels: Mapping[Any, str] | None = None,
    log: bool = False,
) -> Any:
    """A live parameter field; ``step``, ``unit`` and the choices' ``labels`` travel in the
    JSON schema for the HUD. ``log`` marks a value whose effect scales by ratios (a gain):
    a search samples it on a log scale."""
    extra: dict[str, Any] = {"unit": unit}
    if step is not None:
        extra["step"] = step
    if log:
        extra["log"] = True
    if labels is not None:
        extra["labels"] = {str(k): v for k, v in labels.items()}
    return Field(default, ge=ge, le=le, description=description, json_schema_extra=extra)


class ParamGroup(BaseModel):
    """Base of every parameter group: immutable, strict about unknown keys."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class GeneralParams(ParamGroup):
    """Which driver runs, and the physics every driver shares."""

    driver: DriverName = param(
        "wf5", "Driving algorithm that runs on every scan", labels=DRIVER_LABELS
    )
    dynamic_friction: float = param(
        0.9,
        "Friction coefficient μ the driver assumes for corner speeds, braking and the "
        "steering limit",
        ge=0.0,
        le=1.5,
        step=0.01,
    )


class DisparityParams(ParamGroup):
    """The disparity extender (docs/algorithms.md#disparity-extender), the 2019 F1/10 winner."""

    disparity_threshold: float = param(
        0.25,
        "Range jump between beams that counts as an edge",
        ge=0.05,
        le=2.0,
        step=0.01,
        unit="m",
    )
    car_half_width: float = param(
        0.35,
        "Half the car width plus margin, extended over each edge",
        ge=0.05,
        le=1.0,
        step=0.01,
        unit="m",
    )
    side_clearance: float = param(
        0.3, "Do not turn toward a side closer than this", ge=0.0, le=2.0, step=0.01, unit="m"
    )
    disparity_max_speed: float = param(
        6.0, "Speed with free distance ahead", ge=0.0, le=20.0, step=0.1, unit="m/s"
    )
    disparity_min_speed: float = param(
        1.5, "Speed when the free distance ahead is short", ge=0.0, le=10.0, step=0.1, unit="m/s"
    )
    speed_distance_gain: float = param(
        0.9,
        "Speed per metre of free distance ahead (times sqrt of μ)",
        ge=0.0,
        le=10.0,
        step=0.05,
        unit="1/s",
    )


class WallFollowingParams(ParamGroup):
    """Wall following 5 (docs/algorithms.md#wall-following-5-wf5), the main driver."""

    usable_laser_range: float = param(
        240.0,
        "Central field of view the walls are taken from",
        ge=0.0,
        le=270.0,
        step=1.0,
        unit="°",
    )
    usable_laser_range_wall_detection: float = param(
        200.0,
        "Central field of view searched for the gap between left and right wall",
        ge=0.0,
        le=270.0,
        step=1.0,
        unit="°",
    )
    max_laser_range: float = param(
        30.0, "Returns farther than this are dropped", ge=0.0, le=30.0, step=0.1, unit="m"
    )
    target_method: TargetMethod = param(
        0,
        "Where the car aims: 0 = track centre, 1 = tangents to the widened wall circles, "
        "2 = farthest straight line to a centre point",
        labels=TARGET_METHOD_LABELS,
    )
    use_voxel: bool = param(
        False, "Take the walls from the recognition pipeline (voxels, clusters, walls)"
    )
    drop_lone_returns: bool = param(
        False,
        "Ignore returns no neighbouring beam agrees with (dust, spurious beams) before "
        "fitting the walls",
    )
    use_obstacle_avoidance: bool = param(
        False,
        "Steer through the free gap when something blocks the line ahead (takes the walls "
        "from the recognition chain, as use_voxel does)",
    )
    obstacle_recovery: bool = param(
        True,
        "With use_obstacle_avoidance: once the car has stood 0.5 s before a block it found no "
        "way past, back off up to 0.5 m at 0.5 m/s, turning the nose toward its target, and "
        "try again (only after a stop it braked for, only while the path backed along is clear)",
    )
    safety_wall_distance: float = param(
        0.3,
        "Clearance to the walls kept by target methods 1 and 2",
        ge=0.0,
        le=2.0,
        step=0.01,
        unit="m",
    )
    max_predicted_distance: float = param(
        2.0,
        "Upper bound of the look-ahead d = 0.1 + 0.35 v",
        ge=0.0,
        le=10.0,
        step=0.05,
        unit="m",
    )
    emergency_slowdown: bool = param(
        True, "Slow down when the target or the free distance ahead is unexpectedly short"
    )
    advanced_trajectory: float = param(
        0.0,
        "Share of the half track width to move toward the outside before a curve",
        ge=0.0,
        le=1.0,
        step=0.05,
    )
    advanced_trajectory_distance: float = param(
        0.0,
        "Distance before a curve entry where the outside line begins",
        ge=0.0,
        le=20.0,
        step=0.1,
        unit="m",
    )
    radius_curve_entry_proportion: float = param(
        1.1,
        "Ratio of the wall radii above which a curve lies ahead",
        ge=0.0,
        le=3.0,
        step=0.01,
    )
    max_speed: float = param(9.0, "Speed never exceeded", ge=0.0, le=20.0, step=0.1, unit="m/s")
    min_speed: float = param(
        1.5,
        "Speed never undercut while driving (the seed's floor); with obstacle avoidance it "
        "yields to what stops the car 0.2 m short of a return on its steered path",
        ge=0.0,
        le=5.0,
        step=0.1,
        unit="m/s",
    )
    min_possible_steering_angle: float = param(
        0.05,
        "Share of the maximum steering angle always allowed, whatever the speed",
        ge=0.0,
        le=0.99,
        step=0.01,
    )
    max_steering_angle: float = param(
        30.0,
        "Steering limit (the car's mechanical limit also applies)",
        ge=0.0,
        le=60.0,
        step=0.5,
        unit="°",
    )
    brake_safety_margin: float = param(
        0.45,
        "Safety margin c added to the braking point",
        ge=0.0,
        le=2.0,
        step=0.01,
        unit="m",
    )
    pid_p: float = param(
        1.0, "Steering PID proportional gain", ge=0.0, le=10.0, step=0.01, log=True
    )
    pid_i: float = param(0.1, "Steering PID integral gain", ge=0.0, le=10.0, step=0.01, log=True)
    pid_d: float = param(
        0.005, "Steering PID derivative gain", ge=0.0, le=10.0, step=0.001, log=True
    )
    anti_windup: float = param(
        0.2, "Clamp of the PID integral", ge=0.0, le=10.0, step=0.01, unit="s"
    )


class Wf2Params(ParamGroup):
    """Wall following 2 (docs/algorithms.md#wall-following-2-wf2), the predecessor WF5 must
    beat."""

    wf2_usable_laser_range: float = param(
        220.0, "Central field of view used", ge=0.0, le=270.0, step=1.0, unit="°"
    )
    wf2_corner_cutting: float = param(
        1.2, "Base look-ahead distance", ge=0.0, le=10.0, step=0.05, unit="m"
    )
    wf2_straight_smoothing: float = param(
        1.0, "Extra look-ahead at full relative speed", ge=0.0, le=10.0, step=0.05, unit="m"
    )
    wf2_pid_p: float = param(
        4.0, "Steering PID proportional gain", ge=0.0, le=20.0, step=0.01, log=True
    )
    wf2_pid_i: float = param(
        0.2, "Steering PID integral gain", ge=0.0, le=10.0, step=0.01, log=True
    )
    wf2_pid_d: float = param(
        0.02, "Steering PID derivative gain", ge=0.0, le=10.0, step=0.001, log=True
    )
    wf2_anti_windup: float = param(
        0.2, "Clamp of the PID integral", ge=0.0, le=10.0, step=0.01, unit="s"
    )
    wf2_max_speed: float = param(
        15.4,
        "Speed at relative speed 1 (the seed's 20000 ERPM)",
        ge=0.0,
        le=20.0,
        step=0.1,
        unit="m/s",
    )
    wf2_min_speed: float = param(
        2.0,
        "Speed at relative speed 0 (the seed's throttle floor, 0.2 of the top speed)",
        ge=0.0,
        le=5.0,
        step=0.1,
        unit="m/s",
    )


class BoxingParams(ParamGroup):
    """Recognition stage 1 (docs/algorithms.md#boxing-voxels): points to a scored voxel grid."""

    voxel_size: float = param(
        0.15,
        "Edge length of one voxel (below 1 mm counts as 1 mm)",
        ge=0.0,
        le=10.0,
        step=0.01,
        unit="m",
    )
    lidar_point_percentage: float = param(
        0.5,
        "Share of the points used, evenly spaced over the scan",
        ge=0.0,
        le=1.0,
        step=0.05,
    )
    filter_by_min_score_enabled: bool = param(True, "Drop voxels whose score is too low")
    filter_by_min_score: float = param(
        0.002,
        "Least score (point count / largest point count) a voxel keeps",
        ge=0.0,
        le=1.0,
        step=0.001,
    )
    sor_enabled: bool = param(
        False, "Statistical outlier removal on the points before they are boxed"
    )
    sor_neighbours: int = param(
        8, "Neighbours whose mean distance the outlier removal compares", ge=1, le=50, step=1
    )
    sor_std_ratio: float = param(
        1.0,
        "Points whose mean neighbour distance exceeds the mean by this many standard "
        "deviations are outliers",
        ge=0.0,
        le=10.0,
        step=0.1,
    )


class ClusteringParams(ParamGroup):
    """Recognition stage 2 (docs/algorithms.md#clustering): DBSCAN over the voxel centres."""

    cluster_minimum_points: int = param(
        3,
        "Voxels within the radius (itself included) that make a voxel a core voxel",
        ge=1,
        le=50,
        step=1,
    )
    cluster_epsilon: float = param(
        0.5, "Neighbourhood radius of DBSCAN", ge=0.0, le=10.0, step=0.01, unit="m"
    )


class WallDetectionParams(ParamGroup):
    """Recognition stage 3 (docs/algorithms.md#wall-detection): walls and obstacles."""

    wall_search_radius: float = param(
        0.5,
        "Depth ahead of the car searched for the leftmost and rightmost cluster",
        ge=0.1,
        le=10.0,
        step=0.05,
        unit="m",
    )
    use_prediction_for_walls: bool = param(
        True, "Join clusters that lie on a wall's circle to that wall"
    )
    use_prediction_for_obstacles: bool = param(
        True, "Never count clusters that lie on a wall's circle as obstacles"
    )
    distance_from_circle_threshold: float = param(
        0.4,
        "Distance from a wall circle within which a voxel counts as on that wall",
        ge=0.0,
        le=4.0,
        step=0.01,
        unit="m",
    )
    regression_minimum_score: int = param(
        3, "Voxels of a cluster that must lie on a wall circle to join it", ge=1, le=10, step=1
    )
    minimum_confidence: float = param(
        0.3,
        "Least |1 - (L+1)/(R+1)| (voxels near the left / right circle) to join a wall",
        ge=0.0,
        le=10.0,
        step=0.01,
    )
    max_obstacle_size: float = param(
        1.5,
        "Clusters with a larger bounding-box diagonal are wall pieces, not obstacles",
        ge=0.1,
        le=10.0,
        step=0.05,
        unit="m",
    )
    small_object_min_returns: int = param(
        4,
        "Returns that voxels DBSCAN left as noise, chained within its radius, must hold "
        "together to count as a small object (a box face fills too few voxels for a "
        "cluster; a spurious return is one); 0 = noise is never an object",
        ge=0,
        le=100,
        step=1,
    )
    obstacle_wall_distance: float = param(
        0.2,
        "Wall voxels this far inside the wall circle, with wall on both sides, are split "
        "off as an obstacle touching the wall (0 = never split)",
        ge=0.0,
        le=2.0,
        step=0.01,
        unit="m",
    )


class RaceParams(ParamGroup):
    """The race driver (docs/race.md): mapping lap, raceline, localisation and tracking."""

    race_speed_scale: float = param(
        1.0,
        "Share of the raceline's friction-limited speed profile driven",
        ge=0.1,
        le=1.2,
        step=0.01,
    )
    race_safety_margin: float = param(
        0.1,
        "Clearance between the car's side and the wall the raceline keeps (re-plans the line)",
        ge=0.0,
        le=1.0,
        step=0.01,
        unit="m",
    )
    mapping_speed: float = param(
        3.5,
        "Speed cap of the WF5 mapping lap (and of WF5 while a loaded map's raceline is computed)",
        ge=0.5,
        le=10.0,
        step=0.1,
        unit="m/s",
    )
    planning_speed: float = param(
        6.0,
        "Speed cap of WF5 once the mapping lap has closed its loop, while the map and raceline "
        "are computed and the pose is confirmed in the new map",
        ge=0.5,
        le=10.0,
        step=0.1,
        unit="m/s",
    )
    fallback_speed: float = param(
        4.0,
        "Speed cap of WF5 when the race driver falls back to it (pose not trusted)",
        ge=0.5,
        le=10.0,
        step=0.1,
        unit="m/s",
    )
    lookahead_base: float = param(
        0.4, "Pure pursuit look-ahead at standstill", ge=0.1, le=5.0, step=0.05, unit="m"
    )
    lookahead_gain: float = param(
        0.18, "Look-ahead added per m/s of speed", ge=0.0, le=2.0, step=0.01, unit="s"
    )
    lookahead_max: float = param(3.0, "Longest look-ahead", ge=0.5, le=10.0, step=0.1, unit="m")
    actuation_delay: float = param(
        0.05,
        "Time from the scan to the wheels acting; the pose is carried forward by it",
        ge=0.0,
        le=0.5,
        step=0.005,
        unit="s",
    )
    race_grip: float = param(
        0.95,
        "Share of each axle's friction circle (with load transfer) the race profile plans",
        ge=0.5,
        le=1.0,
        step=0.01,
    )
    min_inliers: float = param(
        0.6,
        "Share of the scan's points on mapped walls below which the pose is not trusted",
        ge=0.1,
        le=1.0,
        step=0.01,
    )


class GripParams(ParamGroup):
    """The live grip estimate (docs/sysid.md): the friction the floor gives, from the car's
    measured yaw rate against what its steering and speed should give."""

    estimate_grip: bool = param(
        False,
        "Estimate the floor's grip live (scan matching, a few ms a scan) for the HUD, "
        "without adapting; adapt_friction estimates it anyway",
    )
    adapt_friction: bool = param(
        False,
        "Drive with the estimated friction instead of dynamic_friction (bounded, rate-limited; "
        "never above dynamic_friction unless adapt_friction_above)",
    )
    adapt_friction_above: bool = param(
        False, "Let the adapted friction rise above dynamic_friction (up to grip_max)"
    )
    grip_min: float = param(
        0.3, "Lowest friction the adaptation goes to", ge=0.05, le=1.5, step=0.01
    )
    grip_max: float = param(
        1.2, "Highest friction with adapt_friction_above", ge=0.1, le=1.5, step=0.01
    )
    grip_rate_down: float = param(
        0.5, "Fastest fall of the adapted friction", ge=0.01, le=5.0, step=0.01, unit="1/s"
    )
    grip_rate_up: float = param(
        0.015,
        "Fastest rise of the adapted friction, and how fast it creeps back up after 3 s "
        "without a slide",
        ge=0.001,
        le=1.0,
        step=0.001,
        unit="1/s",
    )


class CalibrationParams(ParamGroup):
    """The calibration drive (``carctl calibrate``, docs/sysid.md): its hard limits and
    the manoeuvres it drives."""

    calib_max_speed: float = param(
        4.5,
        "Hard limit: never asked for; a wheel speed 0.5 m/s above it ends the drive",
        ge=0.5,
        le=8.0,
        step=0.1,
        unit="m/s",
    )
    calib_max_distance: float = param(
        150.0,
        "Hard limit: the drive ends when the wheels have gone this far",
        ge=5.0,
        le=1000.0,
        step=5.0,
        unit="m",
    )
    calib_straight_speed: float = param(
        4.0, "Speed of the straight-line test", ge=0.5, le=8.0, step=0.1, unit="m/s"
    )
    calib_brake_current: float = param(
        6.0, "Brake current of the braking tests", ge=1.0, le=40.0, step=0.5, unit="A"
    )
    calib_steering: float = param(
        0.3, "Steering of the circles", ge=0.05, le=0.5, step=0.01, unit="rad"
    )
    calib_first_speed: float = param(
        1.5, "Speed of the first circle", ge=0.5, le=5.0, step=0.1, unit="m/s"
    )
    calib_speed_step: float = param(
        0.3, "Speed added from one circle to the next", ge=0.05, le=1.0, step=0.05, unit="m/s"
    )
    calib_hold: float = param(
        1.5, "Time on each circle before the next", ge=0.5, le=5.0, step=0.1, unit="s"
    )
    calib_free_ahead: float = param(
        1.5,
        "Free distance kept ahead beyond the stopping distance; less ends the drive",
        ge=0.3,
        le=10.0,
        step=0.1,
        unit="m",
    )


class RacingParams(ParamGroup):
    """Racing other cars (docs/racing.md): tracking them, following and passing."""

    enabled: bool = param(
        False,
        "Track the cars around and race them: follow at the time gap when no pass is safe, "
        "pass along the side with room, return to the line after",
    )
    allow_pass: bool = param(True, "Pass when a pass is safe (off: only ever follow)")
    time_gap: float = param(
        0.8,
        "Time gap kept behind a car that cannot be passed (front bumper to its rear, at "
        "our speed); never less than the emergency stop's reach",
        ge=0.2,
        le=3.0,
        step=0.05,
        unit="s",
    )
    min_gap: float = param(
        0.8, "Gap kept behind a car at walking pace and at standstill", ge=0.3, le=5.0, step=0.05,
        unit="m",
    )  # fmt: skip
    gap_gain: float = param(
        1.2,
        "Speed added per metre of gap beyond the one wanted while following",
        ge=0.1,
        le=5.0,
        step=0.05,
        unit="1/s",
    )
    pass_margin: float = param(
        0.15,
        "Room kept between our side and the side of the car passed",
        ge=0.05,
        le=1.0,
        step=0.01,
        unit="m",
    )
    wall_margin: float = param(
        0.08, "Room kept between our side and the wall while passing", ge=0.0, le=0.5, step=0.01,
        unit="m",
    )  # fmt: skip
    inside_margin: float = param(
        0.0,
        "Room asked beside a car on top of pass_margin while level with it inside a bend (it "
        "cuts toward the inside); 0: none",
        ge=0.0,
        le=0.5,
        step=0.01,
        unit="m",
    )
    pass_speed_gain: float = param(
        0.6,
        "A pass starts only where we can be at least this much faster than the car ahead",
        ge=0.1,
        le=5.0,
        step=0.1,
        unit="m/s",
    )
    pass_horizon: float = param(
        2.0,
        "How far ahead in time the other cars' motion is predicted to check a pass",
        ge=0.5,
        le=5.0,
        step=0.1,
        unit="s",
    )
    return_gap: float = param(
        0.8,
        "Room between our rear and the passed car's front before returning to the line",
        ge=0.2,
        le=5.0,
        step=0.05,
        unit="m",
    )
    offset_rate: float = param(
        1.0, "How fast the car moves across to pass and back", ge=0.2, le=3.0, step=0.05,
        unit="m/s",
    )  # fmt: skip


class LiveParams(ParamGroup):
    """The whole live parameter set, one field per group."""

    general: GeneralParams = GeneralParams()
    wall_following: WallFollowingParams = WallFollowingParams()
    wf2: Wf2Params = Wf2Params()
    disparity: DisparityParams = DisparityParams()
    boxing: BoxingParams = BoxingParams()
    clustering: ClusteringParams = ClusteringParams()
    wall_detection: WallDetectionParams = WallDetectionParams()
    race: RaceParams = RaceParams()
    grip: GripParams = GripParams()
    calibration: CalibrationParams = CalibrationParams()
    racing: RacingParams = RacingParams()


class ParamError(UsageError):
    """A parameter change was refused; nothing was applied."""


def _groups() -> dict[str, type[ParamGroup]]:
    out: dict[str, type[ParamGroup]] = {}
    for gname, finfo in LiveParams.model_fields.items():
        ann = finfo.annotation
        assert isinstance(ann, type) and issubclass(ann, ParamGroup)
        out[gname] = ann
    return out


GROUPS: dict[str, type[ParamGroup]] = _groups()


def _name_index() -> dict[str, list[str]]:
    index: dict[str, list[str]] = {}
    for gname, model in GROUPS.items():
        for pname in model.model_fields:
            index.setdefault(pname, []).append(gname)
    return index


_BY_NAME = _name_index()


PARAM_NAME = re.compile(r"[a-z][a-z0-9_]{0,63}(\.[a-z][a-z0-9_]{0,63})?")


def shown(text: object, limit: int = 40) -> str:
    """A client's text quoted for a one-line reason: repr (no raw newlines), cut short."""
    quoted = repr(text)
    return quoted if len(quoted) <= limit else quoted[: limit - 3] + "..."


def resolve(name: str, source: str = "--set") -> tuple[str, str]:
    """Map ``name`` or ``group.name`` to (group, name), or explain why not."""
    if not isinstance(name, str) or not PARAM_NAME.fullmatch(name):
        raise ParamError(
            source, shown(name), "not a parameter name (lower case, digits, '_'; group.name)"
        )
    if "." in name:
        gname, _, pname = name.partition(".")
        if gname not in GROUPS:
            raise ParamError(source, name, f"unknown group {gname!r}")
        if pname not in GROUPS[gname].model_fields:
            raise ParamError(source, name, f"group {gname!r} has no parameter {pname!r}")
        return gname, pname
    groups = _BY_NAME.get(name)
    if not groups:
        raise ParamError(source, name, "unknown parameter")
    if len(groups) > 1:
        options = ", ".join(f"{g}.{name}" for g in groups)
        raise ParamError(source, name, f"ambiguous, use one of {options}")
    return groups[0], name


def parse_value(text: str) -> Any:
    """Turn a command-line value into JSON-like data: ``true``, ``2.5``, ``wf5``."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def schema() -> list[dict[str, Any]]:
    """Every parameter with its metadata, in group order, for the HUD's generated panel."""
    out: list[dict[str, Any]] = []
    for gname, model in GROUPS.items():
        props = model.model_json_schema()["properties"]
        for pname, finfo in model.model_fields.items():
            prop = props[pname]
            entry: dict[str, Any] = {
                "group": gname,
                "name": pname,
                "description": finfo.description or "",
                "default": finfo.default,
                "unit": prop.get("unit", ""),
            }
            ann = finfo.annotation
            choices = get_args(ann) if getattr(ann, "__origin__", None) is Literal else ()
            if choices:
                labels = prop.get("labels", {})
                entry["type"] = "enum"
                entry["choices"] = list(choices)
                entry["labels"] = [labels.get(str(c), str(c)) for c in choices]
            elif ann is bool:
                entry["type"] = "bool"
            else:
                entry["type"] = "int" if ann is int else "float"
                entry["min"] = prop.get("minimum")
                entry["max"] = prop.get("maximum")
                entry["step"] = prop.get("step", 1 if ann is int else None)
                if prop.get("log"):
                    entry["log"] = True  # a gain: searched on a log scale (carctl tune)
            out.append(entry)
    return out


def _apply(base: LiveParams, changes: Mapping[tuple[str, str], Any], source: str) -> LiveParams:
    data = base.model_dump()
    for (gname, pname), value in changes.items():
        data[gname][pname] = value
    try:
        return LiveParams.model_validate(data, strict=True)
    except ValidationError as exc:
        err = exc.errors()[0]
        key = ".".join(str(p) for p in err["loc"])
        msg = err["msg"]
        if err["type"].endswith("_type"):  # the wrong JSON type: say which one it was
            msg = f"{msg}, not {json_type(err['input'])}"
        raise ParamError(source, key, msg) from None


def diff_from_defaults(values: LiveParams) -> dict[str, dict[str, Any]]:
    """Only what the user changed, so new releases' better defaults reach untouched values."""
    defaults = LiveParams().model_dump()
    out: dict[str, dict[str, Any]] = {}
    for gname, group in values.model_dump().items():
        changed = {k: v for k, v in group.items() if defaults[gname][k] != v}
        if changed:
            out[gname] = changed
    return out


def read_params_file(path: Path, base: LiveParams | None = None) -> LiveParams:
    """Load a parameter file (``{"group": {"name": value}}`` or flat names) over ``base``."""
    source = str(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ParamError(source, "", f"cannot read: {exc.strerror}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ParamError(source, "", f"not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ParamError(source, "", "expected a JSON object of parameters")
    changes: dict[tuple[str, str], Any] = {}
    for key, value in data.items():
        if key in GROUPS and isinstance(value, dict):
            for pname, pval in value.items():
                changes[resolve(f"{key}.{pname}", source)] = pval
        else:
            changes[resolve(key, source)] = value
    return _apply(base or LiveParams(), changes, source)


Listener = Callable[[LiveParams, dict[str, Any]], None]


class ParamStore:
    """The one place live parameters change; readers take ``current`` once per cycle.

    With ``persist_to`` set, every accepted change is written atomically before it applies,
    so a restart keeps it and a change that cannot be saved applies nothing. On the event
    loop use :meth:`update_async` / :meth:`reset_async`: they write in a thread, so an SD
    card's slow fsync never delays the control loop. Listeners hear each accepted change
    (the HUD echoes it to every client).
    """

    SAVE_TRIES = 10

    def __init__(self, values: LiveParams | None = None, persist_to: Path | None = None) -> None:
        self._current = values or LiveParams()
        self._persist_to = persist_to
        self._listeners: list[Listener] = []
        self._saving: dict[asyncio.AbstractEventLoop, asyncio.Lock] = {}
        if persist_to is not None:
            sweep_temp_files(persist_to)  # a kill -9 during a save left its temporary file

    @property
    def current(self) -> LiveParams:
        return self._current

    def get(self, name: str) -> Any:
        gname, pname = resolve(name, "param")
        return getattr(getattr(self._current, gname), pname)

    def subscribe(self, listener: Listener) -> Callable[[], None]:
        self._listeners.append(listener)
        return lambda: self._listeners.remove(listener)

    def update(self, changes: Mapping[str, Any], source: str = "param") -> dict[str, Any]:
        """Apply several changes at once, all or nothing; returns the accepted values."""
        resolved = _resolve_all(changes, source)
        new = _apply(self._current, resolved, source)
        self._commit(new)
        return _accepted(new, resolved)

    async def update_async(
        self, changes: Mapping[str, Any], source: str = "param"
    ) -> dict[str, Any]:
        """:meth:`update` for the event loop: saved in a thread, applied once saved."""
        resolved = _resolve_all(changes, source)
        new = await self._commit_async(lambda base: _apply(base, resolved, source))
        return _accepted(new, resolved)

    def set(self, name: str, value: Any, source: str = "param") -> Any:
        return next(iter(self.update({name: value}, source).values()))

    def reset(self, names: Iterable[str] | None = None) -> None:
        """Back to defaults: everything, or the named parameters or whole groups."""
        self._commit(_reset(self._current, names))

    async def reset_async(self, names: Iterable[str] | None = None) -> None:
        """:meth:`reset` for the event loop: saved in a thread, applied once saved."""
        chosen = None if names is None else list(names)
        await self._commit_async(lambda base: _reset(base, chosen))

    def _payload(self, new: LiveParams) -> str:
        return json.dumps(diff_from_defaults(new), indent=2, sort_keys=True) + "\n"

    def _commit(self, new: LiveParams) -> None:
        if self._persist_to is not None:
            write_atomically(self._persist_to, self._payload(new))
        self._publish(new)

    def _lock(self) -> asyncio.Lock:
        loop = asyncio.get_running_loop()
        lock = self._saving.get(loop)
        if lock is None:
            self._saving = {loop: asyncio.Lock()}  # one loop at a time; a new one starts anew
            lock = self._saving[loop]
        return lock

    async def _commit_async(self, make: Callable[[LiveParams], LiveParams]) -> LiveParams:
        """Saves one at a time; a synchronous change that landed while the file was being
        written is not lost: the change is made again on top of it and saved again."""
        async with self._lock():
            for _ in range(self.SAVE_TRIES):
                base = self._current
                new = make(base)
                if self._persist_to is not None:
                    payload = self._payload(new)
                    await asyncio.to_thread(write_atomically, self._persist_to, payload)
                if self._current is base:
                    self._publish(new)
                    return new
        raise ParamError("param", "", "parameters kept changing while this change was saved")

    def _publish(self, new: LiveParams) -> None:
        self._current = new
        flat = {f"{g}.{k}": v for g, group in new.model_dump().items() for k, v in group.items()}
        for listener in list(self._listeners):
            listener(new, flat)


def _resolve_all(changes: Mapping[str, Any], source: str) -> dict[tuple[str, str], Any]:
    return {resolve(name, source): value for name, value in changes.items()}


def _accepted(new: LiveParams, resolved: Mapping[tuple[str, str], Any]) -> dict[str, Any]:
    return {f"{g}.{p}": getattr(getattr(new, g), p) for g, p in resolved}


def _reset(base: LiveParams, names: Iterable[str] | None) -> LiveParams:
    """``base`` with the named parameters or whole groups (all, for None) at their defaults."""
    if names is None:
        return LiveParams()
    defaults = LiveParams()
    changes: dict[tuple[str, str], Any] = {}
    for name in names:
        if isinstance(name, str) and name in GROUPS:
            for pname in GROUPS[name].model_fields:
                changes[(name, pname)] = getattr(getattr(defaults, name), pname)
        else:
            g, p = resolve(name, "reset")
            changes[(g, p)] = getattr(getattr(defaults, g), p)
    return _apply(base, changes, "reset")

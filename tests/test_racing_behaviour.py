"""Following and passing decisions on constructed scenes with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from carctl.messages import SpeedLimit
from carctl.params import RacingParams
from carctl.pipeline.guidance import LineAhead
from carctl.pipeline.racing.behaviour import (
    BLIND_HOLD,
    ESTOP_MARGIN,
    FOLLOW_BUFFER,
    PASS_TIME_LIMIT,
    STALL_TIME,
    CarSize,
    Mode,
    RacingState,
    Rival,
    Scene,
    bend_start,
    decide,
    follow_speed,
    inside_bend_start,
    path_clear,
    rivals_on,
    safe_speed,
    stop_gap,
)
from carctl.pipeline.racing.opponents import Seen

SIZE = CarSize(0.55, 0.30)
P = RacingParams(enabled=True)
MU = 0.9
G = 9.81
DT = 0.025


def mode(state: RacingState) -> Mode:
    """The state's mode, read afresh (mypy narrows ``state.mode`` across calls)."""
    return state.mode


def straight(half_width: float = 1.2, length: float = 12.0, speed: float = 9.0) -> LineAhead:
    s = np.arange(0.0, length + 1e-9, 0.5)
    z = np.zeros_like(s)
    return LineAhead(s, z, s, z + half_width, z + half_width, z + speed)


def into_bend(bend_at: float, bend_speed: float = 4.0, length: float = 12.0) -> LineAhead:
    """A wide straight whose line needs ``bend_speed`` from ``bend_at`` on."""
    line = straight(length=length)
    speed = np.where(line.s >= bend_at, bend_speed, 9.0)
    return LineAhead(line.x, line.y, line.s, line.left, line.right, speed)


def scene(
    rivals: list[Rival],
    line: LineAhead | None = None,
    speed: float = 6.0,
    d: float = 0.0,
    stamp: float = 10.0,
    pace: float = 9.0,
) -> Scene:
    return Scene(line or straight(), rivals, speed, 0.0, d, MU, DT, stamp, pace)


def test_a_slower_car_ahead_on_a_wide_straight_is_passed_on_a_side_with_room() -> None:
    state = RacingState()
    rival = Rival(1, 5.0, 0.0, 5.0, 0.0, True)
    d = decide(scene([rival]), state, SIZE, P)
    assert mode(state) is Mode.PASS and state.side in (1, -1)
    assert d.guidance.speed_cap > 6.0  # not held to the follow speed
    # The offset moves across at offset_rate, toward beside it with the margin.
    target = state.side * (SIZE.width + P.pass_margin + 0.05)
    for k in range(40):
        decide(scene([rival], d=state.offset, stamp=10.0 + k * DT), state, SIZE, P)
    assert state.offset == pytest.approx(target, abs=1e-6)


def test_the_side_with_room_is_taken() -> None:
    state = RacingState()
    rival = Rival(1, 5.0, 0.3, 5.0, 0.0, True)  # toward the left wall: room on the right
    decide(scene([rival], line=straight(half_width=1.0)), state, SIZE, P)
    assert mode(state) is Mode.PASS and state.side == -1


def test_no_pass_where_the_track_is_too_narrow_so_it_follows() -> None:
    state = RacingState()
    rival = Rival(1, 5.0, 0.0, 5.0, 0.0, True)
    d = decide(scene([rival], line=straight(half_width=0.55)), state, SIZE, P)
    assert mode(state) is Mode.FOLLOW
    assert "no room" in state.why
    gap = 5.0 - SIZE.length
    assert d.gap == pytest.approx(gap)
    assert d.guidance.speed_cap == pytest.approx(follow_speed(gap, 5.0, P, MU))


def test_no_pass_of_a_car_nearly_as_fast() -> None:
    state = RacingState()
    rival = Rival(1, 5.0, 0.0, 8.8, 0.0, True)
    decide(scene([rival], pace=9.0), state, SIZE, P)
    assert mode(state) is Mode.FOLLOW and state.why == "not faster"


def test_no_pass_starts_behind_a_car_braking_for_a_bend() -> None:
    state = RacingState()
    rival = Rival(1, 5.0, 0.0, 5.0, 0.0, True, accel=-6.0)
    decide(scene([rival]), state, SIZE, P)
    assert mode(state) is Mode.FOLLOW and state.why == "it brakes"


def test_no_pass_when_the_line_beside_it_is_not_seen() -> None:
    state = RacingState()
    rival = Rival(1, 5.0, 0.0, 5.0, 0.0, True)
    decide(scene([rival], line=straight(length=4.0)), state, SIZE, P)
    assert mode(state) is Mode.FOLLOW and "not seen" in state.why


def test_passing_is_off_when_not_allowed() -> None:
    state = RacingState()
    rival = Rival(1, 5.0, 0.0, 5.0, 0.0, True)
    decide(scene([rival]), state, SIZE, P.model_copy(update={"allow_pass": False}))
    assert mode(state) is Mode.FOLLOW


def test_the_follow_speed_settles_at_the_time_gap() -> None:
    """A 1-D drive behind a car at 6 m/s: the gap tends to time_gap × 6 m/s."""
    lead, gap, v = 6.0, 12.0, 9.0
    for _ in range(int(20 / DT)):
        cap = follow_speed(gap, lead, P, MU)
        v = v + max(-8.0 * DT, min(4.0 * DT, min(cap, 9.0) - v))  # the car's response
        gap += (lead - v) * DT
    assert gap == pytest.approx(P.time_gap * lead, abs=0.05)
    assert gap / v == pytest.approx(P.time_gap, abs=0.01)


def test_the_follow_speed_never_enters_the_emergency_stops_reach() -> None:
    for gap in np.linspace(0.1, 15.0, 60):
        for lead in (0.0, 3.0, 6.0, 9.0):
            v = follow_speed(float(gap), lead, P, MU)
            reach = v * v / (2 * MU * G) + ESTOP_MARGIN
            assert v == 0.0 or reach <= gap - FOLLOW_BUFFER + 1e-9
    assert safe_speed(ESTOP_MARGIN + FOLLOW_BUFFER, MU) == 0.0


def test_a_pass_is_given_up_when_the_car_moves_into_the_gap() -> None:
    state = RacingState()
    rival = Rival(1, 4.0, 0.0, 5.0, 0.0, True)
    decide(scene([rival]), state, SIZE, P)
    side = state.side
    assert mode(state) is Mode.PASS
    # It swerves toward our side at 1.5 m/s before we are alongside.
    swerve = Rival(1, 3.9, 0.05 * side, 5.0, 1.5 * side, True)
    d = decide(scene([swerve], d=state.offset, stamp=10.05), state, SIZE, P)
    assert mode(state) is Mode.FOLLOW
    assert state.why.startswith("gave up")
    assert d.guidance.speed_cap < math.inf
    # No new pass for a while.
    decide(scene([Rival(1, 3.9, 0.0, 5.0, 0.0, True)], d=state.offset, stamp=10.1), state, SIZE, P)
    assert mode(state) is Mode.FOLLOW


def test_alongside_and_squeezed_it_keeps_its_side_and_drops_back() -> None:
    state = RacingState(
        Mode.PASS, side=1, rival=1, offset=0.5, since=10.0, best_gap=-0.2, began=9.5
    )
    # Alongside (our centre 0.2 m behind its), it drifts left into us.
    squeeze = Rival(1, 0.2, 0.1, 6.0, 1.2, True)
    d = decide(scene([squeeze], d=0.5, speed=6.5), state, SIZE, P)
    assert mode(state) is Mode.ABORT
    # Not steered into it: away from it, at offset_rate, toward its side plus our width
    # and the margins.
    assert state.offset == pytest.approx(0.5 + P.offset_rate * DT)
    assert d.guidance.speed_cap == pytest.approx(6.0 - 1.0)
    # Behind it but within the emergency stop's reach: still holding the side.
    held = state.offset
    close = Rival(1, SIZE.length + 1.0, 0.1, 6.0, 0.0, True)
    decide(scene([close], d=held, speed=5.0, stamp=10.5), state, SIZE, P)
    assert mode(state) is Mode.ABORT and state.offset >= held
    # Far enough behind to fall in behind it: following, back toward the line.
    held = state.offset
    behind = Rival(1, SIZE.length + stop_gap(5.0, MU) + 0.1, 0.1, 6.0, 0.0, True)
    decide(scene([behind], d=held, speed=5.0, stamp=10.6), state, SIZE, P)
    assert mode(state) is Mode.FOLLOW and state.offset < held


def test_back_to_the_line_once_clear_ahead() -> None:
    state = RacingState(Mode.PASS, side=1, rival=1, offset=0.5, since=9.0, best_gap=-1.0)
    passed = Rival(1, -(SIZE.length + P.return_gap) - 0.1, 0.0, 5.0, 0.0, True)
    decide(scene([passed], d=0.5), state, SIZE, P)
    assert mode(state) is Mode.RETURN
    for k in range(40):
        decide(scene([passed], d=state.offset, stamp=10.0 + k * DT), state, SIZE, P)
    assert mode(state) is Mode.CRUISE and state.offset == pytest.approx(0.0, abs=0.02)


def test_no_return_across_a_car_still_beside_us() -> None:
    state = RacingState(Mode.RETURN, side=1, rival=2, offset=0.5)
    beside = Rival(3, 0.1, 0.0, 6.0, 0.0, True)  # another car level with us
    for k in range(40):
        decide(scene([beside], d=state.offset, stamp=10.0 + k * DT), state, SIZE, P)
    assert state.offset >= SIZE.width + P.pass_margin - 1e-9


def test_nothing_ahead_is_a_cruise() -> None:
    state = RacingState()
    d = decide(scene([Rival(1, -3.0, 0.0, 7.0, 0.0, True)]), state, SIZE, P)
    assert mode(state) is Mode.CRUISE
    assert d.guidance.offset == 0.0 and d.guidance.speed_cap == math.inf


def test_static_tracks_at_the_edge_are_walls_not_cars() -> None:
    line = straight(half_width=1.0)
    edge = Seen(1, 4.0, 0.95, 0.0, 0.0, 0.55, 0.3, 0.0, False, 1.0)
    box = Seen(2, 6.0, 0.2, 0.0, 0.0, 0.55, 0.3, 0.0, False, 1.0)
    car = Seen(3, 8.0, 0.95, 5.0, 0.0, 0.55, 0.3, 0.0, True, 1.0)
    rivals = rivals_on(line, [edge, box, car])
    assert [r.id for r in rivals] == [2, 3]
    assert rivals[0].vs == 0.0 and rivals[1].vs == pytest.approx(5.0)


def test_the_line_projects_points_in_a_bend() -> None:
    a = np.linspace(0.0, math.pi / 2, 40)
    r = 5.0
    x, y = r * np.sin(a), r - r * np.cos(a)  # a left bend of radius 5 m from the origin
    s = r * a
    z = np.ones_like(a)
    line = LineAhead(x, y, s, z, z, z * 5.0)
    # A point 0.3 m outside the bend (to the right of the line) at a quarter turn.
    q = math.pi / 4
    px, py = (r + 0.3) * math.sin(q), r - (r + 0.3) * math.cos(q)
    along, off = line.project(px, py)
    assert along == pytest.approx(r * q, abs=0.02)
    assert off == pytest.approx(-0.3, abs=0.01)


def test_a_bend_is_two_slow_points_running_not_the_lines_noisy_end() -> None:
    line = into_bend(8.0)
    assert bend_start(line, 6.0) == pytest.approx(8.0)
    assert bend_start(line, 3.0) == math.inf  # we are faster there than needed
    speed = np.full(line.s.shape, 9.0)
    speed[10] = 3.0  # one point dipping: curvature noise
    speed[-1] = 3.0  # the far end
    assert bend_start(LineAhead(line.x, line.y, line.s, line.left, line.right, speed), 6.0) == (
        math.inf
    )


def test_no_pass_starts_with_a_bend_in_sight_beyond_the_car() -> None:
    rival = Rival(1, 3.0, 0.0, 5.0, 0.0, True)
    state = RacingState()
    decide(scene([rival], line=into_bend(7.0)), state, SIZE, P)
    assert mode(state) is Mode.FOLLOW and state.why == "not faster"
    # The same car on the straight without it: the pass starts.
    state = RacingState()
    decide(scene([rival]), state, SIZE, P)
    assert mode(state) is Mode.PASS


def test_a_pass_behind_the_car_is_given_up_when_a_bend_comes_into_view() -> None:
    state = RacingState(Mode.PASS, side=1, rival=1, offset=0.5, since=10.0, best_gap=1.0)
    state.began = 10.0
    beside_tail = Rival(1, 1.2, 0.0, 5.0, 0.0, True)  # our centre 1.2 m behind its
    decide(scene([beside_tail], line=into_bend(5.0), d=0.5, stamp=10.1), state, SIZE, P)
    assert mode(state) in (Mode.ABORT, Mode.FOLLOW) and "bend" in state.why


def test_a_pass_level_with_the_car_that_stops_gaining_is_given_up() -> None:
    """Level with it (the gap below zero: the old rule only watched a gap above zero) and
    no faster: after STALL_TIME the pass is given up, side held, dropping back."""
    line = straight(length=30.0)
    state = RacingState(Mode.PASS, side=1, rival=1, offset=0.6, since=10.0, best_gap=-0.3)
    state.began = 10.0
    level = Rival(1, 0.25, 0.0, 6.0, 0.0, True)  # gap 0.25 - 0.55 = -0.3 m, same speed
    t = 10.0
    while t < 10.0 + STALL_TIME - 0.1:
        decide(scene([level], line=line, d=0.6, speed=6.0, stamp=t), state, SIZE, P)
        assert mode(state) is Mode.PASS
        t += 0.1
    d = decide(scene([level], line=line, d=0.6, speed=6.0, stamp=t + 0.2), state, SIZE, P)
    assert mode(state) is Mode.ABORT and state.why == "gave up: not gaining"
    assert d.guidance.speed_cap == pytest.approx(5.0)
    assert state.offset >= SIZE.width + P.pass_margin + 0.05 - 1e-9  # its side held


@pytest.mark.parametrize(("ours", "kept"), [(5.0, False), (6.0, True)])
def test_just_ahead_of_it_into_a_bend_a_pass_is_finished_only_while_gaining(
    ours: float, kept: bool
) -> None:
    """Our centre 0.2 m ahead of its, a bend 2 m on that the check sees us level at: at
    0.5 m/s or more faster the pass is finished; braking with it (a hairpin seen late,
    Spielberg placement 11) it is given up and we drop back behind it."""
    state = RacingState(Mode.PASS, side=1, rival=1, offset=0.5, since=10.0, best_gap=-0.8)
    state.began = 10.0
    level = Rival(1, -0.2, 0.0, 4.8, 0.0, True)
    line = into_bend(2.0, bend_speed=3.0)
    d = decide(scene([level], line=line, d=0.5, speed=ours, stamp=10.1), state, SIZE, P)
    if kept:
        assert mode(state) is Mode.PASS and state.why == ""
    else:
        assert mode(state) is Mode.ABORT and state.why == "gave up: level, not gaining"
        assert d.guidance.speed_cap == pytest.approx(3.8)  # its speed less DROP_BACK
        assert state.offset >= 0.5 - 1e-9  # its side held


def test_a_pass_that_gains_slowly_ends_at_the_time_limit() -> None:
    line = straight(length=40.0)
    state = RacingState(Mode.PASS, side=1, rival=1, offset=0.6, since=10.0, best_gap=3.0)
    state.began = 10.0
    t, rel = 10.0, 3.55
    while True:
        rival = Rival(1, rel, 0.0, 6.0, 0.0, True)
        decide(scene([rival], line=line, d=0.6, speed=6.4, stamp=t), state, SIZE, P)
        if mode(state) is not Mode.PASS:
            break
        t, rel = t + 0.1, rel - 0.04  # gaining 0.4 m/s: PROGRESS in time, never done
    assert t == pytest.approx(10.0 + PASS_TIME_LIMIT, abs=0.15)
    assert state.why == "gave up: too long"


def test_holding_its_side_the_car_moves_away_from_one_drifting_toward_it() -> None:
    state = RacingState(Mode.ABORT, side=-1, rival=1, offset=-0.5, since=10.0, best_gap=-0.1)
    line = straight(half_width=0.9)
    for k in range(60):
        drifting = Rival(1, 0.3, -0.05 * k * 0.1, 6.0, -0.5, True)
        decide(scene([drifting], line=line, d=state.offset, stamp=10.0 + k * DT), state, SIZE, P)
    room = 0.9 - SIZE.width / 2 - P.wall_margin
    assert state.offset == pytest.approx(-room)  # as far as the wall allows, no further


def test_a_pass_in_hand_is_held_through_scans_without_the_drivers_line() -> None:
    """Traced on Spielberg (placements 1, 16, 17 of the 80 % pass runs): alongside, the
    driver lost its walls for one scan; judged on the stand-in straight line with no room
    beside it, the pass was given up level with the car, and both braked into the bend
    side by side (two contacts, one standstill). Now a pass goes on as it was for up to
    BLIND_HOLD, and is judged again once the line is back."""
    state = RacingState(Mode.PASS, side=1, rival=1, offset=0.5, since=10.0, best_gap=0.0)
    state.began = 10.0
    level = Rival(1, 0.3, 0.0, 6.0, 0.0, True)
    decide(scene([level], d=0.5, speed=8.0, stamp=10.0), state, SIZE, P)  # line seen
    assert mode(state) is Mode.PASS
    held = state.offset
    stand_in = straight(half_width=SIZE.width / 2.0)
    t = 10.0
    for k in range(1, round(BLIND_HOLD / DT)):
        t = 10.0 + k * DT
        blind = Scene(stand_in, [level], 8.0, 0.0, 0.5, MU, DT, t, 9.0, 0.0, False)
        d = decide(blind, state, SIZE, P)
        assert mode(state) is Mode.PASS and state.offset == held
        assert d.guidance.offset == held and d.guidance.reason is SpeedLimit.PASS
    # Blind for longer: the pass is judged on what there is, and given up.
    blind = Scene(stand_in, [level], 8.0, 0.0, 0.5, MU, DT, t + 0.1, 9.0, 0.0, False)
    decide(blind, state, SIZE, P)
    assert mode(state) is Mode.ABORT and "no room" in state.why


def test_without_the_line_no_pass_starts_and_the_car_follows() -> None:
    state = RacingState()
    rival = Rival(1, 3.0, 0.0, 5.0, 0.0, True)
    stand_in = straight(half_width=SIZE.width / 2.0)
    blind = Scene(stand_in, [rival], 6.0, 0.0, 0.0, MU, DT, 10.0, 9.0, 0.0, False)
    decide(blind, state, SIZE, P.model_copy(update={"allow_pass": False}))
    assert mode(state) is Mode.FOLLOW


def left_bend(from_s: float, radius: float, speed: float, length: float = 14.0) -> LineAhead:
    """Straight ahead, then bending left with ``radius`` from ``from_s``, whose points
    ask for ``speed``."""
    s = np.arange(0.0, length + 1e-9, 0.5)
    a = np.maximum(0.0, s - from_s) / radius
    x = np.where(s < from_s, s, from_s + radius * np.sin(a))
    y = np.where(s < from_s, 0.0, radius * (1.0 - np.cos(a)))
    z = np.full_like(s, 1.2)
    return LineAhead(x, y, s, z, z, np.where(s < from_s, 9.0, speed))


def test_a_bend_is_inside_on_the_side_it_turns_to() -> None:
    line = left_bend(4.0, 10.0, 7.0)
    assert inside_bend_start(line, 1, 8.0) == pytest.approx(4.0, abs=0.51)
    assert inside_bend_start(line, -1, 8.0) == math.inf
    assert inside_bend_start(line, 1, 6.0) == math.inf  # not slow enough to count
    assert inside_bend_start(straight(), 1, 8.0) == math.inf


def test_with_an_inside_margin_no_pass_is_level_inside_a_bend() -> None:
    """A car on the line cuts toward the inside of a bend neither needs to brake hard for
    (traced on Oschersleben: three contacts, each with us inside). With ``inside_margin``
    the pass that would be level there takes the outside; without it (the default) and
    on a straight it takes the left, the first side tried."""
    rival = Rival(1, 3.0, 0.0, 5.0, 0.0, True)
    inside = P.model_copy(update={"inside_margin": 0.25})
    bend = left_bend(5.0, 12.0, 7.0)
    for line, params, side in ((straight(), inside, 1), (bend, P, 1), (bend, inside, -1)):
        state = RacingState()
        decide(scene([rival], line=line), state, SIZE, params)
        assert mode(state) is Mode.PASS and state.side == side
    check = path_clear(scene([rival], line=bend), rival, 1, SIZE, inside, 0.0)
    assert not check.ok and "in the way" in check.why

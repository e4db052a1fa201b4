"""The bridge's safety state machine on a fake clock: every rule, no sockets, no sleeping."""

from __future__ import annotations

import math

import pytest

from dnav_ros.mavlink import frames
from dnav_ros.mavlink.config import SETPOINT_PERIOD_S, BridgeConfig
from dnav_ros.mavlink.frames import VelocityCommand
from dnav_ros.mavlink.watchdog import Action, BridgeState, OdomSample, Watchdog

CMD = VelocityCommand(1.0, 0.5, 0.2, 0.1)
ODOM = OdomSample(0.0, 0.0, 1.0, 0.0)


class Sim:
    """A fake clock, a navigator and a vehicle heartbeat around one Watchdog."""

    def __init__(self, **cfg: object) -> None:
        self.t = 100.0
        self.wd = Watchdog(BridgeConfig(**cfg), clock=lambda: self.t)
        self.mode = frames.POSCTL
        self.armed = True
        self.navigating = True  # the navigator publishes cmd_vel every period
        self.odometry = True
        self.heartbeats = True
        self.actions: list[tuple[float, Action]] = []
        self.outputs: list[tuple[float, str]] = []
        self._next_hb = self.t

    def run(self, seconds: float) -> None:
        end = self.t + seconds
        while self.t < end - 1e-9:
            if self.navigating:
                self.wd.on_command(CMD)
            if self.odometry:
                self.wd.on_odometry(ODOM)
            if self.heartbeats and self.t >= self._next_hb:
                self.wd.on_vehicle_heartbeat(self.mode, self.armed)
                self._next_hb += 1.0
            tick = self.wd.tick()
            self.outputs.append((self.t, tick.output))
            for action in tick.actions:
                self.actions.append((self.t, action))
                self._vehicle_does(action)
            self.t += SETPOINT_PERIOD_S

    def _vehicle_does(self, action: Action) -> None:
        """An obliging vehicle: every request accepted at once."""
        self.wd.on_command_result(action, True, "ACCEPTED")
        if action == Action.REQUEST_OFFBOARD:
            self.mode = frames.OFFBOARD
        elif action == Action.REQUEST_HOLD:
            self.mode = frames.HOLD
        elif action == Action.ARM:
            self.armed = True

    def count(self, action: Action) -> int:
        return sum(1 for _, a in self.actions if a == action)

    def engaged(self) -> Sim:
        self.run(2.5)
        assert self.wd.state == BridgeState.ENGAGED, self.wd.snapshot()
        return self


def test_waiting_for_vehicle_streams_nothing_useful() -> None:
    sim = Sim(request_offboard=True)
    sim.heartbeats = False
    sim.run(3.0)
    assert sim.wd.state == BridgeState.WAITING_VEHICLE and sim.actions == []
    assert {o for _, o in sim.outputs} == {"zero"}
    assert sim.wd.snapshot()["link"] == "waiting"


def test_command_in_effect_at_most_cmd_timeout() -> None:
    """A command is streamed only while it is still younger than cmd_timeout at the next tick."""
    wd = Watchdog(BridgeConfig(), clock=lambda: t)
    t = 0.0
    wd.on_vehicle_heartbeat(frames.POSCTL, True)
    assert wd.on_command(CMD)
    t = 0.2
    tick = wd.tick()
    assert tick.output == "command" and tick.command == CMD
    t = 0.2 + 1e-6
    assert wd.tick().output == "zero"  # the next setpoint would go out after 0.25 s
    assert wd.tick().command == frames.ZERO_WORLD


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_commands_rejected(bad: float) -> None:
    t = 0.0
    wd = Watchdog(BridgeConfig(), clock=lambda: t)
    wd.on_vehicle_heartbeat(frames.POSCTL, True)
    wd.on_command(CMD)
    t = 0.1
    for field in ("vx", "vy", "vz", "yaw_rate"):
        poisoned = VelocityCommand(**{**CMD.__dict__, field: bad})
        assert not wd.on_command(poisoned)
    assert wd.counters["rejected_commands"] == 4
    assert wd.tick().command == CMD  # the last good command, still ageing
    t = 0.3
    assert wd.tick().output == "zero"
    assert "rejected non-finite" in " ".join(wd.pop_events())
    assert not wd.on_odometry(OdomSample(bad, 0.0, 0.0, 0.0))


def test_commands_are_clamped_before_use() -> None:
    t = 0.0
    wd = Watchdog(BridgeConfig(), clock=lambda: t)
    wd.on_vehicle_heartbeat(frames.POSCTL, True)
    wd.on_command(VelocityCommand(-1000.0, 0.0, -50.0, 5.0))
    out = wd.tick().command
    assert (out.vx, out.vy, out.vz, out.yaw_rate) == (-3.0, 0.0, -0.5, 1.0)
    assert wd.counters["clamped_commands"] == 1


def test_no_offboard_request_unless_enabled() -> None:
    sim = Sim()
    sim.run(5.0)
    assert sim.actions == [] and sim.wd.state == BridgeState.STANDBY
    assert {o for _, o in sim.outputs[-10:]} == {"command"}


def test_offboard_waits_for_one_second_of_stream_then_requests_once() -> None:
    sim = Sim(request_offboard=True)
    sim.run(3.0)
    (t_req, action), = [(t, a) for t, a in sim.actions]
    assert action == Action.REQUEST_OFFBOARD
    assert t_req - 100.0 >= 1.0 - 1e-9
    assert sim.wd.state == BridgeState.ENGAGED
    assert sim.count(Action.ARM) == 0


@pytest.mark.parametrize("blocker,setup", [
    ("no live cmd_vel", lambda s: setattr(s, "navigating", False)),
    ("odometry stale", lambda s: setattr(s, "odometry", False)),
    ("vehicle disarmed and allow_arm is false", lambda s: setattr(s, "armed", False)),
])
def test_offboard_blocked(blocker: str, setup) -> None:
    sim = Sim(request_offboard=True)
    setup(sim)
    sim.run(3.0)
    assert sim.actions == []
    assert blocker in sim.wd.snapshot()["waiting_for"]


def test_allow_arm_arms_once_after_offboard() -> None:
    sim = Sim(request_offboard=True, allow_arm=True)
    sim.armed = False
    sim.run(4.0)
    assert [a for _, a in sim.actions] == [Action.REQUEST_OFFBOARD, Action.ARM]
    sim.armed = False  # e.g. landed and auto-disarmed: never re-armed on our own
    sim.run(2.0)
    assert sim.count(Action.ARM) == 1


def test_stalled_navigator_zero_then_hold_once() -> None:
    sim = Sim(request_offboard=True).engaged()
    sim.navigating = False
    t_stall = sim.t - SETPOINT_PERIOD_S  # the last command went in on the previous tick
    sim.run(3.0)
    t_zero = next(t for t, o in sim.outputs if t > t_stall and o == "zero")
    assert t_zero - t_stall <= 0.25
    (t_hold,) = [t for t, a in sim.actions if a == Action.REQUEST_HOLD]
    assert 1.0 < t_hold - t_stall <= 1.0 + SETPOINT_PERIOD_S + 1e-9
    assert sim.wd.state == BridgeState.HOLD_REQUESTED
    sim.navigating = True  # the navigator comes back: still latched, zero, no OFFBOARD
    sim.run(3.0)
    assert sim.count(Action.REQUEST_OFFBOARD) == 1 and sim.count(Action.REQUEST_HOLD) == 1
    assert sim.outputs[-1][1] == "zero"
    ok, message = sim.wd.engage()
    assert ok and "cleared latch" in message
    sim.run(2.5)
    assert sim.count(Action.REQUEST_OFFBOARD) == 2 and sim.wd.state == BridgeState.ENGAGED


def test_stale_odometry_requests_hold() -> None:
    sim = Sim(request_offboard=True).engaged()
    sim.odometry = False
    t_stale = sim.t - SETPOINT_PERIOD_S
    sim.run(1.0)
    (t_hold,) = [t for t, a in sim.actions if a == Action.REQUEST_HOLD]
    assert t_hold - t_stale <= 0.5 + SETPOINT_PERIOD_S + 1e-9
    assert "odometry" in sim.wd.latch_reason


def test_pilot_takeover_latches_until_engage() -> None:
    sim = Sim(request_offboard=True).engaged()
    sim.mode = frames.POSCTL  # RC switch
    sim.run(5.0)
    assert sim.wd.state == BridgeState.LATCHED and "POSCTL" in sim.wd.latch_reason
    assert sim.count(Action.REQUEST_OFFBOARD) == 1 and sim.count(Action.REQUEST_HOLD) == 0
    assert sim.outputs[-1][1] == "zero"
    assert sim.wd.engage()[0]
    sim.run(2.5)
    assert sim.count(Action.REQUEST_OFFBOARD) == 2 and sim.wd.state == BridgeState.ENGAGED


def test_engage_without_request_offboard_only_clears_the_latch() -> None:
    sim = Sim()
    sim.mode = frames.OFFBOARD  # the pilot selects OFFBOARD on the RC
    sim.run(2.0)
    assert sim.wd.state == BridgeState.ENGAGED and sim.actions == []
    sim.mode = frames.POSCTL
    sim.run(2.0)
    assert sim.wd.state == BridgeState.LATCHED
    ok, message = sim.wd.engage()
    assert ok and "pilot" in message and sim.wd.state == BridgeState.STANDBY
    sim.run(3.0)
    assert sim.actions == []


def test_failed_offboard_latches_without_retrying() -> None:
    t = 0.0
    wd = Watchdog(BridgeConfig(request_offboard=True), clock=lambda: t)
    actions = []
    while t < 5.0:
        wd.on_command(CMD)
        wd.on_odometry(ODOM)
        if abs(t - round(t)) < 1e-6:
            wd.on_vehicle_heartbeat(frames.POSCTL, True)
        tick = wd.tick()
        actions += tick.actions
        for a in tick.actions:
            wd.on_command_result(a, False, "DENIED after 1 attempt(s)")
        t = round(t + SETPOINT_PERIOD_S, 6)
    assert actions == [Action.REQUEST_OFFBOARD]
    assert wd.state == BridgeState.LATCHED and "DENIED" in wd.latch_reason
    assert wd.counters["mode_rejections"] == 1


def test_accepted_offboard_never_confirmed_latches() -> None:
    sim = Sim(request_offboard=True)
    sim._vehicle_does = lambda action: sim.wd.on_command_result(action, True, "ACCEPTED")
    sim.run(1.5 + 2.5 + 0.5)
    assert sim.wd.state == BridgeState.LATCHED and "never shown" in sim.wd.latch_reason


def test_latched_but_in_offboard_requests_hold_once() -> None:
    sim = Sim(request_offboard=True).engaged()
    sim.mode = frames.POSCTL
    sim.run(1.5)
    sim.mode = frames.OFFBOARD  # the pilot flips back to OFFBOARD without ~/engage
    sim.run(3.0)
    assert sim.count(Action.REQUEST_HOLD) == 1 and sim.wd.state == BridgeState.HOLD_REQUESTED
    assert sim.count(Action.REQUEST_OFFBOARD) == 1


def test_link_loss_reported_and_failsafe_on_recovery_latches() -> None:
    sim = Sim(request_offboard=True).engaged()
    sim.heartbeats = False
    sim.run(3.5)
    snap = sim.wd.snapshot()
    assert snap["link"] == "lost" and snap["bridge"] == "engaged"
    assert sim.outputs[-1][1] == "command"  # the vehicle may still hear us: keep streaming
    sim.mode = frames.HOLD  # PX4's offboard-loss failsafe ran meanwhile
    sim.heartbeats = True
    sim._next_hb = sim.t
    sim.run(0.5)
    snap = sim.wd.snapshot()
    assert snap["link"] == "ok" and snap["stream_s"] < 0.6  # stream timed afresh
    assert sim.wd.state == BridgeState.LATCHED and "AUTO.LOITER" in sim.wd.latch_reason
    sim.run(3.0)
    assert sim.count(Action.REQUEST_OFFBOARD) == 1


def test_link_loss_with_vehicle_still_in_offboard_stays_engaged() -> None:
    sim = Sim(request_offboard=True).engaged()
    sim.heartbeats = False
    sim.run(3.5)
    sim.heartbeats = True
    sim._next_hb = sim.t
    sim.run(1.0)
    assert sim.wd.state == BridgeState.ENGAGED and sim.wd.snapshot()["link"] == "ok"


def test_engage_refused_without_fresh_heartbeat() -> None:
    sim = Sim(request_offboard=True)
    assert sim.wd.engage() == (False, "no fresh vehicle heartbeat; nothing changed")
    sim.run(0.1)
    sim.heartbeats = False
    sim.run(2.5)
    assert not sim.wd.engage()[0]


def test_geofence_without_position_streams_zero() -> None:
    sim = Sim(geofence_enabled=True)
    sim.odometry = False
    sim.run(0.5)
    t = sim.wd.tick()
    assert t.output == "command" and t.command == frames.ZERO_WORLD


def test_geofence_applied_to_stream() -> None:
    sim = Sim(geofence_enabled=True, geofence_max=(0.5, 50.0, 20.0))
    sim.wd.on_vehicle_heartbeat(sim.mode, True)
    sim.wd.on_odometry(OdomSample(0.5, 0.0, 1.0, 0.0))
    sim.wd.on_command(CMD)
    out = sim.wd.tick().command
    assert (out.vx, out.vy) == (0.0, CMD.vy)


def test_snapshot_is_plain_data() -> None:
    sim = Sim(request_offboard=True).engaged()
    snap = sim.wd.snapshot()
    assert snap["bridge"] == "engaged" and snap["vehicle_mode"] == "OFFBOARD" and snap["armed"]
    assert snap["output"] == "command" and 0.0 <= snap["cmd_age"] < 0.1
    assert snap["request_offboard"] is True and snap["allow_arm"] is False

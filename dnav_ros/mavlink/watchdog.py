"""The bridge's safety state machine: pure, on an injected clock, no I/O.

It decides, every setpoint period, what velocity goes on the wire and which mode commands to
send; ``link.MavlinkLink`` does the sending and reports back. Rules (PX4's offboard rules,
docs/mavlink_bridge.md):

- A command is streamed only while it will still be younger than ``cmd_timeout`` when the next
  setpoint replaces it; otherwise zero velocity. So a stalled navigator's last command stays in
  effect on the vehicle at most ``cmd_timeout`` (plus transport), never a period longer.
- While the vehicle is in OFFBOARD, a command older than ``hold_timeout`` or stale odometry
  requests Hold (AUTO.LOITER) once: a long zero-velocity hover drifts. That latches.
- OFFBOARD is requested only if ``request_offboard``, the vehicle heartbeat is fresh, the stream
  has run ``offboard_min_stream_s``, a live command and fresh odometry exist, and the vehicle is
  armed (or ``allow_arm``, in which case ARM follows once OFFBOARD is confirmed).
- If the vehicle leaves OFFBOARD while engaged (pilot takeover, PX4 failsafe), the bridge latches
  disengaged and never asks for OFFBOARD again until ``engage()``. A failed OFFBOARD request
  latches too, so a vehicle that keeps refusing is not hammered.
- While latched, or before any vehicle is seen, only zero velocity is streamed; a latched bridge
  that finds the vehicle in OFFBOARD anyway requests Hold (once) rather than let it drift.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from typing import Any

from dnav_ros.mavlink.config import HEARTBEAT_PERIOD_S, SETPOINT_PERIOD_S, BridgeConfig
from dnav_ros.mavlink.frames import ZERO_WORLD, Px4Mode, VelocityCommand
from dnav_ros.mavlink.limits import apply_geofence, clamp_command

# A heartbeat counts as fresh (good enough to start OFFBOARD) if at most one was missed.
HEARTBEAT_FRESH_S = 2.0 * HEARTBEAT_PERIOD_S


class BridgeState(str, Enum):
    WAITING_VEHICLE = "waiting_vehicle"  # no PX4 heartbeat seen yet; nothing is streamed
    STANDBY = "standby"  # streaming, vehicle not in OFFBOARD, nothing latched
    ENGAGING = "engaging"  # OFFBOARD requested, not yet shown by the heartbeat
    ENGAGED = "engaged"  # vehicle in OFFBOARD, following the stream
    HOLD_REQUESTED = "hold_requested"  # watchdog asked for Hold; latched until engage()
    LATCHED = "disengaged_latched"  # left OFFBOARD while engaged, or OFFBOARD failed


DRIVING_STATES = (BridgeState.STANDBY, BridgeState.ENGAGING, BridgeState.ENGAGED)


class Action(str, Enum):
    """Mode commands the link must send (and report the outcome of)."""

    REQUEST_OFFBOARD = "request_offboard"
    REQUEST_HOLD = "request_hold"
    ARM = "arm"


@dataclass(frozen=True)
class OdomSample:
    """Vehicle position (odom frame, ENU, metres) and heading (radians, ENU)."""

    x: float
    y: float
    z: float
    yaw: float

    def is_finite(self) -> bool:
        return all(math.isfinite(v) for v in (self.x, self.y, self.z, self.yaw))


@dataclass(frozen=True)
class Tick:
    """One setpoint period's decision: the command to stream (ROS conventions) and actions."""

    command: VelocityCommand
    output: str  # "command" or "zero"
    actions: tuple[Action, ...]


def _age(now: float, then: float) -> float | None:
    return None if then == -math.inf else round(now - then, 3)


class Watchdog:
    """See the module docstring. Not thread-safe: the link serialises every call."""

    def __init__(self, cfg: BridgeConfig, clock: Callable[[], float] = time.monotonic) -> None:
        self.cfg = cfg
        self._clock = clock
        self.state = BridgeState.WAITING_VEHICLE
        self.latch_reason = ""
        self._want_offboard = cfg.request_offboard
        self._cmd: VelocityCommand = ZERO_WORLD
        self._cmd_t = -math.inf
        self._odom: OdomSample | None = None
        self._odom_t = -math.inf
        self._hb_t = -math.inf
        self._link_lost = False
        self.mode: Px4Mode | None = None
        self.armed = False
        self._stream_since: float | None = None
        self._offboard_accepted_t: float | None = None
        self._arm_sent = False
        self._rejecting = False
        self._output = "zero"
        self._events: list[str] = []
        self.last_event = ""
        self.counters = {"commands": 0, "rejected_commands": 0, "clamped_commands": 0,
                         "rejected_odometry": 0, "mode_rejections": 0, "hold_requests": 0}

    # ----------------------------------------------------------------- inputs
    def on_command(self, cmd: VelocityCommand) -> bool:
        """Accept a navigator command (clamped) or reject a non-finite one. True if accepted."""
        if not cmd.is_finite():
            self.counters["rejected_commands"] += 1
            if not self._rejecting:
                self._event(f"rejected non-finite cmd_vel {cmd}")
            self._rejecting = True
            return False
        self._rejecting = False
        self._cmd, clamped = clamp_command(cmd, self.cfg)
        self._cmd_t = self._clock()
        self.counters["commands"] += 1
        self.counters["clamped_commands"] += int(clamped)
        return True

    def on_odometry(self, odom: OdomSample) -> bool:
        if not odom.is_finite():
            self.counters["rejected_odometry"] += 1
            return False
        self._odom, self._odom_t = odom, self._clock()
        return True

    def on_vehicle_heartbeat(self, mode: Px4Mode, armed: bool) -> None:
        now = self._clock()
        if self.state == BridgeState.WAITING_VEHICLE:
            self.state = BridgeState.STANDBY
            self._event(f"vehicle found: {mode.name}, {'armed' if armed else 'disarmed'}")
        elif self._link_lost:
            self._link_lost = False
            self._stream_since = None  # PX4 may have missed the stream: time it afresh
            self._event(f"link recovered: vehicle in {mode.name}")
        self._hb_t, self.armed = now, armed
        if mode != self.mode and self.mode is not None:
            self._event(f"vehicle mode {self.mode.name} -> {mode.name}")
        self.mode = mode
        if mode.is_offboard:
            if self.state in (BridgeState.STANDBY, BridgeState.ENGAGING):
                self.state = BridgeState.ENGAGED
                self._event("engaged: vehicle in OFFBOARD")
        elif self.state == BridgeState.ENGAGED:
            self._latch(BridgeState.LATCHED,
                        f"vehicle left OFFBOARD for {mode.name} while engaged (pilot or failsafe)")

    def on_command_result(self, action: Action, accepted: bool, detail: str) -> None:
        """Outcome of an action the link sent: COMMAND_ACK, or no ACK after all retries."""
        self._event(f"{action.value}: {'accepted' if accepted else 'FAILED'} ({detail})")
        if action == Action.REQUEST_OFFBOARD and self.state == BridgeState.ENGAGING:
            if accepted:
                self._offboard_accepted_t = self._clock()
            else:
                self.counters["mode_rejections"] += 1
                self._latch(BridgeState.LATCHED, f"OFFBOARD request failed: {detail}")
        elif action == Action.REQUEST_HOLD and not accepted:
            self.counters["mode_rejections"] += 1

    def engage(self) -> tuple[bool, str]:
        """The ``~/engage`` service: clear a latch and (if allowed) go for OFFBOARD again."""
        now = self._clock()
        if self.state == BridgeState.WAITING_VEHICLE or now - self._hb_t > HEARTBEAT_FRESH_S:
            return False, "no fresh vehicle heartbeat; nothing changed"
        if self.state in (BridgeState.ENGAGING, BridgeState.ENGAGED):
            return True, f"already {self.state.value}"
        was = self.latch_reason
        self.state, self.latch_reason = BridgeState.STANDBY, ""
        self._want_offboard, self._arm_sent = self.cfg.request_offboard, False
        if self.mode is not None and self.mode.is_offboard:
            self.state = BridgeState.ENGAGED
        how = ("will request OFFBOARD when ready" if self.cfg.request_offboard
               else "OFFBOARD must be selected by the pilot (request_offboard is false)")
        message = f"engaged by service: {self.state.value}; {how}" + (
            f" (cleared latch: {was})" if was else "")
        self._event(message)
        return True, message

    # ----------------------------------------------------------------- the periodic decision
    def tick(self) -> Tick:
        """Called once per setpoint period by the link; the returned command goes on the wire."""
        now = self._clock()
        if self.state == BridgeState.WAITING_VEHICLE:
            return Tick(ZERO_WORLD, "zero", ())
        if not self._link_lost and now - self._hb_t > self.cfg.link_timeout:
            self._link_lost = True
            self._event(f"link lost: no vehicle heartbeat for {now - self._hb_t:.1f} s")
        if self._stream_since is None:
            self._stream_since = now
        actions: list[Action] = []
        live = now - self._cmd_t + SETPOINT_PERIOD_S <= self.cfg.cmd_timeout
        if self.state == BridgeState.ENGAGED:
            stale = self._hold_reason(now)
            if stale:
                actions.append(self._request_hold(stale))
            elif (self.cfg.allow_arm and not self.armed and not self._arm_sent
                  and not self._link_lost):
                self._arm_sent = True
                actions.append(Action.ARM)
        elif self.state == BridgeState.ENGAGING:
            accepted = self._offboard_accepted_t
            if accepted is not None and now - accepted > self.cfg.mode_confirm_timeout:
                self._latch(BridgeState.LATCHED, "OFFBOARD accepted, never shown by the heartbeat")
        elif (self.state == BridgeState.LATCHED and self.mode is not None
              and self.mode.is_offboard and not self._link_lost):
            # In OFFBOARD with nobody driving (e.g. an OFFBOARD accepted after we gave up on
            # it): a zero-velocity hover drifts, so hand over to Hold.
            actions.append(self._request_hold("in OFFBOARD while latched"))
        elif self.state == BridgeState.STANDBY and self._want_offboard and not self.blockers(now):
            self.state, self._want_offboard = BridgeState.ENGAGING, False
            self._offboard_accepted_t = None
            actions.append(Action.REQUEST_OFFBOARD)
        use = live and self.state in DRIVING_STATES
        self._output = "command" if use else "zero"
        return Tick(self._fenced(self._cmd) if use else ZERO_WORLD, self._output, tuple(actions))

    def blockers(self, now: float) -> list[str]:
        """Why OFFBOARD cannot be requested right now (empty: it can)."""
        out = []
        if now - self._hb_t > HEARTBEAT_FRESH_S:
            out.append("vehicle heartbeat not fresh")
        stream = 0.0 if self._stream_since is None else now - self._stream_since
        if stream < self.cfg.offboard_min_stream_s:
            out.append(f"stream has run {stream:.1f} s < {self.cfg.offboard_min_stream_s} s")
        if now - self._cmd_t + SETPOINT_PERIOD_S > self.cfg.cmd_timeout:
            out.append("no live cmd_vel")
        if now - self._odom_t > self.cfg.odom_timeout:
            out.append("odometry stale")
        if not self.armed and not self.cfg.allow_arm:
            out.append("vehicle disarmed and allow_arm is false")
        return out

    def _hold_reason(self, now: float) -> str:
        if now - self._cmd_t > self.cfg.hold_timeout:
            return f"cmd_vel older than hold_timeout {self.cfg.hold_timeout} s"
        if now - self._odom_t > self.cfg.odom_timeout:
            return f"odometry older than odom_timeout {self.cfg.odom_timeout} s"
        return ""

    def _request_hold(self, reason: str) -> Action:
        self.counters["hold_requests"] += 1
        self._latch(BridgeState.HOLD_REQUESTED, f"Hold requested: {reason}")
        return Action.REQUEST_HOLD

    def _fenced(self, cmd: VelocityCommand) -> VelocityCommand:
        if not self.cfg.geofence_enabled:
            return cmd
        if self._odom is None:  # position unknown: the fence cannot be honoured
            return ZERO_WORLD
        o = self._odom
        return apply_geofence(cmd, (o.x, o.y, o.z), o.yaw, self.cfg.geofence_min,
                              self.cfg.geofence_max)

    # ----------------------------------------------------------------- reporting
    def _latch(self, state: BridgeState, reason: str) -> None:
        self.state, self.latch_reason = state, reason
        self._event(f"{state.value}: {reason}")

    def _event(self, text: str) -> None:
        self._events.append(text)
        self.last_event = text

    def pop_events(self) -> list[str]:
        """Events since the last call (the node logs them)."""
        events, self._events = self._events, []
        return events

    def snapshot(self) -> dict[str, Any]:
        """Plain-data state for ``~/state``."""
        now = self._clock()
        if self.state == BridgeState.WAITING_VEHICLE:
            link = "waiting"
        else:
            link = "lost" if self._link_lost else "ok"
        return {
            "bridge": self.state.value,
            "latch_reason": self.latch_reason,
            "link": link,
            "heartbeat_age": _age(now, self._hb_t),
            "vehicle_mode": None if self.mode is None else self.mode.name,
            "armed": self.armed,
            "output": self._output,
            "cmd_age": _age(now, self._cmd_t),
            "odom_age": _age(now, self._odom_t),
            "stream_s": None if self._stream_since is None else round(now - self._stream_since, 3),
            "waiting_for": self.blockers(now)
            if self.state == BridgeState.STANDBY and self._want_offboard else [],
            "request_offboard": self.cfg.request_offboard,
            "allow_arm": self.cfg.allow_arm,
            "last_event": self.last_event,
            **self.counters,
        }

"""The pymavlink connection owner: one thread does all MAVLink I/O.

It sends our heartbeat at 1 Hz (ONBOARD_CONTROLLER / AUTOPILOT_INVALID) and one
SET_POSITION_TARGET_LOCAL_NED every 50 ms from its own deadline timer, whatever the navigator
does, tracks the vehicle heartbeat and runs mode commands (COMMAND_LONG with COMMAND_ACK,
resends and retries). What to send is decided by ``watchdog.Watchdog``; callers on other
threads (the ROS node's callbacks) only touch the watchdog under ``_lock``.

Identity: we transmit with the vehicle's system id and component 191 (pymavlink's 255/0 are a
ground station's) and target the vehicle's own component from its heartbeat (pymavlink's
``wait_heartbeat`` would leave target_component 0). Nothing is sent before the first PX4
heartbeat: a ``udpin`` link has no peer address until then, and the system id is not known.
"""

from __future__ import annotations

import collections
import contextlib
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

# MAVLink 2 must be chosen before pymavlink builds its dialect module.
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # pymavlink was imported before us, as v1
    mavutil.set_dialect(mavutil.current_dialect)

from dnav_ros.mavlink import frames
from dnav_ros.mavlink.config import (
    HEARTBEAT_PERIOD_S,
    SETPOINT_PERIOD_S,
    BridgeConfig,
)
from dnav_ros.mavlink.watchdog import Action, OdomSample, Watchdog

MAV_STATE_ACTIVE = 4
REOPEN_DELAY_S = 1.0


def _command_for(action: Action) -> tuple[int, tuple[float, ...]]:
    """COMMAND_LONG id and param1..7 for an action. Arming never uses the 21196 force code."""
    if action == Action.ARM:
        return frames.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    mode = frames.OFFBOARD if action == Action.REQUEST_OFFBOARD else frames.HOLD
    return frames.MAV_CMD_DO_SET_MODE, (*frames.set_mode_params(mode), 0.0, 0.0, 0.0, 0.0)


@dataclass
class _Pending:
    """One COMMAND_LONG awaiting its ACK: resent on timeout, retried on TEMPORARILY_REJECTED."""

    action: Action
    command: int
    params: tuple[float, ...]
    attempts: int = 0
    sent_at: float = 0.0
    retry_at: float | None = None  # set while waiting to retry after a temporary rejection


class MavlinkLink:
    """Owns the pymavlink connection and the thread that streams setpoints."""

    def __init__(
        self,
        cfg: BridgeConfig,
        on_event: Callable[[str], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.cfg = cfg
        self._clock = clock
        self._watchdog = Watchdog(cfg, clock)
        self._lock = threading.Lock()
        self._on_event = on_event
        self._events: collections.deque[str] = collections.deque(maxlen=20)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._conn: Any = None
        self.local_address: tuple[str, int] | None = None
        self._target: tuple[int, int] | None = None  # (system, component) of the autopilot
        self._pending: _Pending | None = None
        self._queue: collections.deque[Action] = collections.deque()
        self._t0 = clock()
        self._link_error = ""
        self.stats = {"setpoints_sent": 0, "heartbeats_sent": 0, "timer_overruns": 0,
                      "ignored_heartbeats": 0, "link_errors": 0}

    # ----------------------------------------------------------------- lifecycle
    def start(self) -> None:
        """Open the connection (errors raise here, e.g. a bad device) and start the thread."""
        self._conn = self._open()
        port = getattr(self._conn, "port", None)
        if self.cfg.connection.startswith(("udp", "tcp")) and port is not None:
            self.local_address = port.getsockname()
        self._thread = threading.Thread(target=self._run, name="mavlink_link", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._conn is not None:
            self._conn.close()

    def _open(self) -> Any:
        sysid = self._target[0] if self._target else (self.cfg.vehicle_system_id or 1)
        try:
            return mavutil.mavlink_connection(
                self.cfg.connection, baud=self.cfg.baud, source_system=sysid,
                source_component=self.cfg.component_id)
        except ImportError as exc:  # pymavlink imports pyserial only for serial devices
            raise RuntimeError(f"{self.cfg.connection}: serial links need pyserial") from exc

    # ----------------------------------------------------------------- thread-safe API
    def submit_command(self, cmd: frames.VelocityCommand) -> bool:
        return self._call(self._watchdog.on_command, cmd)

    def submit_odometry(self, odom: OdomSample) -> bool:
        return self._call(self._watchdog.on_odometry, odom)

    def engage(self) -> tuple[bool, str]:
        return self._call(self._watchdog.engage)

    def state(self) -> dict[str, Any]:
        with self._lock:
            snap = self._watchdog.snapshot()
        pending = self._pending  # owned by the link thread: read it once
        return {
            **snap,
            "link_thread_alive": self._thread is not None and self._thread.is_alive(),
            "vehicle_system_id": self._target[0] if self._target else None,
            "component_id": self.cfg.component_id,
            "connection": self.cfg.connection,
            "pending_command": pending.action.value if pending else None,
            "link_error": self._link_error,
            "recent_events": list(self._events),
            **self.stats,
        }

    def _call(self, fn: Callable[..., Any], *args: Any) -> Any:
        with self._lock:
            result = fn(*args)
            events = self._watchdog.pop_events()
        for text in events:
            self._events.append(text)
            if self._on_event is not None:
                self._on_event(text)
        return result

    # ----------------------------------------------------------------- the link thread
    def _run(self) -> None:
        try:
            self._loop()
        except Exception as exc:  # a bug, not I/O: say so loudly, PX4's loss failsafe takes over
            self._link_error = f"link thread stopped: {exc!r}"
            if self._on_event is not None:
                self._on_event(self._link_error)
            raise

    def _loop(self) -> None:
        next_setpoint = next_heartbeat = self._clock()
        while not self._stop.is_set():
            try:
                now = self._clock()
                # Our heartbeat waits for the vehicle's, then goes out at once and every second.
                if now >= next_heartbeat and self._target is not None:
                    self._send_heartbeat()
                    next_heartbeat = self._advance(next_heartbeat, HEARTBEAT_PERIOD_S, now)
                if now >= next_setpoint:
                    self._send_setpoint()
                    self.stats["timer_overruns"] += int(now - next_setpoint >= SETPOINT_PERIOD_S)
                    next_setpoint = self._advance(next_setpoint, SETPOINT_PERIOD_S, now)
                heartbeat_due = next_heartbeat if self._target is not None else math.inf
                deadline = min(next_setpoint, heartbeat_due, self._service_pending(now))
                self._receive_until(deadline)
            except OSError as exc:  # device unplugged, socket error: report and reopen
                self.stats["link_errors"] += 1
                self._link_error = f"{type(exc).__name__}: {exc}"
                self._reopen()

    @staticmethod
    def _advance(deadline: float, period: float, now: float) -> float:
        """Next deadline on a fixed grid (no drift); after a stall, restart from now."""
        deadline += period
        return deadline if deadline > now else now + period

    def _reopen(self) -> None:
        with contextlib.suppress(OSError):
            self._conn.close()
        while not self._stop.wait(REOPEN_DELAY_S):
            try:
                self._conn = self._open()
                return
            except (OSError, RuntimeError) as exc:
                self._link_error = f"reopen failed: {exc}"

    def _receive_until(self, deadline: float) -> None:
        while True:
            msg = self._conn.recv_msg()
            if msg is not None:
                self._handle(msg)
            remaining = deadline - self._clock()
            if remaining <= 0:
                return
            if msg is None:
                self._conn.select(remaining)

    def _send_heartbeat(self) -> None:
        self._conn.mav.heartbeat_send(frames.MAV_TYPE_ONBOARD_CONTROLLER,
                                      frames.MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE)
        self.stats["heartbeats_sent"] += 1

    def _send_setpoint(self) -> None:
        tick = self._call(self._watchdog.tick)
        for action in tick.actions:
            if action == Action.REQUEST_HOLD:  # safety first: Hold supersedes anything queued
                self._queue.clear()
                self._pending = None
            self._queue.append(action)
        if self._target is None:
            return
        sp = frames.to_setpoint(tick.command)
        time_boot_ms = int((self._clock() - self._t0) * 1000) & 0xFFFFFFFF  # PX4 ignores it
        self._conn.mav.set_position_target_local_ned_send(
            time_boot_ms, *self._target, sp.frame, sp.type_mask,
            0.0, 0.0, 0.0, sp.vx, sp.vy, sp.vz, 0.0, 0.0, 0.0, 0.0, sp.yaw_rate)
        self.stats["setpoints_sent"] += 1

    # ----------------------------------------------------------------- mode commands
    def _service_pending(self, now: float) -> float:
        """Send, resend or give up on the command in flight; returns when to look again."""
        if self._pending is None and self._queue:
            action = self._queue.popleft()
            self._pending = _Pending(action, *_command_for(action))
            self._transmit(now)
        p = self._pending
        if p is None:
            return now + SETPOINT_PERIOD_S
        if p.retry_at is not None:
            if now >= p.retry_at:
                self._transmit(now)
        elif now - p.sent_at > self.cfg.command_ack_timeout:
            if p.attempts > self.cfg.command_retries:
                self._finish(False, f"no COMMAND_ACK after {p.attempts} attempts")
                return now
            self._transmit(now)
        if self._pending is None:
            return now
        if self._pending.retry_at is not None:
            return self._pending.retry_at
        return self._pending.sent_at + self.cfg.command_ack_timeout

    def _transmit(self, now: float) -> None:
        p = self._pending
        assert p is not None and self._target is not None
        self._conn.mav.command_long_send(*self._target, p.command, min(p.attempts, 255), *p.params)
        p.attempts += 1
        p.sent_at, p.retry_at = now, None

    def _on_ack(self, result: int) -> None:
        p = self._pending
        assert p is not None
        name = frames.MAV_RESULT_NAMES.get(result, f"result {result}")
        if result == frames.MAV_RESULT_ACCEPTED:
            self._finish(True, name)
        elif result == frames.MAV_RESULT_IN_PROGRESS:
            p.sent_at = self._clock()  # the final ACK follows; wait for it afresh
        elif (result == frames.MAV_RESULT_TEMPORARILY_REJECTED
              and p.attempts <= self.cfg.command_retries):
            p.retry_at = self._clock() + self.cfg.command_ack_timeout
        else:
            self._finish(False, f"{name} after {p.attempts} attempt(s)")

    def _finish(self, accepted: bool, detail: str) -> None:
        p = self._pending
        assert p is not None
        self._pending = None
        self._call(self._watchdog.on_command_result, p.action, accepted, detail)

    # ----------------------------------------------------------------- incoming
    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            self._on_heartbeat(msg)
        elif kind == "COMMAND_ACK" and self._pending is not None:
            ours = msg.target_system in (0, self._conn.mav.srcSystem)
            if (msg.command == self._pending.command and ours
                    and (msg.get_srcSystem(), msg.get_srcComponent()) == self._target):
                self._on_ack(msg.result)

    def _on_heartbeat(self, msg: Any) -> None:
        # Only PX4's flight controller counts: ground stations and companions say autopilot
        # INVALID, and PX4's own camera or gimbal components have other component ids.
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.autopilot != frames.MAV_AUTOPILOT_PX4 or source[1] != frames.MAV_COMP_ID_AUTOPILOT1:
            self.stats["ignored_heartbeats"] += 1
            return
        if self._target is None:
            if self.cfg.vehicle_system_id not in (0, source[0]):
                self.stats["ignored_heartbeats"] += 1
                return
            self._target = source
            self._conn.mav.srcSystem = source[0]  # speak as part of the vehicle's system
        elif source != self._target:
            self.stats["ignored_heartbeats"] += 1
            return
        custom = msg.base_mode & frames.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        mode = frames.Px4Mode.decode(msg.custom_mode) if custom else frames.Px4Mode(0)
        armed = bool(msg.base_mode & frames.MAV_MODE_FLAG_SAFETY_ARMED)
        self._call(self._watchdog.on_vehicle_heartbeat, mode, armed)

"""A loopback model of PX4's offboard rules, on pymavlink, for the bridge's conformance tests.

This is NOT PX4 and passing against it is not PX4 verification: it encodes only the offboard
rules of docs/mavlink_bridge.md, so the tests show conformance to that model.

- HEARTBEAT at 1 Hz from (system, 1): type quadrotor, autopilot PX4 (12), base_mode with the
  custom-mode flag (and armed flag), custom_mode = main << 16 | sub << 24.
- SET_POSITION_TARGET_LOCAL_NED is accepted only with our target ids (or 0) and frame LOCAL_NED
  or BODY_NED; others are dropped (and recorded as such). Every accepted setpoint is recorded.
- DO_SET_MODE OFFBOARD is TEMPORARILY_REJECTED until the stream has run ``offboard_min_stream_s``
  (PX4: about 1 s); other modes are accepted.
- In OFFBOARD, no setpoint for ``loss_timeout`` (COM_OF_LOSS_T, 1 s) switches to ``failsafe_mode``
  (Hold here, as the bridge's tests assume; real PX4's COM_OBL_RC_ACT default is Position mode).
- Arms only on MAV_CMD_COMPONENT_ARM_DISARM; the pilot's RC is modelled by ``pilot_set_mode``.

Also ``UdpRelay``: a loopback UDP forwarder whose ``cut`` flag drops traffic both ways.
"""

from __future__ import annotations

import select
import socket
import threading
import time
from dataclasses import dataclass
from typing import Any

from dnav_ros.mavlink import frames
from dnav_ros.mavlink.link import mavutil

MAV_TYPE_QUADROTOR = 2
MAV_STATE_STANDBY, MAV_STATE_ACTIVE = 3, 4
MAV_RESULT_UNSUPPORTED = 3
ACCEPTED_FRAMES = (frames.MAV_FRAME_LOCAL_NED, frames.MAV_FRAME_BODY_NED)


@dataclass(frozen=True)
class ReceivedSetpoint:
    t: float  # time.monotonic() at reception
    source: tuple[int, int]
    frame: int
    type_mask: int
    vx: float
    vy: float
    vz: float
    yaw_rate: float
    mavlink2: bool


@dataclass(frozen=True)
class Command:
    t: float
    source: tuple[int, int]
    command: int
    params: tuple[float, ...]
    result: int | None  # the ACK result sent, None if the command was ignored


@dataclass(frozen=True)
class Heartbeat:
    t: float
    source: tuple[int, int]
    type: int
    autopilot: int
    mavlink2: bool


def _is_mavlink2(msg: Any) -> bool:
    return msg.get_msgbuf()[0] == 0xFD


class FakePx4:
    """The vehicle side: connects (udpout) to the bridge's ``udpin`` address."""

    def __init__(
        self,
        address: tuple[str, int],
        system_id: int = 1,
        armed: bool = True,
        mode: frames.Px4Mode = frames.POSCTL,
        offboard_min_stream_s: float = 1.0,
        loss_timeout: float = 1.0,
        failsafe_mode: frames.Px4Mode = frames.HOLD,
        deny_offboard: bool = False,
    ) -> None:
        self.system_id, self.component_id = system_id, 1
        self.conn = mavutil.mavlink_connection(
            f"udpout:{address[0]}:{address[1]}", source_system=system_id, source_component=1)
        self.offboard_min_stream_s = offboard_min_stream_s
        self.loss_timeout = loss_timeout
        self.failsafe_mode = failsafe_mode
        self.deny_offboard = deny_offboard
        self.lock = threading.Lock()
        self.armed = armed
        self.mode = mode
        self.setpoints: list[ReceivedSetpoint] = []
        self.dropped: list[tuple[float, str]] = []
        self.commands: list[Command] = []
        self.companion_heartbeats: list[Heartbeat] = []
        self.mode_log: list[tuple[float, str, str]] = []  # (t, mode name, cause)
        self._stream_since: float | None = None
        self._last_setpoint = -1e9
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fake_px4", daemon=True)

    # ----------------------------------------------------------------- test controls
    def start(self) -> FakePx4:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.conn.close()

    def pilot_set_mode(self, mode: frames.Px4Mode) -> None:
        """The pilot flips the RC mode switch."""
        with self.lock:
            self._set_mode(mode, "pilot")

    def set_armed(self, armed: bool) -> None:
        """The pilot arms or disarms by hand."""
        with self.lock:
            self.armed = armed

    def commands_of(self, command: int, main_mode: int | None = None) -> list[Command]:
        with self.lock:
            return [c for c in self.commands if c.command == command
                    and (main_mode is None or int(c.params[1]) == main_mode)]

    # ----------------------------------------------------------------- the vehicle loop
    def _run(self) -> None:
        next_heartbeat = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            with self.lock:
                if now >= next_heartbeat:
                    self._send_heartbeat()
                    next_heartbeat += 1.0
                if self.mode.is_offboard and now - self._last_setpoint > self.loss_timeout:
                    self._set_mode(self.failsafe_mode, "offboard_loss")
            self.conn.select(0.01)
            while (msg := self.conn.recv_msg()) is not None:
                with self.lock:
                    self._handle(msg, time.monotonic())

    def _send_heartbeat(self) -> None:
        base = frames.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        base |= frames.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
        self.conn.mav.heartbeat_send(
            MAV_TYPE_QUADROTOR, frames.MAV_AUTOPILOT_PX4, base, self.mode.encode(),
            MAV_STATE_ACTIVE if self.armed else MAV_STATE_STANDBY)

    def _set_mode(self, mode: frames.Px4Mode, cause: str) -> None:
        if mode != self.mode:
            self.mode = mode
            self.mode_log.append((time.monotonic(), mode.name, cause))

    def _for_us(self, msg: Any) -> bool:
        return (msg.target_system in (0, self.system_id)
                and msg.target_component in (0, self.component_id))

    def _stream_ok(self, now: float) -> bool:
        return (self._stream_since is not None and now - self._last_setpoint <= self.loss_timeout
                and now - self._stream_since >= self.offboard_min_stream_s)

    def _handle(self, msg: Any, now: float) -> None:
        kind = msg.get_type()
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "HEARTBEAT":
            self.companion_heartbeats.append(
                Heartbeat(now, source, msg.type, msg.autopilot, _is_mavlink2(msg)))
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            if not self._for_us(msg):
                self.dropped.append((now, "target"))
            elif msg.coordinate_frame not in ACCEPTED_FRAMES:
                self.dropped.append((now, "frame"))
            else:
                if self._stream_since is None or now - self._last_setpoint > self.loss_timeout:
                    self._stream_since = now
                self._last_setpoint = now
                self.setpoints.append(ReceivedSetpoint(
                    now, source, msg.coordinate_frame, msg.type_mask, msg.vx, msg.vy, msg.vz,
                    msg.yaw_rate, _is_mavlink2(msg)))
        elif kind == "COMMAND_LONG":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                      msg.param7)
            result = self._command(msg.command, params, now) if self._for_us(msg) else None
            self.commands.append(Command(now, source, msg.command, params, result))
            if result is not None:
                self.conn.mav.command_ack_send(msg.command, result, 0, 0, *source)

    def _command(self, command: int, params: tuple[float, ...], now: float) -> int:
        if command == frames.MAV_CMD_DO_SET_MODE:
            if not int(params[0]) & frames.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return frames.MAV_RESULT_DENIED
            mode = frames.Px4Mode(int(params[1]), int(params[2]))
            if mode.is_offboard:
                if self.deny_offboard:
                    return frames.MAV_RESULT_DENIED
                if not self._stream_ok(now):
                    return frames.MAV_RESULT_TEMPORARILY_REJECTED
            self._set_mode(mode, "command")
            return frames.MAV_RESULT_ACCEPTED
        if command == frames.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = params[0] == 1.0
            return frames.MAV_RESULT_ACCEPTED
        return MAV_RESULT_UNSUPPORTED


class UdpRelay:
    """Forwards UDP between a client (the fake PX4) and ``server`` (the bridge); ``cut`` drops.

    The client sends to ``address``; the server sees the relay's back socket as its peer.
    """

    def __init__(self, server: tuple[str, int]) -> None:
        self.server = server
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind(("127.0.0.1", 0))
        self.address: tuple[str, int] = self.front.getsockname()
        self.cut = False
        self._client: tuple[str, int] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="udp_relay", daemon=True)

    def start(self) -> UdpRelay:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.front.close()
        self.back.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.front, self.back], [], [], 0.05)
            for sock in ready:
                data, addr = sock.recvfrom(65535)
                if sock is self.front:
                    self._client = addr
                    if not self.cut:
                        self.back.sendto(data, self.server)
                elif not self.cut and self._client is not None:
                    self.front.sendto(data, self._client)

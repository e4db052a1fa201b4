"""When the navigator ticks, and whether a tick's command goes out: no ROS, times as arguments.

The node runs a check timer at :data:`CHECKS_PER_PERIOD` x ``rate_hz`` and asks
:class:`TickSchedule` on every check and every input whether a tick is due now; the schedule
books each tick it grants. One timer faster than the rate, rather than one at the rate, lets a
tick's due time follow the clouds without racing them.

``tick_source: timer``: a new cloud in the history is acted on at once (``tick_on_cloud``), and
the timer ticks after a grace of a little over one period, so that clouds at ``rate_hz`` drive
every tick while slower clouds (a 10 Hz Mid-360) get timer ticks in between, and zero commands
keep flowing when the inputs stop. ``tick_source: odom`` (lock-step simulation): every odometry
message is a tick, the timer only a watchdog.
"""

from __future__ import annotations

from dnav_ros.navigator.config import NavigatorConfig

CHECKS_PER_PERIOD = 4
CLOUD_GRACE = 1.25  # periods from a cloud tick to the fallback timer tick
CLOUD_SPACING = 0.9  # periods at least between two cloud ticks' slots
CLOUD_LATE = 0.5  # periods a cloud tick may come late and still count from its due slot
ODOM_WATCHDOG = 1.5  # odom mode: periods without odometry before the timer ticks
TIMER_SLACK = 1e-4  # s: a check this close to the due time ticks (timer jitter)
NOT_READY = ("no_goal", "no_odometry", "no_cloud")  # odom mode: no first command yet


class TickSchedule:
    """Tick decisions for one navigator (:class:`NavigatorConfig` ``rate_hz``,
    ``tick_source``, ``tick_on_cloud``)."""

    def __init__(self, cfg: NavigatorConfig) -> None:
        self.cfg = cfg
        self.check_period = cfg.period / CHECKS_PER_PERIOD
        self.last_tick: float | None = None
        self.last_tick_from_input = False
        self.next_due: float | None = None
        self.cloud_slot: float | None = None  # when the last cloud tick was due (see on_input)
        self.commanded = False  # a command has gone out (see publishes)

    def on_input(self, now: float, odometry: bool, pushed: bool) -> bool:
        """An odometry message (``odometry``) or a cloud arrived; ``pushed``: a scan entered
        the history with it. True: tick now (booked as an input tick)."""
        if self.cfg.tick_source == "odom":
            due = odometry
        else:
            # Not twice within one period after another cloud tick (caps the rate for clouds
            # faster than rate_hz), but always after a timer tick: that one ran without this
            # cloud, and waiting for the next timer tick would lock the ticks into the wrong
            # phase (measured: 40 ms latency). The spacing counts from the last cloud tick's
            # slot, not its arrival: a cloud that came late (delivery or the host's scheduling,
            # up to CLOUD_LATE periods) counts from when it was due, one period after the slot
            # before (also when the fallback timer ticked while it was late), so the next cloud
            # on time is not refused and left to the fallback timer 1.25 periods on (measured:
            # p99 24-39 ms on a loaded 2-core machine).
            follows_cloud = self.cloud_slot is not None and self.last_tick_from_input
            due = pushed and self.cfg.tick_on_cloud and not (
                follows_cloud and now - self.cloud_slot < CLOUD_SPACING * self.cfg.period)
            if due:
                period = self.cfg.period
                self.cloud_slot = now if self.cloud_slot is None else min(
                    now, max(self.cloud_slot + period, now - CLOUD_LATE * period))
        if due:
            self._book(now, from_input=True)
        return due

    def on_timer(self, now: float) -> bool:
        """A check of the timer. True: tick now (booked as a timer tick)."""
        due = self.next_due is None or now >= self.next_due - TIMER_SLACK
        if due:
            self._book(now, from_input=False)
        return due

    def publishes(self, state: str) -> bool:
        """Whether a tick that ended in ``state`` sends its command.

        A lock-step simulator waits for the first command and offers the tick again: one sent
        before the goal or the first cloud arrived (topics are discovered one by one) would be
        flown as a zero command, and the run would depend on discovery order. Once commanding,
        a hold is always sent (a cancelled goal must stop the vehicle)."""
        starting = self.cfg.tick_source == "odom" and not self.commanded
        if starting and state in NOT_READY:
            return False
        self.commanded = True
        return True

    def _book(self, now: float, from_input: bool) -> None:
        """Record a tick and set when the timer ticks next: after an input tick one grace
        later; timer ticks on a fixed schedule (no drift); in odom mode the watchdog."""
        self.last_tick, self.last_tick_from_input = now, from_input
        period = self.cfg.period
        if self.cfg.tick_source == "odom":
            self.next_due = now + ODOM_WATCHDOG * period
        elif from_input:
            self.next_due = now + CLOUD_GRACE * period
        elif self.next_due is None or self.next_due + period <= now:
            self.next_due = now + period
        else:
            self.next_due += period

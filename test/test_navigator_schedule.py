"""The navigator's tick schedule on a fake clock: which inputs and timer checks tick."""

from __future__ import annotations

import numpy as np
import pytest

from dnav_ros.navigator import NavigatorConfig, TickSchedule

PERIOD = 0.05  # rate_hz 20


def run(schedule: TickSchedule, clouds: list[float], seconds: float,
        odometry: list[float] = ()) -> list[tuple[float, str]]:
    """Feed timer checks every check period plus the given input times, in time order; the
    ticks granted, as (time, 'cloud' | 'odom' | 'timer')."""
    checks = np.arange(0.0, seconds, schedule.check_period)
    events = sorted([(t, "timer") for t in checks] + [(t, "cloud") for t in clouds]
                    + [(t, "odom") for t in odometry])
    ticks = []
    for t, kind in events:
        due = (schedule.on_timer(t) if kind == "timer"
               else schedule.on_input(t, odometry=kind == "odom", pushed=True))
        if due:
            ticks.append((t, kind))
    return ticks


def test_every_cloud_at_the_rate_drives_a_tick_and_the_timer_stays_out() -> None:
    rng = np.random.default_rng(0)
    clouds = list(0.02 + PERIOD * np.arange(40) + rng.uniform(-0.002, 0.002, 40))  # jitter
    ticks = run(TickSchedule(NavigatorConfig()), clouds, 2.0)
    after_first = [k for t, k in ticks if t > clouds[0]]
    assert after_first.count("cloud") == 39 and after_first.count("timer") == 0


def test_a_late_cloud_does_not_cost_the_next_one_its_tick() -> None:
    """Clouds at the rate, every fifth delivered up to 25 ms late (a loaded host): the cloud
    after a late one is less than 0.9 periods behind it, and still ticks at once."""
    for late in (0.006, 0.012, 0.02, 0.025):
        clouds = list(0.02 + PERIOD * np.arange(40))
        for k in range(3, 40, 5):
            clouds[k] += late
        ticks = run(TickSchedule(NavigatorConfig()), clouds, 2.0)
        assert [t for t, k in ticks if k == "cloud"] == clouds, late
        timer = [t for t, k in ticks if k == "timer" and t > clouds[0]]
        # A cloud later than the grace (0.25 periods) has the fallback tick before it.
        assert len(timer) == (0 if late < 0.25 * PERIOD else 8), late


def test_slower_clouds_are_acted_on_at_once_with_timer_ticks_between() -> None:
    """A 10 Hz Mid-360 under a 20 Hz node: a tick at each cloud, one timer tick a grace of
    1.25 periods after it, and so 20 ticks a second."""
    clouds = list(0.1 * np.arange(1, 20))
    ticks = run(TickSchedule(NavigatorConfig()), clouds, 2.0)
    cloud_ticks = [t for t, k in ticks if k == "cloud"]
    assert cloud_ticks == clouds
    between = [t for t, k in ticks if k == "timer" and clouds[0] < t < clouds[-1]]
    assert len(between) == len(clouds) - 1
    assert all(np.isclose((t - 0.1) % 0.1, 1.25 * PERIOD, atol=1e-9) for t in between)


def test_clouds_faster_than_the_rate_are_capped_to_it() -> None:
    clouds = list(0.025 * np.arange(1, 80))  # 40 Hz
    ticks = [t for t, k in run(TickSchedule(NavigatorConfig()), clouds, 2.0) if k == "cloud"]
    assert np.diff(ticks).min() >= 0.9 * PERIOD - 1e-9
    assert 35 <= len(ticks) <= 41


def test_without_inputs_the_timer_ticks_at_the_rate_without_drift() -> None:
    ticks = run(TickSchedule(NavigatorConfig()), [], 1.0)
    times = [t for t, _ in ticks]
    assert len(times) == 20
    np.testing.assert_allclose(times, PERIOD * np.arange(20), atol=1e-9)


def test_tick_on_cloud_off_leaves_the_ticks_to_the_timer() -> None:
    ticks = run(TickSchedule(NavigatorConfig(tick_on_cloud=False)), [0.33, 0.51], 1.0)
    assert {k for _, k in ticks} == {"timer"} and len(ticks) == 20


def test_odom_mode_ticks_on_every_odometry_with_the_timer_as_watchdog() -> None:
    """Lock-step: each odometry is a tick, clouds are not; the timer ticks only 1.5 periods
    after the last odometry."""
    odometry = list(PERIOD * np.arange(1, 11))  # 0.05 .. 0.5
    ticks = run(TickSchedule(NavigatorConfig(tick_source="odom")), [0.12, 0.27], 1.0,
                odometry)
    assert [t for t, k in ticks if k == "odom"] == odometry
    assert not [t for t, k in ticks if k == "cloud"]
    timer = [t for t, k in ticks if k == "timer"]
    assert timer[0] == 0.0 and all(t >= 0.5 + 1.5 * PERIOD - 1e-9 for t in timer[1:])
    assert len(timer) > 1


@pytest.mark.parametrize("source, first_holds_sent", [("odom", False), ("timer", True)])
def test_a_lock_step_run_sends_nothing_until_ready_then_every_hold(source,
                                                                   first_holds_sent) -> None:
    schedule = TickSchedule(NavigatorConfig(tick_source=source))
    assert schedule.publishes("no_goal") == first_holds_sent
    assert schedule.publishes("no_cloud") == first_holds_sent
    assert schedule.publishes("navigating")
    assert schedule.publishes("no_goal") and schedule.publishes("stale_cloud")

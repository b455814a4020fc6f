"""Pure sync cores on synthetic arrays: clock map, frame<->trigger matching, labels, parameters."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from enavi_sync.core.clock_map import ClockMap
from enavi_sync.core.frame_matcher import FrameMatcher
from enavi_sync.core.labels import EMPTY_HOLD, EMPTY_INTERPOLATE, WindowAverager
from enavi_sync.core.sync_params import SyncParams, load_params_file
from enavi_sync.errors import SyncError
from enavi_sync.formats import episode_file as ef

HOST0_NS = 1_700_000_000_000_000_000
PERIOD_US = 33_333


def _true_host_ns(t_us: np.ndarray | int, drift_ppm: float = 40.0, offset_ns: int = HOST0_NS) -> np.ndarray:
    return offset_ns + np.round(np.asarray(t_us, dtype=np.float64) * 1000.0 * (1 + drift_ppm * 1e-6)).astype(
        np.int64
    )


# -- clock map ------------------------------------------------------------------------------------


def _packet_pairs(seconds: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    t_us = np.arange(5_000_000, 5_000_000 + int(seconds * 1e6), 1000, dtype=np.int64)
    delay_ns = rng.exponential(150_000, t_us.size).astype(np.int64) + 300_000  # 0.3 ms + jitter
    spikes = rng.random(t_us.size) < 0.02
    delay_ns[spikes] += rng.integers(2_000_000, 20_000_000, spikes.sum())  # scheduling stalls
    early = rng.random(t_us.size) < 0.002
    delay_ns[early] -= 50_000_000  # a few stamps far too early
    return t_us, _true_host_ns(t_us) + delay_ns


def test_clock_map_recovers_offset_and_drift_despite_jitter_and_outliers() -> None:
    rng = np.random.default_rng(1)
    t_us, host_ns = _packet_pairs(20.0, rng)
    clock = ClockMap()
    for t, h in zip(t_us, host_ns, strict=True):
        clock.add(int(t), int(h))
    assert clock.fit.drift_ppm == pytest.approx(40.0, abs=3.0)
    probe = np.arange(6_000_000, 24_000_000, 997_123)
    errors_us = [(clock.to_host_ns(int(t)) - _true_host_ns(int(t)) - 300_000) / 1000 for t in probe]
    # Lower envelope: within a few tens of µs of the least delay (0.3 ms), never pulled by stalls.
    assert max(abs(e) for e in errors_us) < 60.0
    for t in probe:
        assert abs(clock.to_sensor_us(clock.to_host_ns(int(t))) - int(t)) <= 1


def test_clock_map_online_error_stays_small_from_the_first_second() -> None:
    rng = np.random.default_rng(2)
    t_us, host_ns = _packet_pairs(5.0, rng)
    clock = ClockMap()
    worst_us = 0.0
    for index, (t, h) in enumerate(zip(t_us, host_ns, strict=True)):
        clock.add(int(t), int(h))
        if index > 200:  # after 0.2 s of packets, extrapolating 33 ms ahead
            ahead = int(t) + PERIOD_US
            error = (clock.to_host_ns(ahead) - _true_host_ns(ahead) - 300_000) / 1000
            worst_us = max(worst_us, abs(error))
    assert worst_us < 400.0


def test_clock_map_refuses_a_drift_no_clock_has() -> None:
    """Stamps that stand still while sensor time runs (a stalled publisher) leave the map usable."""
    clock = ClockMap(jump_ns=10_000_000_000)  # no restart: the fit itself must cope
    for t in range(0, 2_000_000, 1_000):
        clock.add(5_000_000 + t, 1_000_000_000)
    assert clock.fit.drift_ppm == 0.0  # a slope of -1e6 ppm is refused, not inverted
    assert isinstance(clock.to_sensor_us(1_500_000_000), int)
    wrong = ClockMap(jump_ns=10_000_000_000)
    for t in range(0, 2_000_000, 1_000):  # host stamps advancing at half speed: -500 000 ppm
        wrong.add(5_000_000 + t, 1_000_000_000 + t * 500)
    assert wrong.fit.drift_ppm == 0.0
    fine = ClockMap()
    for t in range(0, 2_000_000, 1_000):  # 200 ppm: a real (if poor) crystal, fitted
        fine.add(5_000_000 + t, 1_000_000_000 + t * 1000 + t // 5)
    assert fine.fit.drift_ppm == pytest.approx(200.0, abs=5.0)


def test_clock_map_is_a_function_of_its_inputs() -> None:
    rng = np.random.default_rng(3)
    t_us, host_ns = _packet_pairs(3.0, rng)
    maps = [ClockMap(), ClockMap()]
    for clock in maps:
        for t, h in zip(t_us, host_ns, strict=True):
            clock.add(int(t), int(h))
    assert maps[0].fit == maps[1].fit


# -- frame <-> trigger matching -------------------------------------------------------------------


class _Scenario:
    """Trigger edges every period, frames stamped latency + jitter after their edge."""

    def __init__(
        self,
        frames: int = 120,
        latency_us: int = 21_000,
        seed: int = 0,
        stall: tuple[int, int] | None = None,
        stall_packets: bool = True,
    ) -> None:
        rng = np.random.default_rng(seed)
        self.edges_us = 7_000_000 + PERIOD_US * np.arange(frames, dtype=np.int64)
        jitter_ns = rng.integers(-1_500_000, 1_500_000, frames)
        self.stall = stall
        self.stall_packets = stall_packets
        self.frame_ns = (
            _true_host_ns(self.edges_us)
            + latency_us * 1000
            + jitter_ns
            + np.array([self.stall_ns(int(t) + latency_us) for t in self.edges_us], dtype=np.int64)
        )
        self.clock = ClockMap()

    def stall_ns(self, t_us: int) -> int:
        """Extra delay of every stamp taken at sensor time ``t_us``.

        ``stall = (start_us, delay_ms)``: at ``start_us`` the camera drivers (the RGB driver alone
        with ``stall_packets`` false) stall for ``delay_ms``, then hand over what they held as fast
        as they can, catching up at half real time (a publisher that fell behind and bursts).
        """
        if self.stall is None or t_us < self.stall[0]:
            return 0
        return max(0, self.stall[1] * 1_000_000 - (t_us - self.stall[0]) * 500)

    def run(
        self, *, drop_edges: set[int] = frozenset(), drop_frames: set[int] = frozenset(), **kwargs: object
    ) -> tuple[FrameMatcher, list]:
        """Feed edges and frames interleaved as they would arrive; return the decisions."""
        matcher = FrameMatcher(**kwargs)  # type: ignore[arg-type]
        decisions = []
        step_us = 1000
        t_end = int(self.edges_us[-1]) + 200_000
        edges = [(int(t), i) for i, t in enumerate(self.edges_us) if i not in drop_edges]
        frames = [(int(h), i) for i, h in enumerate(self.frame_ns) if i not in drop_frames]
        for t in range(int(self.edges_us[0]) - 50_000, t_end, step_us):
            self.clock.add(
                t, int(_true_host_ns(t)) + 200_000 + (self.stall_ns(t) if self.stall_packets else 0)
            )
            fit = self.clock.fit
            while edges and edges[0][0] <= t:
                edge_t, _ = edges.pop(0)
                matcher.add_edge(edge_t, self.clock.to_host_ns(edge_t), fit)
            progress_ns = self.clock.to_host_ns(t)
            while frames and frames[0][0] <= progress_ns:
                stamp, index = frames.pop(0)
                matcher.add_frame(index, stamp)
            decisions += matcher.decide(progress_ns, fit=fit)
        decisions += matcher.decide(self.clock.to_host_ns(t_end), final=True, fit=self.clock.fit)
        return matcher, decisions


def test_clean_stream_matches_every_frame_to_its_own_edge() -> None:
    scenario = _Scenario()
    matcher, decisions = scenario.run()
    assert [d.key for d in decisions] == list(range(120))
    assert [d.end_sensor_us for d in decisions] == scenario.edges_us.tolist()
    assert all(d.flags == 0 for d in decisions)
    counts = matcher.counts
    assert (counts.dropped_frames, counts.interpolated_triggers, counts.host_time_windows) == (0, 0, 0)


def test_dropped_frames_are_counted_and_flag_the_next_frame() -> None:
    scenario = _Scenario()
    matcher, decisions = scenario.run(drop_frames={10, 11, 50})
    assert matcher.counts.dropped_frames == 3
    by_key = {d.key: d for d in decisions}
    assert 10 not in by_key and 11 not in by_key
    assert by_key[12].flags == ef.FLAG_AFTER_DROPPED_FRAME
    assert by_key[51].flags == ef.FLAG_AFTER_DROPPED_FRAME
    assert by_key[12].end_sensor_us == scenario.edges_us[12]
    assert sum(d.flags != 0 for d in decisions) == 2


def test_dropped_trigger_is_filled_in_from_the_period() -> None:
    scenario = _Scenario()
    matcher, decisions = scenario.run(drop_edges={30, 31, 77})
    assert matcher.counts.interpolated_triggers == 3
    by_key = {d.key: d for d in decisions}
    assert len(decisions) == 120
    for key in (30, 31, 77):
        assert by_key[key].flags == ef.FLAG_INTERPOLATED_TRIGGER
        assert abs(by_key[key].end_sensor_us - scenario.edges_us[key]) <= 2
    assert by_key[32].flags == 0 and by_key[32].end_sensor_us == scenario.edges_us[32]


def test_duplicate_frames_and_edges_are_dropped() -> None:
    scenario = _Scenario(frames=40)
    matcher = FrameMatcher()
    clock = scenario.clock
    for t in range(6_900_000, 8_600_000, 1000):
        clock.add(t, int(_true_host_ns(t)) + 200_000)
    fit = clock.fit
    for t in scenario.edges_us:
        matcher.add_edge(int(t), clock.to_host_ns(int(t)), fit)
        matcher.add_edge(int(t) + 40, clock.to_host_ns(int(t) + 40), fit)  # switch bounce
    for index, stamp in enumerate(scenario.frame_ns):
        matcher.add_frame(index, int(stamp))
        if index == 5:
            matcher.add_frame("again", int(stamp))  # the same message twice
        if index == 20:
            matcher.add_frame("second", int(stamp) + 2_000_000)  # a second frame for one edge
    decisions = matcher.decide(clock.to_host_ns(8_600_000), fit=fit)
    assert matcher.counts.duplicate_triggers == 40
    assert matcher.counts.duplicate_frames == 2
    assert [d.key for d in decisions] == list(range(40))
    assert [d.end_sensor_us for d in decisions] == scenario.edges_us.tolist()


def test_without_triggers_windows_come_from_host_stamps() -> None:
    scenario = _Scenario(frames=60, latency_us=20_000)
    matcher, decisions = scenario.run(drop_edges=set(range(60)), frame_latency_us=20_000, trigger_wait_s=0.5)
    assert matcher.counts.host_time_windows == 60
    assert all(d.flags == ef.FLAG_HOST_TIME_WINDOW for d in decisions)
    errors = [d.end_sensor_us - scenario.edges_us[d.key] for d in decisions]
    # Off by the stamp jitter (±1.5 ms) and the clock map's stamp delay (0.2 ms), no more.
    assert max(abs(e) for e in errors) < 2_000


@pytest.mark.parametrize("stall_delay_ms", [100, 250, 400, 1000])
@pytest.mark.parametrize("stall_start_s", [-0.1, 5.0])
@pytest.mark.parametrize("stalled", ["both drivers", "RGB driver"])
def test_a_driver_stall_costs_the_frames_it_touches_not_the_rest_of_the_stream(
    stall_start_s: float, stall_delay_ms: int, stalled: str
) -> None:
    # At the stream's start the clock map itself is learnt from the late stamps; mid-stream it
    # resets when the stall exceeds its jump threshold. Either way the matcher must relock.
    start_us = 7_000_000 + round(stall_start_s * 1e6)
    scenario = _Scenario(
        frames=600, stall=(start_us, stall_delay_ms), stall_packets=stalled == "both drivers"
    )
    matcher, decisions = scenario.run(match_tolerance_us=14_000)
    recovered_us = start_us + 2 * stall_delay_ms * 1000 + 1_500_000  # caught up, then 1.5 s
    after = [d for d in decisions if scenario.edges_us[d.key] > recovered_us]
    expected_after = int((scenario.edges_us > recovered_us).sum())
    assert len(after) == expected_after
    assert all(d.end_sensor_us == scenario.edges_us[d.key] and d.flags == 0 for d in after)
    counts = matcher.counts
    assert len(decisions) + counts.duplicate_frames == 600  # every frame kept or counted


def test_latency_longer_than_a_period_needs_the_lower_bound() -> None:
    scenario = _Scenario(latency_us=45_000)
    _, wrong = scenario.run()
    assert wrong[5].end_sensor_us == scenario.edges_us[6]  # without the bound: one frame late
    scenario = _Scenario(latency_us=45_000)
    _, right = scenario.run(frame_latency_min_us=35_000)
    assert [d.end_sensor_us for d in right] == scenario.edges_us.tolist()


# -- labels ---------------------------------------------------------------------------------------


def test_odometry_mean_interpolation_and_unknown() -> None:
    odom = WindowAverager(empty_rule=EMPTY_INTERPOLATE, max_gap_ns=100_000_000)
    for t_ms, v in [(0, 0.0), (20, 0.2), (40, 0.4), (60, 0.6), (200, 2.0)]:
        odom.add(t_ms * 1_000_000, v, -v)
    mean = odom.average(10_000_000, 40_000_000)
    assert mean.rule == "mean" and mean.samples == 2
    np.testing.assert_allclose(mean.value, [0.3, -0.3], rtol=1e-6)
    # (41, 59] ms holds no sample: interpolated at its midpoint 50 ms between 40 and 60 ms.
    inter = odom.average(41_000_000, 59_000_000)
    assert inter.rule == "interpolated" and inter.known
    np.testing.assert_allclose(inter.value, [0.5, -0.5], rtol=1e-6)
    # (61, 199] ms: the neighbours are 140 ms apart, more than the gap allowed.
    unknown = odom.average(61_000_000, 199_000_000)
    assert not unknown.known and np.isnan(unknown.value).all()
    assert odom.average(0, 20_000_000).samples == 1  # (start, end]: 0 ms is not in it
    assert not odom.add(60_000_000, 9.0, 9.0) and odom.out_of_order == 1
    # A window inverted on the host clock (end before start, after a clock-map restart online)
    # holds no sample: the empty-window rule at its end, 30 ms between 20 and 40 ms.
    inverted = odom.average(41_000_000, 30_000_000)
    assert inverted.rule == "interpolated" and inverted.samples == 0
    np.testing.assert_allclose(inverted.value, [0.3, -0.3], rtol=1e-6)


def test_commands_hold_the_latest_command_for_a_while() -> None:
    cmd = WindowAverager(empty_rule=EMPTY_HOLD, hold_ns=600_000_000)
    cmd.add(100_000_000, 0.3, 0.1)
    held = cmd.average(200_000_000, 233_000_000)
    assert held.rule == "held"
    np.testing.assert_allclose(held.value, [0.3, 0.1], rtol=1e-6)
    assert not cmd.average(800_000_000, 833_000_000).known
    assert not cmd.average(0, 50_000_000).known


# -- parameters -----------------------------------------------------------------------------------


def test_params_file_in_ros_shape_and_bad_values(tmp_path: Path) -> None:
    path = tmp_path / "sync.yaml"
    path.write_text("/**:\n  ros__parameters:\n    output_width: 160\n    trigger_edge: falling\n")
    params = load_params_file(path)
    assert (params.output_width, params.trigger_edge) == (160, "falling")
    path.write_text("/**:\n  ros__parameters:\n    output_widht: 160\n")
    with pytest.raises(SyncError, match=r"unknown sync parameter.*output_widht"):
        load_params_file(path)
    with pytest.raises(SyncError, match="window_mode = 'sometimes' must be one of"):
        SyncParams(window_mode="sometimes")
    with pytest.raises(SyncError, match="output_height = 0 must be positive"):
        SyncParams(output_height=0)
    assert "events_topic" not in SyncParams().output_params()

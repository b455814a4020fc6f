"""The synthetic world's cores: maps, optics, pixel models, base, expert, presets (no ROS, no bags)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from enavi_sim.config import (
    LIGHTINGS,
    MAX_EVENT_SIZE,
    EpisodeSpec,
    FaultSpec,
    RobotParams,
    SimError,
    WorldConfig,
    preset,
)
from enavi_sim.event_camera import EventCameraParams, EventSensor
from enavi_sim.expert import apply_deadzone
from enavi_sim.maps import MAP_NAMES, PATH_CLEARANCE_M, PATH_NAMES, get_map
from enavi_sim.person import SUBJECTS
from enavi_sim.rgb_camera import RgbCamera, RgbCameraParams
from enavi_sim.robot import Kobuki, WheelOdometry
from enavi_sim.world import World, make_rig_for

from enavi_sim.analysis import expert_correlations  # isort: skip


def _episode(**changes: object) -> EpisodeSpec:
    fields = {
        "name": "office_a-P2-S1-normal-000",
        "map": "office_a",
        "path": "P2",
        "subject": "S1",
        "lighting": "normal",
        "duration_s": 1.0,
        "seed": 5,
    }
    fields.update(changes)
    return EpisodeSpec(**fields)  # type: ignore[arg-type]


# --- maps and paths ----------------------------------------------------------------------------


@pytest.mark.parametrize("map_name", MAP_NAMES)
def test_every_path_keeps_its_clearance_from_walls_and_furniture(map_name: str) -> None:
    spec = get_map(map_name)
    for path_name in PATH_NAMES:
        path = spec.path(path_name)
        clearance = spec.clearance(path.xy)
        assert clearance.min() >= PATH_CLEARANCE_M, (
            f"{map_name} {path_name}: {clearance.min():.2f} m from an obstacle "
            f"at {path.xy[np.argmin(clearance)]}"
        )
        assert path.length_m >= 25.0, f"{map_name} {path_name} is only {path.length_m:.1f} m long"


@pytest.mark.parametrize("map_name", MAP_NAMES)
def test_p2_and_p3_turn_more_than_p1(map_name: str) -> None:
    spec = get_map(map_name)

    def turning_per_m(name: str) -> float:
        path = spec.path(name)
        return float(np.abs(np.diff(path.heading)).sum() / path.length_m)

    p1, p2, p3 = (turning_per_m(name) for name in PATH_NAMES)
    assert p2 > 1.2 * p1, f"{map_name}: P2 turns {p2:.3f} rad/m, P1 {p1:.3f}"
    assert p3 > 1.2 * p1, f"{map_name}: P3 turns {p3:.3f} rad/m, P1 {p1:.3f}"


def test_line_of_sight_is_blocked_by_walls_and_tall_furniture_only() -> None:
    office = get_map("office_a")
    assert office.line_of_sight((2.0, 2.0), (12.0, 2.0), 0.55, 1.0)  # along the open band
    assert not office.line_of_sight((2.0, 2.0), (8.0, 8.0), 0.55, 1.0)  # through the meeting room
    # the low cardboard box (0.6 m) at (0.5, 5.0) does not hide a torso at 1.0 m seen from 0.55 m
    assert office.line_of_sight((0.5, 3.0), (0.5, 7.0), 0.55, 1.0)


# --- optics ------------------------------------------------------------------------------------


def test_true_homography_maps_rgb_pixels_onto_event_pixels_and_is_not_the_identity() -> None:
    rig = make_rig_for(WorldConfig())
    rng = np.random.default_rng(1)
    # random directions in the event camera's frame (x right, y down, z forward)
    directions = np.column_stack([rng.uniform(-0.6, 0.6, 50), rng.uniform(-0.4, 0.4, 50), np.ones(50)])
    event_px = (rig.event.matrix @ directions.T).T
    event_px = event_px[:, :2] / event_px[:, 2:]
    rgb_px = (rig.rgb.matrix @ rig.rotation @ directions.T).T
    rgb_px = rgb_px[:, :2] / rgb_px[:, 2:]
    mapped = (rig.homography_rgb_to_event @ np.column_stack([rgb_px, np.ones(50)]).T).T
    mapped = mapped[:, :2] / mapped[:, 2:]
    assert np.abs(mapped - event_px).max() < 1e-6
    moved = np.abs(rgb_px - event_px).max()
    assert moved > 20.0, f"RGB and event pixels of the same direction differ by only {moved:.1f} px"


def test_rgb_frame_and_event_render_agree_through_the_homography() -> None:
    """The RGB frame warped into the event frame shows the scene where the event camera sees it."""
    import cv2

    config = dataclasses.replace(
        WorldConfig(), event_width=320, event_height=180, rgb_width=320, rgb_height=256
    )
    world = World(config, _episode(duration_s=0.2))
    world.step_period()
    out = world.step_period()
    assert out.frame is not None
    warped = cv2.warpPerspective(
        cv2.cvtColor(out.frame.image, cv2.COLOR_RGB2GRAY).astype(np.float32),
        world.rig.homography_rgb_to_event,
        (config.event_width, config.event_height),
    )
    luma = world._render_event(out.frame.exposure_start_s + 0.5 * world.clocks.trigger_high_s)[..., 0].T
    edges_rgb = cv2.Canny(np.clip(warped, 0, 255).astype(np.uint8), 40, 120) > 0
    edges_event = cv2.Canny(np.clip(255 * luma ** (1 / 2.2), 0, 255).astype(np.uint8), 40, 120) > 0
    near = cv2.dilate(edges_event.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    agreement = float((edges_rgb & near).sum() / max(edges_rgb.sum(), 1))
    assert agreement > 0.8, (
        f"only {agreement:.0%} of the warped RGB edges lie within 2 px of event-render edges"
    )


# --- event sensor ------------------------------------------------------------------------------


def _flat_image(width: int, height: int, value: float) -> np.ndarray:
    return np.full((width, height, 1), value, np.float32)


def test_static_scene_leaks_about_leak_rate_hz_and_nothing_else() -> None:
    params = EventCameraParams(shot_noise_dark_hz=0.0, leak_rate_hz=0.5)
    sensor = EventSensor(64, 48, params, 1.0, np.random.default_rng(0))
    image = _flat_image(64, 48, 0.5)
    sensor.reset(image, 0.0)
    for k in range(1, 201):
        sensor.feed(0.1 * k, image)
    events = sensor.take()
    rate = len(events) / (64 * 48 * 20.0)
    assert 0.45 < rate < 0.55, f"leak rate {rate:.3f} Hz per pixel, configured 0.5"
    assert np.all(events.p == 1), "leak events are ON events"


def test_brightness_step_gives_one_event_per_threshold_with_interpolated_times() -> None:
    params = EventCameraParams(
        shot_noise_dark_hz=0.0, leak_rate_hz=0.0, threshold_sigma=0.0, refractory_s=0.0
    )
    sensor = EventSensor(32, 32, params, 1.0, np.random.default_rng(0))
    sensor.reset(_flat_image(32, 32, 0.2), 0.0)
    # a ramp over one interval: log intensity rises by 3.5 thresholds (bright: no low-pass lag)
    sensor.feed(0.01, _flat_image(32, 32, 0.2 * math.exp(3.5 * 0.2)))
    events = sensor.take()
    per_pixel = len(events) / (32 * 32)
    # the references sit within half a threshold of the level: 3.5 thresholds cross 3 (rarely 4)
    assert 2.9 <= per_pixel <= 3.1, f"{per_pixel:.2f} ON events per pixel for a 3.5-threshold rise"
    assert events.dropped == 0
    assert np.all(events.p == 1)
    times = np.unique(np.round(events.t_s, 9))
    assert len(times) >= 4, "events of one interval must be spread over it, not stamped at its end"
    assert events.t_s.min() > 0.0
    assert events.t_s.max() <= 0.01 + 1e-12


def test_refractory_period_separates_events_of_one_pixel() -> None:
    params = EventCameraParams(shot_noise_dark_hz=0.0, leak_rate_hz=0.0, refractory_s=0.003)
    sensor = EventSensor(16, 16, params, 1.0, np.random.default_rng(0))
    sensor.reset(_flat_image(16, 16, 0.1), 0.0)
    sensor.feed(0.01, _flat_image(16, 16, 0.1 * math.exp(3.0)))  # 15 thresholds in 10 ms
    events = sensor.take()
    for pixel in range(16):
        mine = np.sort(events.t_s[(events.x == pixel) & (events.y == 3)])
        assert len(mine) <= 4, f"{len(mine)} events in 10 ms at a 3 ms refractory period"
        assert np.all(np.diff(mine) >= 0.003 - 1e-9)


def test_shot_noise_rises_in_the_dark() -> None:
    params = EventCameraParams(leak_rate_hz=0.0)
    rates = {}
    for lighting, illumination in (("normal", 1.0), ("low", WorldConfig().low_light_illumination)):
        sensor = EventSensor(100, 100, params, illumination, np.random.default_rng(2))
        image = _flat_image(100, 100, 0.5)
        sensor.reset(image, 0.0)
        for k in range(1, 51):
            sensor.feed(0.02 * k, image)
        rates[lighting] = len(sensor.take()) / (100 * 100 * 1.0)
    assert 1.0 <= rates["low"] <= 5.0, f"low-light noise {rates['low']:.2f} Hz per pixel"
    assert rates["normal"] < 0.1, f"normal-light noise {rates['normal']:.3f} Hz per pixel"


def test_photoreceptor_is_slower_in_the_dark() -> None:
    """The same contrast step gives its events later in low light (intensity-dependent low-pass)."""
    params = EventCameraParams(shot_noise_dark_hz=0.0, leak_rate_hz=0.0, threshold_sigma=0.0)
    first_half = {}
    for lighting, illumination in (("normal", 1.0), ("low", WorldConfig().low_light_illumination)):
        sensor = EventSensor(20, 20, params, illumination, np.random.default_rng(0))
        sensor.reset(_flat_image(20, 20, 0.2), 0.0)
        bright = _flat_image(20, 20, 0.2 * math.exp(1.0))
        for k in range(1, 11):
            sensor.feed(0.004 * k, bright)
        events = sensor.take()
        first_half[lighting] = float(np.mean(events.t_s < 0.008))
    assert first_half["normal"] > 0.9, (
        f"normal light: {first_half['normal']:.0%} of the step's events in 8 ms"
    )
    assert first_half["low"] < 0.75, f"low light: {first_half['low']:.0%} of the step's events in 8 ms"


# --- RGB camera --------------------------------------------------------------------------------


def test_low_light_rgb_frames_are_dark_noisy_and_at_full_gain() -> None:
    params = RgbCameraParams()
    canvas = np.full((40, 30, 3), 0.4, np.float32)
    canvas[10:20] = 0.05  # a dark stripe
    identity = np.eye(3)
    result = {}
    for lighting, illumination in (("normal", 1.0), ("low", WorldConfig().low_light_illumination)):
        camera = RgbCamera(
            30, 40, identity, params=params, illumination=illumination, rng=np.random.default_rng(3)
        )
        frame = camera.expose(canvas).astype(np.float64)
        stripe, rest = frame[:, 10:20], frame[:, 25:]
        result[lighting] = (abs(rest.mean() - stripe.mean()) / rest.std(), camera.gain_db, frame.mean())
    assert result["normal"][0] > 10, f"normal-light stripe contrast/noise {result['normal'][0]:.1f}"
    assert result["low"][0] < 5, f"low-light stripe contrast/noise {result['low'][0]:.1f}"
    assert result["low"][1] == params.max_gain_db
    assert result["low"][2] < 0.5 * result["normal"][2]


# --- base and odometry -------------------------------------------------------------------------


def test_base_respects_its_limits_and_stops_without_commands() -> None:
    params = RobotParams()
    base = Kobuki(params, get_map("office_a"), x_m=2.0, y_m=1.9, yaw_rad=0.0, rng=np.random.default_rng(0))
    dt = 0.005
    speeds = []
    for k in range(200):  # 1 s of full commands
        if k % 4 == 0:
            base.command(k * dt, 5.0, 0.0)
        speeds.append(base.step(k * dt, dt, None).v_mps)
    accelerations = np.diff(speeds) / dt
    assert max(speeds) <= params.max_linear_mps + 1e-9
    assert accelerations.max() <= params.accel_linear_mps2 * 1.05
    for k in range(200, 600):  # no commands for 2 s: the base halts after cmd_timeout_s
        base.step(k * dt, dt, None)
    assert base.state.v_mps == pytest.approx(0.0, abs=1e-3)


def test_driving_into_a_wall_counts_one_collision_and_stays_outside() -> None:
    office = get_map("office_a")
    base = Kobuki(RobotParams(), office, x_m=2.0, y_m=1.9, yaw_rad=-math.pi / 2, rng=np.random.default_rng(0))
    dt = 0.005
    for k in range(800):
        if k % 4 == 0:
            base.command(k * dt, 0.5, 0.0)
        base.step(k * dt, dt, None)
    assert base.collisions == 1
    clearance = float(office.clearance(np.array([[base.state.x_m, base.state.y_m]]))[0])
    assert clearance >= RobotParams().radius_m - 1e-6


def test_wheel_odometry_tracks_the_executed_twist_at_its_rate() -> None:
    params = RobotParams()
    base = Kobuki(params, get_map("office_a"), x_m=2.0, y_m=1.9, yaw_rad=0.0, rng=np.random.default_rng(0))
    odometry = WheelOdometry(params)
    dt = 0.005
    samples = []
    for k in range(400):
        if k % 4 == 0:
            base.command(k * dt, 0.3, 0.4)
        base.step(k * dt, dt, None)
        if k % 4 == 0:
            samples.append((odometry.sample(k * dt, base.state), base.state))
    steady = samples[50:]
    v_error = np.array([s.v_mps - t.v_mps for s, t in steady])
    w_error = np.array([s.omega_rps - t.omega_rps for s, t in steady])
    assert abs(v_error.mean()) < 0.01 and v_error.std() < 0.02, (
        f"v error {v_error.mean():.4f} ± {v_error.std():.4f}"
    )
    assert abs(w_error.mean()) < 0.05 and w_error.std() < 0.1, (
        f"omega error {w_error.mean():.4f} ± {w_error.std():.4f}"
    )
    assert v_error.std() > 0, "odometry must not be the truth"


# --- expert ------------------------------------------------------------------------------------


def test_joystick_deadzone_reads_zero_then_rescales_to_full() -> None:
    assert apply_deadzone(0.04, 0.05) == 0.0
    assert apply_deadzone(-0.04, 0.05) == 0.0
    assert apply_deadzone(1.0, 0.05) == pytest.approx(1.0)
    assert apply_deadzone(-0.525, 0.05) == pytest.approx(-0.5)


def _follow(world: World) -> tuple[dict[str, float], np.ndarray, bool]:
    """Run ``world`` with its expert; the command/person correlations, the commands, Joy consistency."""
    frames, commands, joy_consistent = [], [], True
    expert = world.config.expert
    while not world.done:
        out = world.step_period()
        for stamp_s, command in out.joy:
            commands.append((world.clocks.host_ns(stamp_s), command.v_mps, command.omega_rps))
            joy_consistent &= math.isclose(
                command.v_mps, command.axes[expert.axis_linear] * expert.scale_linear_mps
            )
            joy_consistent &= math.isclose(
                command.omega_rps, command.axes[expert.axis_angular] * expert.scale_angular_rps
            )
        if out.frame is not None:
            truth = out.frame.truth
            frames.append(
                (
                    world.clocks.host_ns(out.frame.stamp_s),
                    truth.person_bearing_rad,
                    truth.person_distance_m,
                    truth.person_visible,
                )
            )
    table = np.array(frames)
    command_table = np.array(commands, float)
    result = expert_correlations(
        table[:, 0].astype(np.int64), table[:, 1], table[:, 2], table[:, 3].astype(bool), command_table
    )
    return result, command_table, joy_consistent


@pytest.mark.parametrize(("path", "subject"), [("P2", "S1"), ("P3", "S2")])
def test_expert_turns_with_the_bearing_and_drives_with_the_distance(path: str, subject: str) -> None:
    """Over 40 s of following, commands are explained by where the person is (physics only)."""
    world = World(WorldConfig(), _episode(path=path, subject=subject, duration_s=40.0), sensors=False)
    result, _, joy_consistent = _follow(world)
    assert joy_consistent, "every Twist must equal its Joy axes times the teleop scales"
    assert result["angular_vs_bearing"] > 0.8, (
        f"angular command vs bearing: r = {result['angular_vs_bearing']:.3f}"
    )
    assert result["linear_vs_distance"] > 0.7, (
        f"linear command vs distance: r = {result['linear_vs_distance']:.3f}"
    )
    summary = world.metrics.summary()
    assert summary["person_in_view_fraction"] > 0.95, (
        f"the expert kept the person in view {summary['person_in_view_fraction']:.0%}"
    )
    assert summary["collisions"] == 0


def test_short_p1_episodes_spread_along_the_path_teach_turning() -> None:
    """8 s episodes at P1's start see its first straight only; spread along it, some see its turns.

    P1 is the simple path (long straights), so only some of the spread episodes turn; in those the
    expert's angular command follows the person's bearing, which is what a policy can learn.
    """
    turning: dict[str, list[float]] = {}
    for starts in ("origin", "spread"):
        specs = preset(
            "demo",
            maps=["office_a"],
            paths=["P1"],
            episodes=6,
            duration_s=8.0,
            calibration_episodes=0,
            starts=starts,
        )
        turning[starts] = []
        for spec in specs:
            world = World(WorldConfig(), spec, sensors=False)
            start_m = world.walker.state.s_m
            result, table, _ = _follow(world)
            assert world.walker.state.s_m - start_m > 3.0, "every episode leaves the person path to walk"
            assert world.metrics.summary()["collisions"] == 0
            if table[:, 2].std() > 0.05:  # rad/s: the expert turned (joystick jitter alone: ~0.015)
                turning[starts].append(result["angular_vs_bearing"])
    assert turning["origin"] == []
    assert len(turning["spread"]) >= 2, turning
    assert min(turning["spread"]) > 0.75, turning
    assert [s.start_fraction for s in preset("demo", episodes=3, calibration_episodes=0)] == [0.0] * 3


# --- presets and bad input ---------------------------------------------------------------------


def test_study_preset_covers_maps_paths_subjects_and_lights() -> None:
    specs = [s for s in preset("study") if not s.calibration]
    combos = {(s.map, s.path, s.subject, s.lighting) for s in specs}
    assert len(combos) >= 3 * 3 * 2 * 2
    assert {s.map for s in specs} == set(MAP_NAMES)
    assert {s.lighting for s in specs} == set(LIGHTINGS)
    assert {s.subject for s in specs} == set(SUBJECTS)
    assert len({s.seed for s in preset("study")}) == len(preset("study")), "every episode has its own seed"


def test_explicit_choices_replace_the_presets_own() -> None:
    specs = preset(
        "demo", maps=["lab_b"], lightings=["low"], episodes=4, duration_s=5.0, calibration_episodes=0
    )
    assert [(s.map, s.lighting, s.duration_s) for s in specs] == [("lab_b", "low", 5.0)] * 4
    faulty = preset("smoke", faults=FaultSpec(trigger_line=False), calibration_episodes=0)
    assert all(not s.faults.trigger_line for s in faulty)


@pytest.mark.parametrize(
    ("call", "reason"),
    [
        (lambda: preset("huge"), "unknown preset 'huge'"),
        (lambda: preset("smoke", maps=["mars"]), "unknown map 'mars'"),
        (lambda: preset("smoke", paths=["P9"]), "unknown path 'P9'"),
        (lambda: WorldConfig(event_width=MAX_EVENT_SIZE[0] + 1), "event sensor 1281x360 is impossible"),
        (lambda: WorldConfig(rgb_width=0), "RGB camera 0x320 is impossible"),
        (lambda: _episode(duration_s=0.0), "duration_s must be in"),
        (lambda: FaultSpec(dropped_packet_fraction=0.9), "dropped_packet_fraction must be in"),
    ],
)
def test_impossible_requests_are_refused_with_the_reason(call: object, reason: str) -> None:
    with pytest.raises(SimError, match=reason.replace("(", r"\(").replace(")", r"\)")):
        call()  # type: ignore[operator]


# --- following metrics (the closed loop's judge) -----------------------------------------------


def test_following_metrics_count_time_in_view_distance_error_losses_and_travel() -> None:
    from enavi_sim.world import LOSS_AFTER_S, FollowingMetrics

    metrics = FollowingMetrics(target_distance_m=1.7)
    dt = 0.05
    x = 0.0
    script = [(2.0, True, 2.0), (1.5, False, 5.0), (1.0, True, 1.7), (0.5, False, 5.0), (1.0, True, 1.4)]
    for seconds, visible, distance in script:
        for _ in range(round(seconds / dt)):
            x += 0.02
            metrics.update(dt, visible, distance, (x, 0.0))
    summary = metrics.summary()
    assert LOSS_AFTER_S == 1.0
    assert summary["elapsed_s"] == pytest.approx(6.0)
    assert summary["person_in_view_fraction"] == pytest.approx(4.0 / 6.0)
    assert summary["losses"] == 1, "1.5 s out of view is a loss, 0.5 s is not"
    assert summary["mean_distance_m"] == pytest.approx((2 * 2.0 + 1 * 1.7 + 1 * 1.4) / 4)
    assert summary["mean_distance_error_m"] == pytest.approx((2 * 0.3 + 0 + 1 * 0.3) / 4)
    steps = sum(round(seconds / dt) for seconds, _, _ in script)
    assert summary["travelled_m"] == pytest.approx(0.02 * (steps - 1), rel=1e-6), "from the first update on"


def test_a_robot_nobody_drives_loses_the_person_and_its_metrics_say_so() -> None:
    world = World(WorldConfig(), _episode(path="P2", duration_s=30.0), external_driver=True, sensors=False)
    while not world.done:
        world.step_period()
    summary = world.metrics.summary()
    assert summary["travelled_m"] < 0.01, f"the idle base drove {summary['travelled_m']:.3f} m"
    assert summary["losses"] >= 1, f"{summary['losses']} losses while the person walked away"
    assert summary["person_in_view_fraction"] < 0.9, (
        f"person in view {summary['person_in_view_fraction']:.0%} of the time from a standing robot"
    )
    assert summary["mean_distance_error_m"] > 1.0, (
        f"distance error {summary['mean_distance_error_m']:.2f} m with nobody following"
    )
    assert summary["path_progress_fraction"] > 0.3
    assert summary["collisions"] == 0

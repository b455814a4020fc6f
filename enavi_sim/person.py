"""The walking person: two subjects that differ in clothing, height and gait, and their motion.

A subject is drawn as upright primitives the renderer knows: two legs with shoes, a torso, two
arms, a neck (vertical cylinders) and a head (a sphere). The gait moves them: legs swing fore and
aft in antiphase and the swinging foot lifts, arms swing against the legs, the body bobs twice per
gait cycle and sways once. From behind (the eNavi protocol asks the subject to keep their back to
the robot) this gives the moving silhouette edges an event camera responds to.

Motion along a path (:class:`Walker`): walking speed varies between episodes (a per-episode
factor), within an episode (a slow Ornstein-Uhlenbeck wander and occasional pauses), slows in
turns, and reacts to the follower as an instructed subject would: the person waits when the
robot falls more than ``wait_distance_m`` behind (at most ``patience_s`` at a time) and walks on
once it has closed up. Speed changes are limited to ``max_accel_mps2``; the body turns smoothly
towards the path's heading and wanders a little to the side of it.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import numpy.typing as npt

from enavi_sim.render import PRISM_CYLINDER, PRISM_FIELDS, SPHERE_FIELDS
from enavi_sim.textures import TextureAtlas

__all__ = ["SUBJECTS", "PersonState", "Subject", "Walker", "body_primitives"]

FloatArray = npt.NDArray[np.float64]


@dataclasses.dataclass(frozen=True)
class Subject:
    """How one subject looks and walks.

    Attributes:
        name: ``S1`` or ``S2``.
        height_m: standing height.
        torso_radius_m: half the shoulder width.
        speed_mps: preferred walking speed.
        step_length_m: length of one step (half a gait cycle).
        arm_swing_m: fore-aft amplitude of the hands.
        bob_m: vertical amplitude of the body per step.
        sway_m: lateral amplitude of the body per gait cycle.
        top_texture: shirt or jacket.
        bottom_texture: trousers.
        hair_texture: the back of the head.
    """

    name: str
    height_m: float
    torso_radius_m: float
    speed_mps: float
    step_length_m: float
    arm_swing_m: float
    bob_m: float
    sway_m: float
    top_texture: str
    bottom_texture: str
    hair_texture: str


SUBJECTS: dict[str, Subject] = {
    "S1": Subject("S1", 1.80, 0.18, 0.75, 0.72, 0.10, 0.020, 0.020, "s1_jacket", "s1_jeans", "s1_hair"),
    "S2": Subject("S2", 1.64, 0.155, 0.68, 0.62, 0.16, 0.028, 0.030, "s2_shirt", "s2_trousers", "s2_hair"),
}
"""The two subjects: S1 tall in dark clothes with a long stride; S2 shorter, in a light striped
shirt, with a quicker step and more arm swing."""


@dataclasses.dataclass(frozen=True)
class PersonState:
    """Where the person is and how their gait stands at one instant.

    Attributes:
        x_m: body centre x in the map frame.
        y_m: body centre y.
        heading_rad: the direction the body faces.
        speed_mps: current walking speed.
        phase_rad: gait phase (one cycle = two steps).
        amplitude: gait amplitude in [0, 1] (0 standing, 1 walking at full stride).
        s_m: arc length along the path reached so far.
    """

    x_m: float
    y_m: float
    heading_rad: float
    speed_mps: float
    phase_rad: float
    amplitude: float
    s_m: float

    def interpolate(self, other: PersonState, fraction: float) -> PersonState:
        """The state a ``fraction`` of the way from this one to ``other`` (linear)."""
        f = fraction
        return PersonState(
            x_m=self.x_m + f * (other.x_m - self.x_m),
            y_m=self.y_m + f * (other.y_m - self.y_m),
            heading_rad=self.heading_rad + f * (other.heading_rad - self.heading_rad),
            speed_mps=self.speed_mps + f * (other.speed_mps - self.speed_mps),
            phase_rad=self.phase_rad + f * (other.phase_rad - self.phase_rad),
            amplitude=self.amplitude + f * (other.amplitude - self.amplitude),
            s_m=self.s_m + f * (other.s_m - self.s_m),
        )


def body_primitives(
    state: PersonState, subject: Subject, atlas: TextureAtlas
) -> tuple[FloatArray, FloatArray]:
    """The subject's body at ``state`` as renderer primitives.

    Returns:
        ``(prisms, spheres)``: (9, PRISM_FIELDS) cylinders (legs, shoes, torso, arms, neck) and
        (1, SPHERE_FIELDS) for the head, textures indexed in ``atlas``.
    """
    h = subject.height_m
    c, s = math.cos(state.heading_rad), math.sin(state.heading_rad)
    amp = state.amplitude
    bob = subject.bob_m * amp * math.cos(2.0 * state.phase_rad)
    sway = subject.sway_m * amp * math.sin(state.phase_rad)
    hip_z = 0.47 * h + bob
    shoulder_z = 0.82 * h + bob
    top = atlas.index(subject.top_texture)
    bottom = atlas.index(subject.bottom_texture)
    shoes = atlas.index("shoes")
    skin = atlas.index("skin")
    hair = atlas.index(subject.hair_texture)

    def place(forward_m: float, left_m: float) -> tuple[float, float]:
        left_m += sway
        return state.x_m + c * forward_m - s * left_m, state.y_m + s * forward_m + c * left_m

    rows: list[tuple[float, ...]] = []

    def cylinder(xy: tuple[float, float], radius: float, z0: float, z1: float, side: int, cap: int) -> None:
        rows.append(
            (PRISM_CYLINDER, xy[0], xy[1], radius, radius, 1.0, 0.0, z0, z1, side, cap, state.heading_rad)
        )

    for side_sign, phase_offset in ((1.0, 0.0), (-1.0, math.pi)):
        leg_phase = state.phase_rad + phase_offset
        fore = 0.5 * subject.step_length_m * amp * math.sin(leg_phase)
        lift = 0.09 * amp * max(0.0, math.cos(leg_phase))
        foot_xy = place(fore, side_sign * 0.095)
        cylinder(foot_xy, 0.072, lift, hip_z, bottom, bottom)
        cylinder(place(fore + 0.03, side_sign * 0.095), 0.062, lift, lift + 0.085, shoes, shoes)
        hand_fore = -subject.arm_swing_m * amp * math.sin(leg_phase)
        hand_xy = place(0.5 * hand_fore, side_sign * (subject.torso_radius_m + 0.055))
        cylinder(hand_xy, 0.045, 0.44 * h + bob, shoulder_z - 0.03, top, skin)
    cylinder(place(0.0, 0.0), subject.torso_radius_m, hip_z - 0.02, shoulder_z, top, top)
    cylinder(place(0.0, 0.0), 0.055, shoulder_z, 0.875 * h + bob, skin, skin)
    prisms = np.asarray(rows, dtype=np.float64).reshape(-1, PRISM_FIELDS)
    head_xy = place(0.0, 0.0)
    spheres = np.array([[head_xy[0], head_xy[1], 0.93 * h + bob, 0.105, hair, state.heading_rad]], np.float64)
    return prisms, spheres.reshape(-1, SPHERE_FIELDS)


class Walker:
    """Moves a subject along a path, step by step.

    Args:
        path: the route (``Path2D``: ``at(s)``, ``curvature_at(s)``, ``length_m``).
        subject: who walks.
        rng: the episode's random generator (seeded).
        start_s_m: arc length where the person starts.
        speed_factor: this episode's walking-speed factor (between-episode variation).
        wait_distance_m: the person stops when the follower is farther than this.
        resume_distance_m: and walks on once it is closer than this.
        patience_s: the longest single wait before walking on anyway.
        max_accel_mps2: limit on speed changes.
    """

    def __init__(
        self,
        path: object,
        subject: Subject,
        rng: np.random.Generator,
        *,
        start_s_m: float,
        speed_factor: float,
        wait_distance_m: float = 3.0,
        resume_distance_m: float = 2.2,
        patience_s: float = 6.0,
        max_accel_mps2: float = 0.8,
    ) -> None:
        self._path = path
        self.subject = subject
        self._rng = rng
        self._speed_factor = speed_factor
        self._wait_distance_m = wait_distance_m
        self._resume_distance_m = resume_distance_m
        self._patience_s = patience_s
        self._max_accel = max_accel_mps2
        self._wander = 0.0
        self._lateral = 0.0
        self._pause_left_s = 0.0
        self._waiting_s = 0.0
        self._waiting = False
        x, y, heading = path.at(start_s_m)  # type: ignore[attr-defined]
        self.state = PersonState(x, y, heading, 0.0, 0.0, 0.0, start_s_m)
        self.finished = False

    def step(self, dt_s: float, follower_xy: tuple[float, float]) -> PersonState:
        """Advance by ``dt_s`` seconds; ``follower_xy`` is the robot's position (for waiting)."""
        st = self.state
        rng = self._rng
        # slow wander of the preferred speed (OU, time constant 3 s) and of the lateral offset
        self._wander += (-self._wander / 3.0) * dt_s + 0.25 * math.sqrt(dt_s) * rng.standard_normal()
        self._lateral += (-self._lateral / 4.0) * dt_s + 0.05 * math.sqrt(dt_s) * rng.standard_normal()
        if self._pause_left_s > 0.0:
            self._pause_left_s -= dt_s
        elif rng.random() < dt_s / 18.0:
            self._pause_left_s = float(rng.uniform(0.4, 1.4))
        distance = math.hypot(st.x_m - follower_xy[0], st.y_m - follower_xy[1])
        if self._waiting:
            self._waiting_s += dt_s
            if distance < self._resume_distance_m or self._waiting_s > self._patience_s:
                self._waiting = False
        elif distance > self._wait_distance_m and self._waiting_s <= self._patience_s:
            self._waiting = True
        if distance < self._resume_distance_m:
            self._waiting_s = 0.0
        curvature = self._path.curvature_at(st.s_m)  # type: ignore[attr-defined]
        target = self.subject.speed_mps * self._speed_factor * (1.0 + 0.18 * self._wander)
        target /= 1.0 + 0.6 * curvature
        if self._pause_left_s > 0.0 or self._waiting or self.finished:
            target = 0.0
        target = max(target, 0.0)
        dv = max(-self._max_accel * dt_s, min(self._max_accel * dt_s, target - st.speed_mps))
        speed = st.speed_mps + dv
        s_m = st.s_m + speed * dt_s
        length = self._path.length_m  # type: ignore[attr-defined]
        if s_m >= length - 0.05:
            s_m = length - 0.05
            self.finished = True
        x, y, path_heading = self._path.at(s_m)  # type: ignore[attr-defined]
        normal_x, normal_y = -math.sin(path_heading), math.cos(path_heading)
        x += normal_x * self._lateral
        y += normal_y * self._lateral
        # the body turns towards the path heading with a 0.3 s time constant
        heading = st.heading_rad + (path_heading - st.heading_rad) * min(1.0, dt_s / 0.3)
        phase = st.phase_rad + 2.0 * math.pi * speed / (2.0 * self.subject.step_length_m) * dt_s
        amplitude = min(1.0, speed / 0.45)
        self.state = PersonState(x, y, heading, speed, phase, amplitude, s_m)
        return self.state

"""Scenarios: the physical situations of the paper's experiments, added to the virtual arm.

A scenario file (``configs/scenarios/NAME.yaml``) names a load at the tip (a weight on a string, a bottle
with sloshing water), optionally a swaying post under the arm and a hand that can grab the tip, and a
schedule (grab, impose a motion, release, shorten the string, hold the post). The controller is always the
config's, starting from C = 0: a scenario never sets kappa, tau or a period that would encode the answer.
A scenario names its ``control``, the same run without the thing under test (no weight, damped water, no
hold), so that every claim is measured against it.

Everything here is physics and happens inside ``VirtualArm.advance``, as a function of simulated time, so
a lockstep run with a seed reproduces bit for bit. The models and their numbers: docs/experiments.md.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal, Union

import mujoco
import numpy as np
from pydantic import BeforeValidator, Field, ValidationError, model_validator

from myod.config import ConfigModel
from myod.shipped import SHIPPED

SCENARIO_DIR = SHIPPED / "scenarios"
GRAVITY = 9.81
SLOSH_XI = 1.841  # first root of J1': the first sloshing mode of an upright cylinder
NO_CONTACT = {"contype": 0, "conaffinity": 0}  # loads pass through the arm (and the water through its bottle)


_Model = ConfigModel  # strict, like every config section


def _list_to_tuple(value: object) -> object:
    """YAML has lists, not tuples; strict validation takes a tuple only."""
    return tuple(value) if isinstance(value, list) else value


class Pendulum(_Model):
    """A weight on a string hung from the tip: a free body held by a length-limited tendon (taut, cheap).
    The weight is a sphere of ``WEIGHT_RADIUS_M``; the string is knotted at its top."""

    WEIGHT_RADIUS_M: ClassVar[float] = 0.03

    type: Literal["pendulum"]
    mass_kg: float = Field(default=0.3, gt=0, le=2.0)
    length_m: float = Field(default=0.35, gt=0.02, le=1.0, description="string length at the start")

    def frequency_hz(self, length_m: float | None = None) -> float:
        """The small-swing frequency with a string of ``length_m`` (default: the start's), as the model
        builds it: pivot to the weight's centre is the string plus the weight's radius, and the sphere
        turns with the string (a physical pendulum, I = m d^2 + 2/5 m r^2). From the string alone the
        35 cm pendulum would be 0.843 Hz; it swings at 0.808 (tests/test_scenarios.py runs it)."""
        d = (self.length_m if length_m is None else length_m) + self.WEIGHT_RADIUS_M
        return math.sqrt(GRAVITY * d / (d * d + 0.4 * self.WEIGHT_RADIUS_M ** 2)) / (2 * math.pi)


class Bottle(_Model):
    """A cylindrical bottle rigidly held at the tip, its water as a fixed part plus one slosh mass on two
    slide joints with k = m_s w^2 (the first sloshing mode of a cylinder of liquid)."""

    type: Literal["bottle"]
    orientation: Literal["horizontal", "vertical"]
    fill: float = Field(default=0.25, gt=0, lt=1, description="fraction of the bottle filled with water")
    radius_m: float = Field(default=0.035, gt=0, description="a 0.75 l bottle: 3.5 cm radius, 20 cm long")
    length_m: float = Field(default=0.2, gt=0)
    empty_mass_kg: float = Field(default=0.04, gt=0)
    damping_ratio: float = Field(default=0.05, ge=0, le=1, description="of the slosh mode")

    def water_kg(self) -> float:
        return 1000.0 * math.pi * self.radius_m**2 * self.length_m * self.fill

    def slosh(self) -> tuple[float, list[tuple[str, float]]]:
        """The slosh mass (kg) and the angular frequency (rad/s) of the first mode along each of the
        bottle's two sloshing directions (x: along a lying bottle's length; y: across).

        Upright cylinder (radius R, depth h): w^2 = (g xi/R) tanh(xi h/R), m_s/m = 0.4547 (R/h) tanh(xi h/R).
        Lying bottle, along its length L (a tank of depth h = fill * 2R): w^2 = (pi g/L) tanh(pi h/L),
        m_s/m = 8 L/(pi^3 h) tanh(pi h/L); across it the upright frequency with the same R and h. One mass
        serves both directions (a simplification: the across mode's own mass would be smaller).
        """
        m, R = self.water_kg(), self.radius_m

        def upright(h: float) -> tuple[float, float]:
            t = math.tanh(SLOSH_XI * h / R)
            share = 2.0 / (SLOSH_XI * (SLOSH_XI**2 - 1)) * R / h * t
            return min(0.95, share) * m, math.sqrt(GRAVITY * SLOSH_XI / R * t)

        if self.orientation == "vertical":
            mass, w = upright(self.fill * self.length_m)
            return mass, [("x", w), ("y", w)]
        h, L = self.fill * 2 * R, self.length_m
        t = math.tanh(math.pi * h / L)
        mass = min(0.95, 8 * L / (math.pi**3 * h) * t) * m
        return mass, [("x", math.sqrt(math.pi * GRAVITY / L * t)), ("y", upright(h)[1])]

    def slosh_frequency_hz(self) -> float:
        """The lowest sloshing frequency, the one shaking can resonate with."""
        return min(w for _, w in self.slosh()[1]) / (2 * math.pi)


class Post(_Model):
    """The arm's base on two hinges at the floor with torsional springs: the whole arm can sway."""

    height_m: float = Field(default=1.2, gt=0, description="hinges this far below the shoulder")
    stiffness_n_m_rad: float = Field(default=450.0, gt=0)
    damping_n_m_s_rad: float = Field(default=2.0, ge=0)
    held_damping_n_m_s_rad: float = Field(default=500.0, gt=0, description="a hand holding the post")


class Hand(_Model):
    """A mocap body softly welded to the arm's hand while it holds it."""

    timeconst_s: float = Field(default=0.05, gt=0, description="softness of the weld (solref time constant)")
    torquescale: float = Field(default=0.2, ge=0, description="how much the hand also holds orientation")


class _Timed(_Model):
    at: float = Field(ge=0, description="seconds of simulated time")


class Grab(_Timed):
    action: Literal["grab"]


class Release(_Timed):
    action: Literal["release"]


class Impose(_Timed):
    """While holding: move the hand back and forth (sine) about where it grabbed."""

    action: Literal["impose"]
    until: float
    amplitude_m: float = Field(default=0.06, gt=0, le=0.3)
    frequency_hz: float = Field(default=0.6, gt=0, le=5)
    axis: Annotated[tuple[float, float, float], BeforeValidator(_list_to_tuple)] = (1.0, 0.0, 0.0)

    @model_validator(mode="after")
    def _check(self) -> "Impose":
        if self.until <= self.at:
            raise ValueError("until must be after at")
        if not any(self.axis):
            raise ValueError("axis must not be zero")
        return self


class StringLength(_Timed):
    action: Literal["string_length"]
    length_m: float = Field(gt=0.02, le=1.0)
    ramp_s: float = Field(default=1.0, ge=0)


class HoldPost(_Timed):
    action: Literal["hold_post"]
    until: float | None = Field(default=None, description="seconds of simulated time; none: to the end")


Action = Annotated[Union[Grab, Release, Impose, StringLength, HoldPost], Field(discriminator="action")]


class ScenarioPhysics(_Model):
    """What a scenario adds to the virtual arm (``backend.options.scenario``)."""

    name: str
    load: Annotated[Union[Pendulum, Bottle], Field(discriminator="type")] | None = None
    post: Post | None = None
    hand: Hand | None = None
    schedule: list[Action] = Field(default_factory=list)

    @model_validator(mode="after")
    def _consistent(self) -> "ScenarioPhysics":
        kinds = {a.action for a in self.schedule}
        if kinds & {"grab", "release", "impose"} and self.hand is None:
            self.hand = Hand()
        if "string_length" in kinds and not isinstance(self.load, Pendulum):
            raise ValueError("schedule: string_length needs a pendulum load")
        if "hold_post" in kinds and self.post is None:
            raise ValueError("schedule: hold_post needs a post")
        return self


# -- building the model ----------------------------------------------------------------------------
def add_to_spec(spec: mujoco.MjSpec, physics: ScenarioPhysics) -> None:
    """Add the scenario's bodies, joints, tendon and weld to the arm's spec (before compiling)."""
    load = physics.load
    if isinstance(load, Pendulum):
        tip_z = _tip_height(spec)
        # Hung with the string taut: its knot a string's length below the tip.
        weight = spec.worldbody.add_body(name="scenario/weight", pos=[0, 0, tip_z - load.length_m - load.WEIGHT_RADIUS_M])
        weight.add_freejoint(name="scenario/weight")
        weight.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[load.WEIGHT_RADIUS_M, 0, 0], mass=load.mass_kg,
                        rgba=[0.2, 0.4, 0.9, 1], **NO_CONTACT)
        weight.add_site(name="scenario/weight_knot", pos=[0, 0, load.WEIGHT_RADIUS_M])
        string = spec.add_tendon(name="scenario/string", limited=True, range=[0, load.length_m],
                                 width=0.002, rgba=[0.9, 0.9, 0.9, 1], solref_limit=[0.005, 1])
        string.wrap_site("tip")
        string.wrap_site("scenario/weight_knot")
    elif isinstance(load, Bottle):
        # The bottle's axis: lying along x (the arm's front), or upright below the hand.
        horizontal = load.orientation == "horizontal"
        quat = [math.cos(math.pi / 4), 0, math.sin(math.pi / 4), 0] if horizontal else [1, 0, 0, 0]
        centre = [0, 0, -0.04 - (load.radius_m if horizontal else load.length_m / 2)]
        bottle = spec.body("hand").add_body(name="scenario/bottle", pos=centre, quat=quat)
        slosh_kg, modes = load.slosh()
        bottle.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[load.radius_m, load.length_m / 2, 0],
                        **NO_CONTACT, rgba=[0.6, 0.8, 0.9, 0.4], mass=load.empty_mass_kg + load.water_kg() - slosh_kg)
        water = bottle.add_body(name="scenario/slosh")
        water.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.012, 0, 0], mass=slosh_kg, rgba=[0.1, 0.3, 0.9, 1],
                       **NO_CONTACT)
        travel = 0.8 * (load.length_m / 2 if horizontal else load.radius_m)
        for axis_name, w in modes:
            # In the bottle's frame its own axis is z: a lying bottle's "along" direction.
            axis = {"x": [0, 0, 1] if horizontal else [1, 0, 0], "y": [0, 1, 0]}[axis_name]
            water.add_joint(name=f"scenario/slosh_{axis_name}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis,
                            stiffness=[slosh_kg * w * w, 0, 0], damping=[2 * load.damping_ratio * slosh_kg * w],
                            range=[-travel, travel], limited=True)
    if physics.post is not None:
        post = physics.post
        scapula = spec.body("scapula")
        for name, axis in (("scenario/post_x", [1, 0, 0]), ("scenario/post_y", [0, 1, 0])):
            scapula.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_HINGE, axis=axis, pos=[0, 0, -post.height_m],
                              stiffness=[post.stiffness_n_m_rad, 0, 0], damping=[post.damping_n_m_s_rad])
    if physics.hand is not None:
        spec.worldbody.add_body(name="scenario/hand", mocap=True)
        weld = spec.add_equality(name="scenario/grip", type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY,
                                 name1="hand", name2="scenario/hand", active=False,
                                 solref=[physics.hand.timeconst_s, 1.0])
        weld.data[:11] = [0, 0, 0, 0, 0, 0, 1, 0, 0, 0, physics.hand.torquescale]


def _tip_height(spec: mujoco.MjSpec) -> float:
    model = spec.copy().compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return float(data.site("tip").xpos[2])


# -- running the schedule --------------------------------------------------------------------------
class ScenarioRuntime:
    """Carries out the schedule at each physics advance and reports the scenario's ground truth."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, physics: ScenarioPhysics) -> None:
        self.model, self.data, self.physics = model, data, physics
        self.load = physics.load
        self._weight = model.body("scenario/weight").id if isinstance(self.load, Pendulum) else None
        self._string = model.tendon("scenario/string").id if isinstance(self.load, Pendulum) else None
        self._bottle = model.body("scenario/bottle").id if isinstance(self.load, Bottle) else None
        self._slosh = ([model.joint(f"scenario/slosh_{a}").qposadr[0] for a in ("x", "y")]
                       if isinstance(self.load, Bottle) else [])
        self._post_dofs = ([model.joint(n).dofadr[0] for n in ("scenario/post_x", "scenario/post_y")]
                           if physics.post is not None else [])
        self._grip = model.equality("scenario/grip").id if physics.hand is not None else None
        self._hand_body = model.body("hand").id
        self._mocap = model.body_mocapid[model.body("scenario/hand").id] if physics.hand is not None else None
        self._done: set[int] = set()
        self.hand_origin: np.ndarray | None = None

    def reset(self) -> None:
        self._done.clear()
        self.hand_origin = None
        self.before_advance(0.0)

    @property
    def holding(self) -> bool:
        return self._holding(self.data)

    def _holding(self, data: mujoco.MjData) -> bool:
        return self._grip is not None and bool(data.eq_active[self._grip])

    def before_advance(self, t: float) -> None:
        d = self.data
        for i, action in enumerate(self.physics.schedule):
            if isinstance(action, Grab) and t >= action.at and i not in self._done:
                self._done.add(i)
                d.mocap_pos[self._mocap] = d.xpos[self._hand_body]
                d.mocap_quat[self._mocap] = d.xquat[self._hand_body]
                self.hand_origin = d.xpos[self._hand_body].copy()
                d.eq_active[self._grip] = 1
            elif isinstance(action, Release) and t >= action.at and i not in self._done:
                self._done.add(i)
                d.eq_active[self._grip] = 0
            elif isinstance(action, Impose) and action.at <= t < action.until and self.hand_origin is not None:
                axis = np.asarray(action.axis, float) / np.linalg.norm(action.axis)
                phase = 2 * math.pi * action.frequency_hz * (t - action.at)
                d.mocap_pos[self._mocap] = self.hand_origin + action.amplitude_m * math.sin(phase) * axis
        if self._string is not None:
            self.model.tendon_range[self._string, 1] = self.string_length(t)
        if self._post_dofs:
            post = self.physics.post
            held = any(isinstance(a, HoldPost) and a.at <= t < (math.inf if a.until is None else a.until) for a in self.physics.schedule)
            self.model.dof_damping[self._post_dofs] = post.held_damping_n_m_s_rad if held else post.damping_n_m_s_rad

    def string_length(self, t: float) -> float:
        """The pendulum's string length at time t: a function of time only (ramps between set lengths)."""
        length = self.load.length_m
        for action in self.physics.schedule:
            if isinstance(action, StringLength) and t >= action.at:
                share = 1.0 if action.ramp_s == 0 else min(1.0, (t - action.at) / action.ramp_s)
                length += (action.length_m - length) * share
        return length

    def string_length_now(self) -> float | None:
        """The string's length in the model now (set before each advance); None without a pendulum."""
        return None if self._weight is None else float(self.model.tendon_range[self._string, 1])

    def truth(self, data: mujoco.MjData | None = None, string_length_m: float | None = None) -> dict[str, Any]:
        """What the scenario's loads do, read off ``data`` (a copy taken after a cycle; None: the live
        data) with the string length at that time (``string_length_now`` then)."""
        d, out = self.data if data is None else data, {"scenario": self.physics.name}
        if self._weight is not None:
            out["weight_position_m"] = d.xpos[self._weight].tolist()
            out["string_length_m"] = self.string_length_now() if string_length_m is None else string_length_m
        if self._bottle is not None:
            out["bottle_position_m"] = d.xpos[self._bottle].tolist()
            out["slosh_m"] = d.qpos[self._slosh].tolist()
        if self._grip is not None:
            out["hand_holding"] = self._holding(d)
        if self._post_dofs:
            out["post_tilt_rad"] = [float(d.qpos[self.model.jnt_qposadr[self.model.dof_jntid[i]]])
                                    for i in self._post_dofs]
        return out

    def state(self) -> dict[str, Any]:
        return {"done": sorted(self._done),
                "hand_origin": None if self.hand_origin is None else self.hand_origin.tolist()}

    def restore(self, state: dict[str, Any]) -> None:
        self._done = set(state["done"])
        self.hand_origin = None if state["hand_origin"] is None else np.array(state["hand_origin"])


# -- scenario files --------------------------------------------------------------------------------
class ScenarioFile(_Model):
    """One file in configs/scenarios/: a description, the physics, controller options, a duration."""

    description: str
    extends: str | None = None
    duration_s: float = Field(default=60.0, gt=0, description="how long the experiments run it")
    control: str | None = Field(default=None, description="the scenario without the thing under test")
    load: dict[str, Any] | None = None
    post: dict[str, Any] | None = None
    hand: dict[str, Any] | None = None
    schedule: list[dict[str, Any]] = Field(default_factory=list)
    measure: dict[str, Any] = Field(default_factory=dict, description="what tools/experiments.py reports")

    def physics(self, name: str) -> ScenarioPhysics:
        return ScenarioPhysics.model_validate({"name": name, "load": self.load, "post": self.post,
                                               "hand": self.hand, "schedule": self.schedule})


def scenario_names() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for key, value in over.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def scenario_path(name: str) -> Path:
    """Where scenario NAME lives: configs/scenarios/NAME.yaml, or NAME itself when it is a .yaml path
    (a scenario of one's own, which may extend a shipped one by name)."""
    return Path(name) if name.endswith((".yaml", ".yml")) else SCENARIO_DIR / f"{name}.yaml"


def load_scenario(name: str, _seen: tuple[str, ...] = ()) -> ScenarioFile:
    """Read scenario NAME (following ``extends``); errors name the file and the key."""
    from myod.config import ConfigError, describe_errors, read_yaml_file

    path = scenario_path(name)
    if not path.is_file():
        if path != SCENARIO_DIR / f"{name}.yaml":
            raise ConfigError(f"--scenario: no such file {name!r}")
        raise ConfigError(f"--scenario: unknown scenario {name!r}; there are: {', '.join(scenario_names())}")
    if name in _seen:
        raise ConfigError(f"{path}: extends loops back to {name!r}")
    raw = read_yaml_file(path, "scenario") or {}
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    if raw.get("extends"):
        parent = load_scenario(raw["extends"], _seen + (name,)).model_dump(exclude_none=True)
        parent.pop("description", None)
        parent.pop("control", None)  # a scenario's control is its own, not its parent's
        raw = _merge(parent, {k: v for k, v in raw.items() if k != "extends"})
    try:
        scenario = ScenarioFile.model_validate(raw)
        scenario.physics(name)  # validates load, post, hand, schedule
    except ValidationError as exc:
        raise ConfigError(f"{path}:\n{describe_errors(exc)}") from None
    if scenario.control is not None and scenario.control not in scenario_names():
        raise ConfigError(f"{path}: control: no scenario {scenario.control!r}")
    return scenario


def apply_scenario(config, name: str):
    """The config with scenario NAME's physics in backend.options.scenario. Sim backends only (a scenario
    cannot hang a weight on the real robot)."""
    from myod.config import ConfigError, parse_config

    from myod.registry import backend_entry, simulator_names

    if not backend_entry(config.backend.name).simulates:
        raise ConfigError(f"--scenario: backend {config.backend.name!r} is not a simulator "
                          f"(use {' or '.join(simulator_names())})")
    scenario = load_scenario(name)
    data = config.model_dump()
    data["backend"]["options"]["scenario"] = scenario.physics(name).model_dump()
    return parse_config(data, f"scenario {name}")

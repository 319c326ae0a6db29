"""The ``sim`` backend: the virtual arm in the daemon's own process, for fast lockstep runs.

Translates between the loop's normalised world (``myod.calibration``) and the arm's metres. The CAN
path (emulated boards on a bus) wraps the same ``VirtualArm``.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from typing import Literal

import mujoco
import numpy as np
from pydantic import Field, model_validator

from myod.backend import Backend, Command, Measurement, Observation, Replica, Scene
from myod.registry import BackendEntry
from myod.calibration import Calibration
from myod.config import Config, ConfigError, ConfigModel
from sim_backend.arm import MODEL_PATH, MotorModel, VirtualArm
from sim_backend.guide import GuideOptions
from sim_backend.myomuscle import SPRING_M_PER_COUNT, SpringOptions, SpringUnit
from sim_backend.scenarios import ScenarioPhysics
from sim_backend.shoulder import SocketOptions
from sim_backend.scene import ArmScene, tendon_ids


def model_muscles() -> list[str]:
    """Muscle names in the MJCF (its actuators), read without compiling the model."""
    root = ET.parse(MODEL_PATH).getroot()
    return [a.get("name") for a in root.find("actuator")]


class SimOptions(ConfigModel):
    motor_half_range_m: float = Field(default=0.012, gt=0, le=0.1, description="default calibration: l = +-1 is +-this")
    two_joint_half_range_m: float = Field(default=0.03, gt=0, le=0.1, description="the same for muscles spanning "
                                          "shoulder and elbow, whose path lengths change more")
    spring_max_m: float | None = Field(default=None, gt=0, le=0.2, description="default calibration: spring "
                                       "full scale; none: 0.05 for linear springs, a MyoMuscle spring's whole "
                                       "travel (21.7 mm of compression for the D-311)")
    springs: Literal["linear", "myomuscle"] = Field(default="linear", description="the muscles' series-elastic "
                                                     "elements: linear (2000 N/m on the tendon; the sensor reads "
                                                     "its elongation) or myomuscle (the MyoMuscle's spring behind "
                                                     "its pulleys, backend.options.myomuscle_spring; the sensor "
                                                     "reads its compression)")
    myomuscle_spring: SpringOptions = Field(default_factory=SpringOptions, description="the spring and pulleys "
                                            "(springs: myomuscle; docs/virtual-arm.md gives each value's source)")
    shoulder: Literal["spring", "socket"] = Field(default="spring", description="how the humeral head is held: "
                                                  "spring (three springs under the ball joint) or socket (a ball "
                                                  "in a cup, held only by the tendons and contact: it dislocates "
                                                  "when they go slack)")
    socket: SocketOptions = Field(default_factory=SocketOptions, description="the cup (shoulder: socket)")
    muscle_unit_kg: float = Field(default=0.0, ge=0, le=2, description="mass of one muscle unit; the biceps' and "
                                  "triceps' ride on the upper arm (the others sit on the torso). Not public: "
                                  "0 leaves the links as the MJCF has them")
    upper_arm_kg: float | None = Field(default=None, gt=0, le=10, description="the upper arm's mass (its shape "
                                       "kept); none: the MJCF's 0.6 kg. The MyoArm's is not public (Roboy 2.0's "
                                       "arm: 1.18 kg)")
    forearm_kg: float | None = Field(default=None, gt=0, le=10, description="the forearm's mass (its shape kept); "
                                     "none: the MJCF's 0.4 kg (Roboy 2.0's: 1.42 kg)")
    routing_friction_n: float = Field(default=0.0, ge=0, le=50, description="dry friction of each tendon "
                                      "sliding through its guides, N. Not public: 0 assumed")
    speed_limit_m_s: float = Field(default=0.2, gt=0, le=5, description="the virtual motors' speed limit, m/s of tendon")
    encoder_quantum_m: float = Field(default=1e-5, gt=0, le=1e-3, description="motor encoder resolution, m of tendon")
    spring_quantum_m: float | None = Field(default=None, gt=0, le=1e-2, description="spring sensor resolution, "
                                           "m; none: 0.1 mm for linear springs, the MyoMuscle strip's 15 um")
    spring_noise_m: float = Field(default=2e-5, ge=0, le=1e-2, description="spring sensor noise (standard deviation, seeded), m")
    mechanical_half_range_m: float = Field(default=0.04, gt=0, le=0.1, description="motors' travel either side of the "
                                           "neutral rest length (boards may use it all to hold tension)")
    initial_tilt_deg: float = Field(default=2.0, ge=0, le=30, description="random (seeded) start pose")
    encoder_zero_spread_m: float = Field(default=0.0, ge=0, le=0.02, description="each motor's encoder counts from "
                                         "a zero up to this far (seeded) from its neutral rest length, as a board "
                                         "powered up anywhere would; 0: from the neutral rest length")
    stand_s: float = Field(default=0.0, ge=0, le=3600, description="the arm rests on its calibration stand, held "
                           "in the neutral posture, for this long after start (myod calibrate); no tilt then")
    guide: GuideOptions | None = Field(default=None, description="after the stand (stand_s), a hand takes the "
                                       "arm through its working range (myod calibrate --ranges guided); none: no hand")
    scenario: ScenarioPhysics | None = Field(default=None, json_schema_extra={"reference": "summary"},
                                             description="set by --scenario NAME (configs/scenarios/, docs/experiments.md), "
                                             "not written by hand")

    @model_validator(mode="after")
    def _spring_full_scale(self) -> "SimOptions":
        linear = self.springs == "linear"
        if self.spring_max_m is None:
            self.spring_max_m = 0.05 if linear else SpringUnit(self.myomuscle_spring).max_compression_m
        if self.spring_quantum_m is None:
            self.spring_quantum_m = 1e-4 if linear else SPRING_M_PER_COUNT
        return self

    def arm_parts(self) -> dict:
        """The ``VirtualArm`` keywords these options choose: its springs, its shoulder, the units it carries."""
        links = {"upper_arm": self.upper_arm_kg, "forearm": self.forearm_kg}
        return {"springs": self.myomuscle_spring if self.springs == "myomuscle" else None,
                "socket": self.socket if self.shoulder == "socket" else None, "muscle_unit_kg": self.muscle_unit_kg,
                "link_kg": {body: kg for body, kg in links.items() if kg is not None},
                "routing_friction_n": self.routing_friction_n}


def check(config: Config) -> None:
    names = model_muscles()
    configured = config.muscle_names
    missing = [n for n in names if n not in configured]
    unknown = [n for n in configured if n not in names]
    problems = [f"muscles: missing muscle {n!r}" for n in missing]
    problems += [f"muscles: unknown muscle {n!r}" for n in unknown]
    if problems:
        raise ConfigError("\n".join(problems) + f"\n  (the virtual arm has: {', '.join(names)})")


class VirtualArmSetup:
    """The virtual arm built from a config: muscles, calibration, start posture. Shared by ``sim`` and
    ``sim-can``.

    Motor positions are measured from an encoder zero (``encoder_zero_m``): each muscle's neutral rest
    length (where the arm settles under gravity with every tendon at pretension), as a homed board would
    report them, or a seeded distance from it (``encoder_zero_spread_m``). The default calibration is
    l = +-1 at +-``motor_half_range_m`` from the neutral rest length.
    """

    def __init__(self, config: Config, options: SimOptions) -> None:
        self.config, self.options = config, options  # what a replica in another process is built from
        motor = MotorModel(
            speed_limit_m_s=options.speed_limit_m_s,
            encoder_quantum_m=options.encoder_quantum_m,
            spring_quantum_m=options.spring_quantum_m,
            spring_noise_m=options.spring_noise_m,
        )
        self.arm = VirtualArm(
            seed=config.seed, motor=motor, disconnected=[m.name for m in config.muscles if not m.connected],
            scenario=options.scenario, **options.arm_parts(),
        )
        # Config order may differ from model order: order[k] is the model index of config muscle k.
        self.order = self.arm.model_order(config.muscle_names)
        self._scene: ArmScene | None = None
        self._pool: list[mujoco.MjData] = []  # observe's buffers, given back by ArmObservation.release
        n = len(self.order)
        spans = self.arm.joints_spanned()
        half = np.array([options.two_joint_half_range_m if len(spans[i]) > 1 else options.motor_half_range_m
                         for i in self.order])
        rng = np.random.default_rng([config.seed, 0xE2C])  # a stream of its own: pose and noise stay as they were
        offset = rng.uniform(-1.0, 1.0, n) * options.encoder_zero_spread_m  # model order
        neutral = -offset[self.order]  # the neutral rest length, counted from the encoder zero
        low, high = neutral - half, neutral + half
        spring_max = np.full(n, options.spring_max_m)
        for k, muscle in enumerate(config.muscles):
            if muscle.calibration is not None:
                low[k], high[k] = muscle.calibration.length_min_m, muscle.calibration.length_max_m
                spring_max[k] = muscle.calibration.spring_max_m
        alpha = config.sensors.alpha
        self.calibration = Calibration.build(low, high, spring_max, alpha, config.sensors.beta,
                                             reach=config.safety.reflex_reach)
        pretension = np.empty(n)
        pretension[self.order] = alpha * spring_max
        self.home_m = self.arm.settle_neutral(pretension_m=pretension)
        self.encoder_zero_m = self.home_m + offset
        model_low, model_high = np.empty(n), np.empty(n)
        model_low[self.order], model_high[self.order] = low, high
        travel = max(options.mechanical_half_range_m,
                     float(np.abs(np.concatenate([model_low, model_high]) + np.tile(offset, 2)).max()))
        self.arm.set_motor_range(self.home_m - travel, self.home_m + travel)
        self.arm.place_motors(self.encoder_zero_m + 0.5 * (model_low + model_high))
        if options.stand_s > 0:
            self.arm.put_on_stand(options.stand_s)
        if options.guide is not None:
            self.arm.guide_from(options.stand_s + options.guide.after_stand_s, options.guide)
        else:
            self.arm.perturb_pose(math.radians(options.initial_tilt_deg))

    def ground_truth(self, observed: "ArmObservation | None" = None) -> dict:
        """The arm now, or as ``observed`` after an earlier cycle."""
        arm = self.arm
        if observed is None:
            data, truth, scenario = arm.data, arm.ground_truth(), arm.scenario_truth()
        else:
            data = observed.data
            truth = arm.ground_truth(data, observed.dislocation)
            scenario = {} if arm.scenario is None else arm.scenario.truth(data, observed.string_length_m)
        return {
            "time": truth.time,
            "shoulder_elevation_deg": truth.shoulder_elevation_deg,
            "shoulder_azimuth_deg": truth.shoulder_azimuth_deg,
            "elbow_deg": truth.elbow_deg,
            "shoulder_displacement_m": truth.shoulder_displacement_m.tolist(),
            "tip_position_m": truth.tip_position_m.tolist(),
            "dislocated": truth.dislocated,
            "dislocations": truth.dislocations,
            "qpos": data.qpos.tolist(),  # the whole pose, for myod render
            **({"mocap_pos": data.mocap_pos.tolist()} if arm.model.nmocap else {}),  # a hand
            **scenario,
        }

    def scene(self, observed: "ArmObservation | None" = None) -> Scene:
        if self._scene is None:
            self._scene = ArmScene(self.arm.model, tendon_ids(self.arm.model, self.order))
        return self._scene.scene(self.arm.data if observed is None else observed.data)

    def observe(self) -> "ArmObservation":
        """The arm after this cycle, copied into a buffer of a pool (``mj_copyData``: about 12 us on the
        development VM, where building the ground truth takes 65 us and the scene 240)."""
        data = self._buffer()
        mujoco.mj_copyData(data, self.arm.model, self.arm.data)
        return ArmObservation(self, data, *self._beside_data())

    def packed_observation(self) -> np.ndarray:
        """What ``observe().pack()`` gives, read off the live arm (no copy)."""
        return _pack(self.arm.model, self.arm.data, *self._beside_data())

    def _buffer(self) -> mujoco.MjData:
        """An MjData from the pool (``ArmObservation.release`` gives them back), or a new one."""
        return self._pool.pop() if self._pool else mujoco.MjData(self.arm.model)

    def _beside_data(self) -> tuple[tuple[bool, int], float | None]:
        """What an observation holds beside MjData: (dislocated, dislocations), the string's length now."""
        scenario = self.arm.scenario
        return (self.arm.dislocated, self.arm.dislocations), None if scenario is None else scenario.string_length_now()

    def replica(self) -> "ArmReplica":
        return ArmReplica(self.config, self.options)


_STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION  # everything mj_step reads: the pose, velocities, controls, mocap


def _pack(model: mujoco.MjModel, data: mujoco.MjData, dislocation: tuple[bool, int],
          string_length_m: float | None) -> np.ndarray:
    """The arm's state (``mj_getState``), then dislocated, dislocations and the string's length (NaN
    without one): an observation as numbers, for ``ArmReplica``."""
    packed = np.empty(mujoco.mj_stateSize(model, _STATE_SPEC) + 3)
    mujoco.mj_getState(model, data, packed[:-3], _STATE_SPEC)
    dislocated, dislocations = dislocation
    packed[-3:] = dislocated, dislocations, np.nan if string_length_m is None else string_length_m
    return packed


class ArmObservation(Observation):
    """One cycle's copy of the arm (``VirtualArmSetup.observe``): ground truth and scene built from it on
    demand, on whichever thread reads it; ``release`` gives the buffer back to the pool."""

    def __init__(self, setup: VirtualArmSetup, data: mujoco.MjData, dislocation: tuple[bool, int],
                 string_length_m: float | None) -> None:
        self.setup, self.data, self.dislocation, self.string_length_m = setup, data, dislocation, string_length_m

    def ground_truth(self) -> dict:
        return self.setup.ground_truth(self)

    def scene(self) -> Scene:
        return self.setup.scene(self)

    def release(self) -> None:
        self.setup._pool.append(self.data)

    def pack(self) -> np.ndarray:
        return _pack(self.setup.arm.model, self.data, self.dislocation, self.string_length_m)


class ArmReplica(Replica):
    """The virtual arm rebuilt in the recording's process (``Replica``): the same model from the same
    config, each cycle's state put into it (``mj_setState``, then ``mj_forward`` as the loop's own
    backend does after its steps), so that ground truth and scene come out as the loop's would."""

    def __init__(self, config: Config, options: SimOptions) -> None:
        self.config, self.options = config, options
        self.setup: VirtualArmSetup | None = None

    def start(self) -> None:
        self.setup = VirtualArmSetup(self.config, self.options)

    @property
    def has_scene(self) -> bool:
        return True

    def observation(self, packed: np.ndarray) -> ArmObservation:
        setup = self.setup
        assert setup is not None, "start() first"
        model, data = setup.arm.model, setup._buffer()
        mujoco.mj_setState(model, data, packed[:-3], _STATE_SPEC)
        mujoco.mj_forward(model, data)
        dislocated, dislocations, string_length = packed[-3:]
        return ArmObservation(setup, data, (bool(dislocated), int(dislocations)),
                              None if string_length != string_length else float(string_length))


class EmulatedBoardsMixin:
    """What the in-process backends with emulated boards share (``sim-can``, ``sim-motor``): the boards,
    and with them the physics, run in ``advance``; the simulator's ground truth; the boards' buses closed
    after the driver's. Needs ``self.setup`` (a VirtualArmSetup) and ``self.emulator`` (with ``buses``)."""

    supports_lockstep = True

    def advance(self, period_s: float) -> None:
        super().advance(period_s)  # type: ignore[misc]
        self.emulator.advance(period_s)

    def ground_truth(self) -> dict:
        return self.setup.ground_truth()

    def scene(self) -> Scene:
        return self.setup.scene()

    def observe(self) -> Observation:
        return self.setup.observe()

    def packed_observation(self) -> np.ndarray:
        return self.setup.packed_observation()

    def replica(self) -> Replica:
        return self.setup.replica()

    def close(self) -> None:
        try:
            super().close()  # type: ignore[misc]
        finally:
            for bus in self.emulator.buses:
                bus.shutdown()


class SimBackend(Backend):
    """The virtual arm called directly: no bus in between, the fastest lockstep."""

    supports_lockstep = True
    supports_snapshot = True

    def __init__(self, config: Config) -> None:
        self.setup = VirtualArmSetup(config, config.backend_options())  # type: ignore[arg-type]
        self.arm, self.calibration, order = self.setup.arm, self.setup.calibration, self.setup.order
        self._same_order = bool(np.array_equal(order, np.arange(len(order))))
        self._order, self._to_config = order, np.argsort(order)  # config -> model, model -> config
        self._home = np.vstack([self.setup.encoder_zero_m, np.zeros(len(order))])  # springs read from 0
        self._valid = np.ones(len(order), dtype=bool)

    def read(self) -> Measurement:
        raw = self.arm.read()
        values = raw.values - self._home
        if not self._same_order:
            values = values[:, self._order]
        l, s, x = self.calibration.normalise(values)
        return Measurement(raw.time, l, s, x, self._valid)

    def write(self, command: Command) -> None:
        target = self.calibration.setpoint_m(command.setpoint)
        if not self._same_order:
            target = target[self._to_config]
        self.arm.command(target + self.setup.encoder_zero_m)

    def advance(self, period_s: float) -> None:
        self.arm.advance(period_s)

    def ground_truth(self) -> dict:
        return self.setup.ground_truth()

    def scene(self) -> Scene:
        return self.setup.scene()

    def observe(self) -> Observation:
        return self.setup.observe()

    def packed_observation(self) -> np.ndarray:
        return self.setup.packed_observation()

    def replica(self) -> Replica:
        return self.setup.replica()

    def snapshot(self) -> dict:
        return self.arm.snapshot()

    def restore(self, snapshot: dict) -> None:
        self.arm.restore(snapshot)


ENTRY = BackendEntry(options=SimOptions, factory=SimBackend, check=check, simulates=True)

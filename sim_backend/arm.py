"""The MuJoCo virtual arm: physics and motor models only.

Set points (motor rest lengths, metres) go in; raw sensor readings (quantised motor position and spring
elongation, metres) and ground truth come out. Nothing here knows about DEP, normalisation or the
config: the backends (``sim_backend.backend`` in process, the emulated boards of ``sim-can`` and ``sim-motor``)
translate.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from myod.numeric import clip
from sim_backend.guide import GuideOptions, shoulder_quat
from sim_backend.myomuscle import SpringOptions, SpringUnit
from sim_backend.scenarios import ScenarioPhysics, ScenarioRuntime, add_to_spec
from sim_backend.shoulder import SocketOptions, ball_out_m, make_socket

log = logging.getLogger(__name__)

MODEL_PATH = Path(__file__).with_name("models") / "myoarm.xml"
# The spring-held humeral head counts as dislocated when it is this far from the socket. At rest, with the
# tendons at pretension, it sits within about 1.5 mm; with every shoulder tendon slack the arm's weight
# pulls it some 35 mm out. (In a cup, ``shoulder: socket``, the threshold is the cup's own geometry.)
DISLOCATION_M = 0.010


@dataclass(frozen=True)
class MotorModel:
    """What makes the virtual motors behave like real geared motors.

    The first-order lag lives in the MJCF (actuator timeconst, 50 ms); the rest is applied here. Without
    lag and speed limit a 100 Hz DEP loop locks into a Nyquist chatter: the command alternates every cycle.
    """

    speed_limit_m_s: float = 0.2
    encoder_quantum_m: float = 1e-5
    spring_quantum_m: float = 1e-4
    spring_noise_m: float = 2e-5


@dataclass(frozen=True)
class RawReading:
    """One sample of every muscle's sensors as the boards would measure them.

    ``values`` is (2, n) metres: row 0 the motor position (tendon rest length), row 1 the spring's
    deflection as its sensor measures it (``VirtualArm.spring_deflection``); one array so that the
    conversions downstream cost one numpy call per step, not two.
    """

    time: float
    values: np.ndarray

    @property
    def motor_position_m(self) -> np.ndarray:
        return self.values[0]

    @property
    def spring_deflection_m(self) -> np.ndarray:
        return self.values[1]


@dataclass
class GroundTruth:
    """What only a simulator knows: the arm's true pose."""

    time: float
    shoulder_elevation_deg: float
    shoulder_azimuth_deg: float
    shoulder_quat: np.ndarray
    elbow_deg: float
    shoulder_displacement_m: np.ndarray
    tip_position_m: np.ndarray
    joint_speed_rad_s: float = field(default=0.0)
    dislocated: bool = False
    dislocations: int = 0


# A MyoMuscle unit: 192 x 60 mm (Myorobotics documentation, muscle design page), its cable 32 mm from the
# bone's centre; its mass is not public.
UNIT_LENGTH_M, UNIT_WIDTH_M, UNIT_LEVER_M = 0.192, 0.060, 0.032


def build_model(model_path: Path | str, tip_attachment: str | None, scenario: ScenarioPhysics | None,
                socket: SocketOptions | None, muscle_unit_kg: float = 0.0,
                link_kg: dict[str, float] | None = None) -> mujoco.MjModel:
    """The MJCF with the chosen shoulder, its links' masses (``link_kg``, by body), the elbow muscles'
    units on the upper arm, a load hung on the tip and a scenario's bodies, compiled."""
    spec = mujoco.MjSpec.from_file(str(model_path))
    if socket is not None:
        make_socket(spec, socket)
    for name, kg in (link_kg or {}).items():
        set_mass(spec.body(name), kg)
    if muscle_unit_kg > 0:
        carry_elbow_units(spec.body("upper_arm"), muscle_unit_kg)
    if tip_attachment is not None:
        spec.attach(mujoco.MjSpec.from_string(tip_attachment), prefix="tip/", site="tip")
    if scenario is not None:
        add_to_spec(spec, scenario)
    return spec.compile()


def set_mass(body: mujoco.MjsBody, kg: float) -> None:
    """A link of another mass and the same shape: its inertia scaled with the mass, its centre kept."""
    scale = kg / float(body.mass)
    body.inertia = [float(v) * scale for v in body.inertia]
    body.mass = kg


def carry_elbow_units(body: mujoco.MjsBody, unit_kg: float) -> None:
    """The biceps' and triceps' units ride on the upper arm (the shoulder's and the biarticular muscle's
    sit on the fixed torso): two boxes of ``unit_kg`` along the bone, one in front and one behind, at the
    link's centre of mass, so the centre stays and only mass and inertia grow (parallel axes)."""
    length, width, lever = UNIT_LENGTH_M, UNIT_WIDTH_M, UNIT_LEVER_M
    own_across = unit_kg * (length**2 + width**2) / 12
    own_along = unit_kg * (2 * width**2) / 12
    ixx, iyy, izz = (float(v) for v in body.inertia)
    body.inertia = [ixx + 2 * own_across, iyy + 2 * (own_across + unit_kg * lever**2),
                    izz + 2 * (own_along + unit_kg * lever**2)]
    body.mass = float(body.mass) + 2 * unit_kg


class VirtualArm:
    """The arm-shoulder system with 11 series-elastic muscles, stepped at the model's 1 kHz."""

    def __init__(
        self,
        *,
        seed: int = 0,
        disconnected: tuple[str, ...] | list[str] = (),
        motor: MotorModel | None = None,
        model_path: Path | str = MODEL_PATH,
        tip_attachment: str | None = None,
        scenario: ScenarioPhysics | None = None,
        springs: SpringOptions | None = None,
        socket: SocketOptions | None = None,
        muscle_unit_kg: float = 0.0,
        link_kg: dict[str, float] | None = None,
        routing_friction_n: float = 0.0,
    ) -> None:
        """``tip_attachment``: MJCF text whose worldbody bodies are hung on the arm's ``tip`` site, their
        names prefixed ``tip/``. ``scenario``: a load, post, hand and schedule (``sim_backend.scenarios``).
        ``springs``: the muscles' series-elastic elements are MyoMuscle springs (``sim_backend.myomuscle``),
        not the model's linear ones. ``socket``: the humeral head sits in a cup held by the tendons alone
        (``sim_backend.shoulder``), not on springs. ``muscle_unit_kg``: the elbow muscles' units carried
        by the upper arm. ``link_kg``: links' masses by body (the MJCF's otherwise). ``routing_friction_n``:
        dry friction on each connected tendon's sliding through its guides."""
        self.model = build_model(model_path, tip_attachment, scenario, socket, muscle_unit_kg, link_kg)
        self.dislocation_m = DISLOCATION_M if socket is None else ball_out_m(socket)
        self.data = mujoco.MjData(self.model)
        self.scenario = None if scenario is None else ScenarioRuntime(self.model, self.data, scenario)
        self.motor = motor or MotorModel()
        self.muscles: tuple[str, ...] = tuple(mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_ACTUATOR, i)
                                              for i in range(self.model.nu))
        self.spring = None if springs is None else SpringUnit(springs)
        self.connected = self._connect(disconnected, routing_friction_n)
        self._joint = {name: self.model.joint(name) for name in
                       ("shoulder_dx", "shoulder_dy", "shoulder_dz", "shoulder", "elbow")}
        self._tip_sensor = self.model.sensor("tip_pos").adr[0]
        self.timestep = float(self.model.opt.timestep)
        m = self.motor
        self._raw = np.empty((2, self.model.nu))
        # Springs only pull (elongation >= 0); a disconnected muscle's spring always reads 0.
        self._raw_low = np.vstack([np.full(self.model.nu, -np.inf), np.zeros(self.model.nu)])
        self._raw_high = np.vstack([np.full(self.model.nu, np.inf), np.where(self.connected, np.inf, 0.0)])
        self._quantum = np.array([[m.encoder_quantum_m], [m.spring_quantum_m]])
        self._inv_quantum = 1.0 / self._quantum
        self._low = self.model.actuator_ctrlrange[:, 0].copy()
        self._high = self.model.actuator_ctrlrange[:, 1].copy()
        self._target = np.zeros(self.model.nu)
        self._head_adr = np.array([self._joint[n].qposadr[0] for n in ("shoulder_dx", "shoulder_dy", "shoulder_dz")])
        self._arm_dofs = slice(self._joint["shoulder"].dofadr[0], self._joint["elbow"].dofadr[0] + 1)
        self._state_spec = mujoco.mjtState.mjSTATE_INTEGRATION
        self._state = np.empty(mujoco.mj_stateSize(self.model, self._state_spec))
        self.dislocations, self.dislocated = 0, False
        self.stand_until_s = 0.0  # the arm rests on its calibration stand (held in stand_qpos) until then
        self.stand_qpos: np.ndarray | None = None
        self.guide: tuple[float, GuideOptions] | None = None  # a hand takes the arm through its range from then
        self.reset(seed)

    def _connect(self, disconnected, routing_friction_n: float) -> np.ndarray:  # noqa: ANN001
        """Which muscles pull: a disconnected tendon hangs loose (no spring force, no friction in its
        guides); the others rub with ``routing_friction_n``. Returns the connected mask."""
        unknown = sorted(set(disconnected) - set(self.muscles))
        if unknown:
            raise ValueError(f"unknown muscle(s) {unknown}; the model has {list(self.muscles)}")
        connected = np.array([name not in disconnected for name in self.muscles])
        self.model.tendon_frictionloss[self.model.actuator_trnid[connected, 0]] = routing_friction_n
        if self.spring is not None:
            # Pull-only up to what a blocked spring and its tendon can carry; the gains are set each step.
            self.model.actuator_forcerange[:, 0] = -float(self.spring.tension_n(self.spring.max_elongation_m + 0.002))
        self.model.actuator_gainprm[~connected, 0] = 0.0  # zero spring: gain and length bias
        self.model.actuator_biasprm[~connected, 1] = 0.0
        return connected

    # -- state -------------------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> None:
        """Arm hanging, tendons at their neutral path lengths minus nothing (caller sets targets)."""
        if seed is not None:
            self.seed = seed
            self._rng = np.random.default_rng(seed)
            self._noise_block, self._noise_reads = np.empty((0, self.model.nu)), 0
        mujoco.mj_resetData(self.model, self.data)
        if self.scenario is not None:
            self.scenario.reset()
        mujoco.mj_forward(self.model, self.data)
        self._target = self.data.ten_length[: self.model.nu].copy()
        self.data.ctrl[:] = self._target
        self.data.act[:] = self._target

    def perturb_pose(self, max_angle_rad: float) -> None:
        """Tilt the shoulder by a small random angle (seeded), so a run starts off exact symmetry."""
        axis = self._rng.normal(size=3)
        axis[2] = 0.0
        axis /= np.linalg.norm(axis)
        tilt, quat = np.zeros(4), np.zeros(4)
        mujoco.mju_axisAngle2Quat(tilt, axis, self._rng.uniform(0, max_angle_rad))
        adr = self._joint["shoulder"].qposadr[0]
        mujoco.mju_mulQuat(quat, self.data.qpos[adr : adr + 4], tilt)
        self.data.qpos[adr : adr + 4] = quat
        mujoco.mj_forward(self.model, self.data)

    def set_motor_range(self, low_m: np.ndarray, high_m: np.ndarray) -> None:
        """Motors can never be driven outside this (calibrated) range of rest lengths."""
        self.model.actuator_ctrlrange[:, 0] = low_m
        self.model.actuator_ctrlrange[:, 1] = high_m
        self._low, self._high = np.array(low_m, dtype=float), np.array(high_m, dtype=float)

    def place_motors(self, position_m: np.ndarray) -> None:
        """Put motors (and their targets) at a position instantly: initial conditions only."""
        position = clip(position_m, self.model.actuator_ctrlrange[:, 0], self.model.actuator_ctrlrange[:, 1])
        self._target = position.copy()
        self.data.ctrl[:] = position
        self.data.act[:] = position
        mujoco.mj_forward(self.model, self.data)

    def drive_motors(self, position_m: np.ndarray) -> np.ndarray:
        """Set the motors' positions directly, for a caller that models the motors' dynamics itself (the
        emulated motor boards' DC motors). Clipped to the motor range; returns what was set."""
        position = clip(position_m, self._low, self._high)
        self._target = position.copy()
        self.data.ctrl[:] = position
        self.data.act[:] = position
        return position

    def command(self, rest_length_m: np.ndarray) -> None:
        """Set the motors' target rest lengths (metres); reached with lag and speed limit."""
        self._target = clip(rest_length_m, self._low, self._high)

    def advance(self, duration_s: float) -> None:
        """Run physics for ``duration_s`` (a whole number of 1 ms steps)."""
        nstep = max(1, round(duration_s / self.timestep))
        max_move = self.motor.speed_limit_m_s * nstep * self.timestep
        ctrl = self.data.ctrl
        ctrl += clip(self._target - ctrl, -max_move, max_move)
        if self.scenario is not None:
            self.scenario.before_advance(self.data.time)
        if self.spring is None:
            mujoco.mj_step(self.model, self.data, nstep)
        else:  # the springs' tangents renewed every control period's worth of steps at most
            for start in range(0, nstep, self.RELINEARISE_STEPS):
                self._linearise_springs()
                mujoco.mj_step(self.model, self.data, min(self.RELINEARISE_STEPS, nstep - start))
        if self.on_stand:
            self.data.qpos[:] = self.stand_qpos
            self.data.qvel[:] = 0.0
        elif self.guide is not None:
            self._follow_guide()
        # mj_step leaves positions, tendon lengths and sensors as they were before its last integration;
        # the sensors must read the state now (and a restored snapshot must read the very same values).
        mujoco.mj_forward(self.model, self.data)
        self._check_dislocation()

    RELINEARISE_STEPS = 10

    def _linearise_springs(self) -> None:
        """The MyoMuscle's progressive spring as MuJoCo's linear actuator, tangent at each tendon's present
        elongation e0: force = -(T(e0) + k(e0) (e - e0)) with e = tendon length - motor position, i.e.
        gain k, length bias -k, constant k e0 - T(e0) (>= 0: the curve is convex, so the tangent reaches 0
        at or just after e = 0, and the force range keeps it pull-only). Renewed every 10 steps at most: over
        10 ms the tangent's error is below 0.1 N at the motors' top speed."""
        n = self.model.nu
        e0 = np.maximum(0.0, self.data.ten_length[:n] - self.data.act)
        tension, stiffness = self.spring.tangent(e0)
        stiffness[~self.connected] = 0.0
        tension[~self.connected] = 0.0
        self.model.actuator_gainprm[:, 0] = stiffness
        self.model.actuator_biasprm[:, 1] = -stiffness
        self.model.actuator_biasprm[:, 0] = stiffness * e0 - tension

    def _check_dislocation(self) -> None:
        """Count each time the humeral head leaves its socket by more than ``dislocation_m``."""
        head = self.data.qpos[self._head_adr]
        out = float(head @ head) > self.dislocation_m**2
        if out and not self.dislocated:
            self.dislocations += 1
            log.warning("shoulder dislocated: humeral head %.1f mm from the socket (t = %.2f s)",
                        1000 * float(np.sqrt(head @ head)), self.time)
        self.dislocated = out

    def put_on_stand(self, duration_s: float) -> None:
        """Hold the arm in its present pose for ``duration_s`` from now, as a calibration stand (or a
        technician's hand) holds the real arm while its tendons are zeroed; it is released then."""
        self.stand_qpos = self.data.qpos.copy()
        self.stand_until_s = self.time + duration_s

    def guide_from(self, start_s: float, guide: GuideOptions) -> None:
        """From robot time ``start_s``, a hand takes the arm through ``guide``'s poses (the humeral head
        stays free in its cup); it lets go when the guide ends."""
        self.guide = (start_s, guide)

    def _follow_guide(self) -> None:
        start_s, guide = self.guide
        t = self.data.time - start_s
        if not 0.0 <= t <= guide.duration_s:
            return
        self.set_pose(*guide.pose(t))

    def set_pose(self, azimuth: float, elevation: float, elbow: float, data: mujoco.MjData | None = None) -> None:
        """Impose the shoulder's rotation and the elbow's angle (``sim_backend.guide``), at rest; positions
        derived from them are the caller's (``mj_forward``)."""
        data = self.data if data is None else data
        shoulder, elbow_joint = self._joint["shoulder"], self._joint["elbow"]
        data.qpos[shoulder.qposadr[0] : shoulder.qposadr[0] + 4] = shoulder_quat(azimuth, elevation)
        data.qpos[elbow_joint.qposadr[0]] = elbow
        data.qvel[self._arm_dofs] = 0.0

    @property
    def on_stand(self) -> bool:
        return self.stand_qpos is not None and self.data.time < self.stand_until_s

    # -- measurements ------------------------------------------------------------------------------
    @property
    def time(self) -> float:
        return float(self.data.time)

    def tendon_lengths(self) -> np.ndarray:
        return self.data.ten_length[: self.model.nu].copy()

    def tendon_elongation(self) -> np.ndarray:
        """How much longer each tendon's path is than its rest length (m); zero when slack or disconnected."""
        elong = np.maximum(0.0, self.data.ten_length[: self.model.nu] - self.data.act)
        elong[~self.connected] = 0.0
        return elong

    def spring_deflection(self) -> np.ndarray:
        """What each spring sensor measures, without noise or quantum (m): the tendon's elongation for the
        model's linear springs; the spring's compression for MyoMuscles (about half the elongation: the
        pulleys). Zero when slack or disconnected."""
        elong = self.tendon_elongation()
        return elong if self.spring is None else self.spring.compression_m(elong)

    def tendon_tension(self) -> np.ndarray:
        """Each tendon's tension (N) as the physics applies it."""
        return -self.data.actuator_force.copy()

    def read(self) -> RawReading:
        """Quantised, slightly noisy sensor readings as the boards would report them."""
        values = self._raw
        values[0] = self.data.act
        np.subtract(self.data.ten_length[: self.model.nu], self.data.act, out=values[1])
        if self.spring is not None:
            values[1] = self.spring.compression_m(values[1])
        values[1] += self._noise()  # noise on a slack spring is cut off below with the slack itself
        clip(values, self._raw_low, self._raw_high, out=values)
        values *= self._inv_quantum
        np.rint(values, out=values)
        values *= self._quantum
        return RawReading(float(self.data.time), values.copy())

    NOISE_BLOCK = 1000

    def _noise(self) -> np.ndarray:
        """Spring sensor noise, drawn in seeded blocks (one draw per call is the costly part). Block b
        comes from the seed and b alone, so a restored snapshot continues the very same noise."""
        row = self._noise_reads % self.NOISE_BLOCK
        if row == 0 or len(self._noise_block) == 0:
            block = self._noise_reads // self.NOISE_BLOCK
            rng = np.random.default_rng([self.seed, block])
            self._noise_block = rng.normal(0.0, self.motor.spring_noise_m, (self.NOISE_BLOCK, self.model.nu))
        self._noise_reads += 1
        return self._noise_block[row]

    def ground_truth(self, data: mujoco.MjData | None = None, dislocation: tuple[bool, int] | None = None) -> GroundTruth:
        """Read off ``data`` (a copy taken after a cycle, with the dislocation flag and count of that time;
        None: the arm now). Scalar arithmetic on Python floats: numpy's per-call cost was most of it."""
        d = self.data if data is None else data
        dislocated, dislocations = (self.dislocated, self.dislocations) if dislocation is None else dislocation
        qpos = d.qpos
        qadr = self._joint["shoulder"].qposadr[0]
        quat = qpos[qadr : qadr + 4].copy()
        w, x, y, z = quat.tolist()
        # The upper arm's axis: (0, 0, -1) rotated by the shoulder's quaternion.
        axis_x, axis_y, axis_z = -2.0 * (x * z + w * y), -2.0 * (y * z - w * x), 2.0 * (x * x + y * y) - 1.0
        elevation = math.degrees(math.acos(min(1.0, max(-1.0, -axis_z))))
        azimuth = math.degrees(math.atan2(axis_y, axis_x))
        speed = d.qvel[self._arm_dofs]
        return GroundTruth(
            time=float(d.time),
            shoulder_elevation_deg=elevation,
            shoulder_azimuth_deg=azimuth,
            shoulder_quat=quat,
            elbow_deg=math.degrees(float(qpos[self._joint["elbow"].qposadr[0]])),
            shoulder_displacement_m=qpos[self._head_adr],
            tip_position_m=d.sensordata[self._tip_sensor : self._tip_sensor + 3].copy(),
            joint_speed_rad_s=math.sqrt(float(speed @ speed)),
            dislocated=dislocated,
            dislocations=dislocations,
        )

    def scenario_truth(self) -> dict:
        return {} if self.scenario is None else self.scenario.truth()

    # -- snapshots (myod run --resume) -------------------------------------------------------------
    def snapshot(self) -> dict:
        """Everything the arm's future depends on: MuJoCo's integration state, motor targets, the noise
        position, dislocation counting and the scenario's schedule. JSON-ready, exact (floats round-trip)."""
        mujoco.mj_getState(self.model, self.data, self._state, self._state_spec)
        return {"mj_state": self._state.tolist(), "target": self._target.tolist(), "noise_reads": self._noise_reads,
                "dislocations": self.dislocations, "dislocated": self.dislocated,
                "scenario": None if self.scenario is None else self.scenario.state()}

    def restore(self, snapshot: dict) -> None:
        state = np.array(snapshot["mj_state"], dtype=float)
        if state.shape != self._state.shape:
            raise ValueError(f"snapshot of another model: {state.size} state values, this arm has {self._state.size}")
        if (snapshot["scenario"] is None) != (self.scenario is None):
            raise ValueError("snapshot and arm differ in whether a scenario is loaded")
        if self.scenario is not None:
            self.scenario.restore(snapshot["scenario"])
        mujoco.mj_setState(self.model, self.data, state, self._state_spec)
        if self.scenario is not None:
            self.scenario.before_advance(self.data.time)  # model-side values (string length, post damping)
        mujoco.mj_forward(self.model, self.data)
        self._target = np.array(snapshot["target"], dtype=float)
        self._noise_reads = int(snapshot["noise_reads"])
        self._noise_block = np.empty((0, self.model.nu))  # _noise draws the current block again
        self.dislocations, self.dislocated = int(snapshot["dislocations"]), bool(snapshot["dislocated"])

    def model_order(self, names: list[str]) -> np.ndarray:
        """The model index of each named muscle: ``order[k]`` is muscle ``names[k]``'s actuator."""
        return np.array([self.muscles.index(name) for name in names])

    def joints_spanned(self) -> list[set[str]]:
        """Per muscle, which of shoulder and elbow its length depends on (moment arm != 0 at rest)."""
        m = self.model
        d = mujoco.MjData(m)
        d.qpos[:] = self.data.qpos
        d.qpos[m.joint("elbow").qposadr[0]] += 0.5  # off the elbow's limit
        mujoco.mj_forward(m, d)
        base = d.ten_length[: m.nu].copy()
        spans: list[set[str]] = [set() for _ in range(m.nu)]
        for joint, ndof in (("shoulder", 3), ("elbow", 1)):
            for k in range(ndof):
                qvel = np.zeros(m.nv)
                qvel[m.joint(joint).dofadr[0] + k] = 0.05
                qpos = d.qpos.copy()
                mujoco.mj_integratePos(m, qpos, qvel, 1.0)
                probe = mujoco.MjData(m)
                probe.qpos[:] = qpos
                mujoco.mj_forward(m, probe)
                for i in np.flatnonzero(np.abs(probe.ten_length[: m.nu] - base) > 1e-4):
                    spans[i].add(joint)
        return spans

    # -- calibration -------------------------------------------------------------------------------
    def settle_neutral(self, pretension_m: float | np.ndarray, settle_s: float = 3.0, rounds: int = 4) -> np.ndarray:
        """Motor positions that leave every spring at ``pretension_m`` (as its sensor reads it: the
        tendon's elongation, or a MyoMuscle spring's compression) with the arm at rest.

        Found by letting the arm settle under gravity and correcting the motors, a few rounds. The arm is
        left at rest in that pose (time reset to 0): runs start from the neutral posture, not from a jolt.
        This is how the virtual arm's default calibration is derived from the model.
        """
        self.reset()
        scenario, self.scenario = self.scenario, None  # the schedule starts with the run, not while settling
        if self.spring is not None:
            pretension_m = self.spring.elongation_m(pretension_m)  # the tendon's, for that compression
        rest = self.tendon_lengths() - pretension_m
        saved = self.model.actuator_ctrlrange.copy()
        self.set_motor_range(np.zeros_like(rest), np.full_like(rest, 10.0))
        for _ in range(rounds):
            self.place_motors(rest)
            self.advance(settle_s)
            rest = self.tendon_lengths() - pretension_m
        self.set_motor_range(saved[:, 0], saved[:, 1])
        self.dislocations, self.dislocated = 0, False  # settling is not part of a run
        self.data.qvel[:] = 0.0
        self.data.time = 0.0
        self.scenario = scenario
        if scenario is not None:
            scenario.reset()
        mujoco.mj_forward(self.model, self.data)
        return rest

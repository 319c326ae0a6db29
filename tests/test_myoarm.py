"""The virtual arm built from the MyoMuscle's data (configs/sim-myoarm.yaml): progressive springs read as
their compression, and a shoulder held in its cup by the tendons alone, which a hostile controller
dislocates with the watchdog off and never with it on.

Each dislocation check has its control: the same run that must not dislocate, and the hostile run that
must, so "0 dislocations" can fail."""

from __future__ import annotations

import math
import re

import can
import numpy as np
import pytest
import yaml

from conftest import REPO, make_config
from drivers.scan import scan
from drivers.transport import CanTransport
from myod.config import ConfigError, parse_config
from myod.control.loop import ControlLoop
from myod.registry import create_backend
from sim_backend.arm import VirtualArm
from sim_backend.myomuscle import MECHANICS, MOTOR, SPRING_M_PER_COUNT, SpringOptions, SpringUnit
from sim_backend.shoulder import BALL_RADIUS_M, SocketOptions, ball_out_m

CONFIG = REPO / "configs" / "sim-myoarm.yaml"
RING = np.arange(8) * math.pi / 4  # the shoulder muscles' places around the ring, from the front


@pytest.fixture
def myoarm_data() -> dict:
    """The shipped MyoMuscle arm on the in-process backend (no bus: the fastest lockstep)."""
    data = yaml.safe_load(CONFIG.read_text())
    data["backend"]["name"] = "sim"
    return data


def rig(data, **changes):
    config = make_config(data, **changes)
    backend = create_backend(config)
    return ControlLoop(config, backend), backend


def drive(loop, pattern) -> None:
    """A hostile controller: ``pattern(t)`` in place of DEP's output, whatever the sensors say."""
    loop.controller.step = lambda x: pattern(loop.backend.arm.time)


def head_travel(loop, backend, seconds: float) -> float:
    """Run for ``seconds``; the farthest the humeral head got from its seat (m)."""
    farthest = [0.0]

    def on_cycle(_cycle) -> None:
        head = backend.arm.data.qpos[backend.arm._head_adr]
        farthest[0] = max(farthest[0], float(np.sqrt(head @ head)))

    loop.run(duration_s=seconds, lockstep=True, on_cycle=on_cycle)
    return farthest[0]


def test_at_rest_every_tendon_carries_the_pretension_the_spring_curve_gives(myoarm_data):
    """Known answer from the spring alone: alpha of the D-311's travel is 2.17 mm of compression,
    k dx / (cos a1 + cos a2) = 34 N on the tendon; the sensor reads compression in 15 um counts."""
    _, backend = rig(myoarm_data)
    arm, unit = backend.arm, SpringUnit(SpringOptions())
    compression = 0.1 * unit.max_compression_m
    expected_n = 30682.0 * compression / float(unit.path_ratio(compression))
    assert expected_n == pytest.approx(34.1, abs=0.2)
    assert arm.tendon_tension() == pytest.approx(np.full(11, expected_n), rel=0.03)
    reading = arm.read().spring_deflection_m
    assert reading == pytest.approx(np.full(11, compression), abs=0.05e-3)
    counts = reading / SPRING_M_PER_COUNT
    assert np.allclose(counts, np.rint(counts), atol=1e-6)  # whole strip counts
    assert np.abs(backend.read().s).max() < 0.01  # s = 0 at the pretension
    # The tendon is stretched about twice as far as the spring is compressed (the pulleys).
    assert arm.tendon_elongation() / arm.spring_deflection() == pytest.approx(np.full(11, 1.95), abs=0.02)


def test_the_arm_feels_the_progressive_spring_not_a_linear_one():
    """Wound in by 20 mm more than at rest, in one second's advance, a tendon's tension is the spring's curve at its elongation
    (stiffer per mm than near slack), as the MuJoCo actuator applies it."""
    arm = VirtualArm(springs=SpringOptions(), socket=SocketOptions())
    neutral = arm.settle_neutral(0.002)
    arm.set_motor_range(neutral - 0.03, neutral + 0.03)
    arm.place_motors(neutral)
    target = neutral.copy()
    target[8] -= 0.02  # the biceps
    arm.command(target)
    arm.advance(1.0)
    unit = SpringUnit(SpringOptions())
    elongation = arm.tendon_elongation()
    assert elongation[8] > 0.015
    assert arm.tendon_tension()[8] == pytest.approx(float(unit.tension_n(elongation[8])), rel=0.01)
    near_slack, wound = float(unit.stiffness_n_m(0.001)), float(unit.stiffness_n_m(elongation[8]))
    assert wound > 1.03 * near_slack  # 8.5 against 8.1 kN/m: the pulleys' angles grow


def test_the_elbow_muscles_units_ride_on_the_upper_arm():
    """Two 192 x 60 mm boxes at the link's centre of mass, 32 mm in front of and behind the bone: mass
    and inertia grow by the parallel-axis rule, the centre stays."""
    bare, loaded = VirtualArm().model.body("upper_arm"), VirtualArm(muscle_unit_kg=0.4).model.body("upper_arm")
    assert loaded.mass[0] == pytest.approx(bare.mass[0] + 0.8)
    assert np.array_equal(loaded.ipos, bare.ipos)
    own = 0.4 * (0.192**2 + 0.06**2) / 12
    assert loaded.inertia[0] == pytest.approx(bare.inertia[0] + 2 * own)
    assert loaded.inertia[1] == pytest.approx(bare.inertia[1] + 2 * (own + 0.4 * 0.032**2))


def test_routing_friction_takes_energy_out_of_a_swing_and_only_through_connected_tendons():
    """Released from 8 degrees, the arm swings on its tendons; dry friction in the tendons' guides (5 N each,
    an assumption: none is public) takes most of the swing out within 2 s (control: no friction). A
    disconnected tendon hangs loose and feels none."""
    def swing(friction_n: float) -> tuple[float, np.ndarray]:
        arm = VirtualArm(springs=SpringOptions(), socket=SocketOptions(), routing_friction_n=friction_n,
                         disconnected=["triceps"])
        arm.settle_neutral(0.002)
        arm.set_pose(0.0, math.radians(8), 0.0)
        path, before = 0.0, arm.data.site("tip").xpos.copy()
        for _ in range(200):
            arm.advance(0.01)
            path, before = path + float(np.linalg.norm(arm.data.site("tip").xpos - before)), arm.data.site("tip").xpos.copy()
        return path, arm.model.tendon_frictionloss.copy()

    free, none = swing(0.0)
    rubbing, friction = swing(5.0)
    assert rubbing < 0.5 * free and free > 0.3  # metres of the hand's path in 2 s
    assert list(none) == [0.0] * 11 and list(friction) == [5.0] * 9 + [0.0, 5.0]  # triceps: index 9


def test_a_link_of_another_mass_keeps_its_shape_and_centre():
    bare, heavy = VirtualArm().model, VirtualArm(link_kg={"upper_arm": 1.18, "forearm": 1.42}).model
    for body, kg in (("upper_arm", 1.18), ("forearm", 1.42)):
        assert heavy.body(body).mass[0] == pytest.approx(kg)
        assert heavy.body_inertia[heavy.body(body).id] == pytest.approx(bare.body_inertia[bare.body(body).id] * kg
                                                                        / bare.body(body).mass[0])
        assert np.array_equal(heavy.body_ipos[heavy.body(body).id], bare.body_ipos[bare.body(body).id])


def test_the_cup_holds_the_ball_while_the_tendons_pull_and_lets_it_fall_when_they_do_not():
    """The socket's own geometry: seated against the rim (clearance / cos(rim) above its centre) while
    tendons pull; with every shoulder tendon disconnected the arm's weight takes it out of the cup
    (the ball's top below the rim's lowest point: 9.95 mm)."""
    options = SocketOptions()
    assert ball_out_m(options) == pytest.approx(BALL_RADIUS_M - (0.0245 * math.cos(math.radians(55)) - 0.004))
    held = VirtualArm(springs=SpringOptions(), socket=options)
    held.settle_neutral(0.002)
    head = held.data.qpos[held._head_adr]
    assert head[2] == pytest.approx(0.0005 / math.cos(math.radians(55)), abs=0.2e-3)
    assert held.dislocations == 0
    shoulder = [n for n in held.muscles if n.startswith("shoulder") or n == "biarticular"]
    loose = VirtualArm(springs=SpringOptions(), socket=options, disconnected=shoulder)
    loose.settle_neutral(0.002)  # (settling is not counted)
    loose.advance(0.5)
    assert loose.dislocated and loose.dislocations == 1 and np.linalg.norm(loose.data.qpos[loose._head_adr]) > 0.02


def test_the_virtual_hand_raises_the_arm_where_it_says_holds_it_still_around_the_moves_and_lets_go(myoarm_data):
    """``sim_backend.guide``'s known answer: at each raise's peak the hand (tip, elbow straight) lies at the
    guide's elevation from straight down, towards its azimuth (from the front, +x, towards +y); the hand
    holds the arm hanging before and after its moves, then lets go (the arm moves on its own)."""
    guide = {"after_stand_s": 0.2, "hold_s": 0.5, "segment_s": 1.0, "directions": 4, "elevation_deg": 20.0,
             "elbow_deg": 45.0, "let_go_s": 0.5}
    config = make_config(myoarm_data, **{"backend.options.guide": guide})
    assert config.backend_options().guide.duration_s == 0.5 + 10 * 1.0 + 0.5  # 4 raises per elbow, 2 elbow moves
    arm = create_backend(config).arm
    shoulder, elbow = arm.model.joint("shoulder").qposadr[0], arm.model.joint("elbow").qposadr[0]
    arm.advance(0.2 + 0.5 + 0.4)  # taken 0.2 s after the start, held 0.5 s: 0.4 s into the front raise
    for k, azimuth in enumerate(np.radians([0, 90, 180, 270])):
        arm.advance(0.1 if k == 0 else 1.0)  # the raise's middle: its peak
        tip = arm.data.site("tip").xpos - arm.data.xpos[arm.model.body("humeral_head").id]
        assert math.degrees(math.acos(-tip[2] / np.linalg.norm(tip))) == pytest.approx(20.0, abs=0.01)
        assert tip[:2] / np.linalg.norm(tip[:2]) == pytest.approx([math.cos(azimuth), math.sin(azimuth)], abs=1e-4)
    arm.advance(6.0 + 0.5 + 0.3)  # the rest of the moves (they end hanging, the elbow straight), into the last hold
    held = np.r_[arm.data.qpos[shoulder : shoulder + 4], arm.data.qpos[elbow]]
    assert held == pytest.approx([1, 0, 0, 0, 0], abs=1e-9)
    arm.advance(1.0)  # let go: the arm is no longer held exactly there
    assert np.abs(np.r_[arm.data.qpos[shoulder : shoulder + 4], arm.data.qpos[elbow]] - held).max() > 1e-6


@pytest.mark.parametrize("pattern, name", [
    (lambda t: np.ones(11), "bias +1: every tendon paid out"),
    (lambda t: np.r_[np.ones(8), np.zeros(3)], "the shoulder tendons paid out"),
])
def test_a_hostile_controller_dislocates_the_shoulder_only_with_the_watchdog_off(myoarm_data, pattern, name):
    off, off_backend = rig(myoarm_data, **{"safety.enabled": False})
    drive(off, pattern)
    assert head_travel(off, off_backend, 10.0) > off_backend.arm.dislocation_m
    assert off_backend.arm.dislocations >= 1, name  # so the check below can fail
    on, on_backend = rig(myoarm_data)
    drive(on, pattern)
    assert head_travel(on, on_backend, 10.0) < 0.003
    assert on_backend.arm.dislocations == 0, name


def test_pulls_within_the_cup_keep_the_ball_seated_even_with_the_watchdog_off(myoarm_data):
    """The control for the hostile test: the cup is not leaky. One side of the ring wound in, the other
    paid out, the pattern turning round at 0.5 Hz: the tendons' pull stays within the rim's cone."""
    loop, backend = rig(myoarm_data, **{"safety.enabled": False})
    drive(loop, lambda t: np.r_[np.sign(np.cos(RING - math.pi * t)), np.zeros(3)])
    assert head_travel(loop, backend, 10.0) < 0.003
    assert backend.arm.dislocations == 0


def test_dep_moves_the_arm_and_never_dislocates_it(myoarm_data):
    loop, backend = rig(myoarm_data)
    tips = []
    loop.run(duration_s=30.0, lockstep=True, on_cycle=lambda c: tips.append(backend.arm.ground_truth().tip_position_m))
    assert np.array(tips[1500:]).std(axis=0).max() > 0.005  # the last 15 s: it does something (kappa 0.6)
    assert backend.arm.dislocations == 0


def test_a_spring_that_cannot_fit_its_pulleys_is_refused_naming_the_key(myoarm_data):
    myoarm_data["backend"]["options"]["myomuscle_spring"] = {"max_force_n": 5000.0}
    with pytest.raises(ConfigError, match="backend.options"):
        parse_config(myoarm_data)


def test_the_emulated_motor_boards_report_in_the_muscle_units_own_counts():
    """configs/motorboard-myoarm-sim.yaml: one spindle turn is 512 x 4 x 53 = 108544 encoder counts; the
    spring at pretension is 2.17 mm / 15 um = 144 strip counts; and the Myorobotics host's own fit of the
    D-311 (counts to newtons), shown by myod scan, agrees with the tension the arm's physics applies
    (nothing in the model was fitted to it)."""
    data = yaml.safe_load((REPO / "configs" / "motorboard-myoarm-sim.yaml").read_text())
    options = data["backend"]["options"]
    assert {k: options["motor_board"][k] for k in MECHANICS} == pytest.approx(MECHANICS)
    assert {k: options["motors"][k] for k in MOTOR} == MOTOR
    config = parse_config(data)
    backend = create_backend(config)
    try:
        emulator = backend.emulator
        raw = can.Bus(interface="virtual", channel=emulator.bus.channel_id)

        def positions() -> dict[int, int]:
            emulator.publish_status()
            frames = [emulator.protocol.decode(msg) for msg in iter(lambda: raw.recv(timeout=0), None)]
            return {f.node: int(f.signals["Position"]) for f in frames if f.kind == "MotorStatus"}

        before = positions()
        emulator.theta[0] += 2 * math.pi * 53  # one spindle turn out
        after = positions()
        raw.shutdown()
        listener = CanTransport(can.Bus(interface="virtual", channel=emulator.bus.channel_id), channel_name="can0")
        emulator.publish_status()
        robot = dict(data, backend={"name": "can", "options": {  # the host's view: the same boards on a bus
            "interface": "virtual", "channel": "can0", "profile": "motor-board", "motor_board": options["motor_board"]}},
            muscles=[{**m, "calibration": {"length_min_m": -0.02, "length_max_m": 0.02, "spring_max_m": 0.0217}}
                     for m in data["muscles"]])
        report = scan(parse_config(robot), listen_s=0.05, transports=[listener])
    finally:
        backend.close()
    assert after[0] - before[0] == 108544 and all(after[k] == before[k] for k in range(1, 11))
    rows = {row["name"]: row for row in report.rows}
    tension = emulator.arm.tendon_tension()[emulator.order]
    for k, name in enumerate(config.muscle_names):
        assert rows[name]["answered"]
        ticks = int(rows[name]["details"].split("spring ")[1].split(" ticks")[0])
        assert ticks == pytest.approx(144, abs=8), name  # (the start pose is tilted 2 degrees)
        assert rows[name]["spring_force_n"] == pytest.approx(tension[k], rel=0.04), name


def test_the_state_carries_each_springs_tension_in_newtons_where_a_force_fit_is_configured():
    """The motor-board profile's ``spring_type`` (the Myorobotics host's D-311 fit, counts to N) gives
    the state (Zenoh, recordings) and the TUI each tendon's tension in newtons; on the virtual arm it agrees
    with the tension its physics applies (nothing was fitted to it). Without a fit the state has none
    (control: configs/motorboard-sim.yaml)."""
    import json

    from myod.interfaces.messages import MessageBuilder
    from myod.interfaces.tui.render import muscles_table

    def state_of(name: str) -> tuple[dict, np.ndarray]:
        config = parse_config(yaml.safe_load((REPO / "configs" / name).read_text()))
        loop = ControlLoop(config, create_backend(config))
        try:
            loop.run(duration_s=1.0, lockstep=True)
            cycle = loop.step()
            arm = loop.backend.setup.arm
            return json.loads(MessageBuilder(loop).state(cycle)), arm.tendon_tension()[loop.backend.setup.order]
        finally:
            loop.backend.close()

    state, physics = state_of("motorboard-myoarm-sim.yaml")
    assert state["tension_n"] == pytest.approx(physics.tolist(), rel=0.06, abs=1.0)
    assert 10 < min(state["tension_n"]) and max(state["tension_n"]) < 80  # about the 34 N pretension, the arm at rest
    from rich.console import Console

    console = Console(width=100, record=True)
    console.print(muscles_table(state))
    assert f"{state['tension_n'][0]:4.0f} N" in console.export_text()
    bare, _ = state_of("motorboard-sim.yaml")
    assert "tension_n" not in bare


def test_a_named_spring_type_is_its_published_fit_and_one_fit_per_muscle_is_allowed():
    """Known answers: the soft (D-311) fit at 144 counts (about the MyoMuscle's pretension) is 0.237536 x 144 -
    0.000032 x 144^2 = 33.5416 N; the hard fit's cubic term counts too. A muscle with a type and a polynomial
    is refused naming both keys; an unknown type names the known ones."""
    from drivers.motorboard import Mechanics, MotorBoardOptions

    options = MotorBoardOptions(spring_type={"biceps": "myorobotics-soft", "triceps": "myorobotics-hard"},
                                spring_force_poly={"biarticular": [1.0, 2.0]})
    force = Mechanics(options, ["biceps", "triceps", "biarticular", "other"]).force_n(np.array([144.0, 100.0, 3.0, 5.0]))
    assert force == pytest.approx({0: 33.541632, 1: 1.186483 + 93.8377 - 2.74 + 1.0, 2: 7.0})
    with pytest.raises(ValueError, match="spring_type and spring_force_poly both give the force of biceps"):
        MotorBoardOptions(spring_type={"biceps": "myorobotics-soft"}, spring_force_poly={"biceps": [0.0, 1.0]})
    with pytest.raises(ValueError, match="myorobotics-medium"):
        MotorBoardOptions(spring_type={"biceps": "D-311"})


def test_a_pretension_in_newtons_gives_the_alpha_its_springs_force_fit_says_and_nothing_else_is_guessed():
    """Known answer: the soft (D-311) fit pulls F = 0.237536 c - 0.000032 c^2 at c counts; F at alpha 0.1 of
    the MyoMuscle config's full scale gives alpha 0.1 back. Refused, naming why: both alpha and newtons; a
    muscle whose spring differs (one alpha serves all); one without a fit; a force beyond full scale; a
    backend that knows no force."""
    from drivers.motorboard import SPRING_TYPES
    from myod.config import ConfigError, spring_max_of

    base = yaml.safe_load((REPO / "configs" / "motorboard-myoarm-sim.yaml").read_text())
    config = parse_config(base)
    counts = 0.1 * spring_max_of(config, config.muscles[0]) / config.backend_options().motor_board.spring_m_per_tick
    force = float(np.polynomial.Polynomial(SPRING_TYPES["myorobotics-soft"])(counts))

    def with_pretension(newtons: float, edit=lambda data: None) -> dict:  # noqa: ANN001
        data = yaml.safe_load((REPO / "configs" / "motorboard-myoarm-sim.yaml").read_text())
        data["sensors"] = {"pretension_n": newtons}
        edit(data)
        return data
    assert parse_config(with_pretension(force)).sensors.alpha == pytest.approx(0.1, abs=1e-6)
    types = lambda data: data["backend"]["options"]["motor_board"]["spring_type"]  # noqa: E731
    refusals = {
        "give one of the two": lambda data: data["sensors"].update(alpha=0.1),
        "give different alphas (": lambda data: types(data).update(biceps="myorobotics-hard"),
        "triceps: no force fit": lambda data: types(data).pop("triceps"),
    }
    for says, edit in refusals.items():
        with pytest.raises(ConfigError, match=re.escape(says)):
            parse_config(with_pretension(force, edit))
    with pytest.raises(ConfigError, match="does not pull 900 N within its full scale"):
        parse_config(with_pretension(900.0))
    plain = yaml.safe_load((REPO / "configs" / "sim.yaml").read_text()) | {"sensors": {"pretension_n": 30.0}}
    with pytest.raises(ConfigError, match="knows no spring's force in newtons; give sensors.alpha"):
        parse_config(plain)


def test_a_spindle_other_than_the_host_assumes_moves_the_tendon_by_its_own_radius():
    """The units' spindle radius is not sure (Roboy's models: 4.5, 5 and 5.5 mm): the emulated units may
    have another than the host's ``winch_radius_m``. One spindle turn, still 108544 counts to the host,
    then moves the tendon 2 pi x 5.5 mm (control: the host's 4.5 mm when none is set)."""
    def one_turn(spindle: float | None) -> float:
        data = yaml.safe_load((REPO / "configs" / "motorboard-myoarm-sim.yaml").read_text())
        data["backend"]["options"]["motors"]["spindle_radius_m"] = spindle
        backend = create_backend(parse_config(data))
        try:
            emulator = backend.emulator
            i = int(emulator.order[0])
            before = float(emulator.arm.data.act[i])
            emulator.theta[0] += 2 * math.pi * 53
            emulator.advance(0.001)
            return float(emulator.arm.data.act[i]) - before
        finally:
            backend.close()

    assert one_turn(0.0055) == pytest.approx(2 * math.pi * 0.0055, rel=0.01)
    assert one_turn(None) == pytest.approx(2 * math.pi * 0.0045, rel=0.01)


def test_lockstep_on_the_myomuscle_arm_reproduces_bit_for_bit_and_resumes_from_a_snapshot(myoarm_data):
    """The springs' tangents live in the model, not in the snapshot: they are set again from the state
    before every step, so a run restored mid-way continues exactly as the original."""
    runs, snapshots = [], []
    for _ in range(2):
        loop, backend = rig(myoarm_data)
        xs = []

        def on_cycle(c, backend=backend, xs=xs) -> None:
            xs.append(c.measurement.x.copy())
            if len(xs) == 150:
                snapshots.append(backend.snapshot())

        loop.run(duration_s=3.0, lockstep=True, on_cycle=on_cycle)
        runs.append(np.array(xs))
    assert np.array_equal(runs[0], runs[1])
    original, copy = rig(myoarm_data)[1], rig(myoarm_data)[1]
    original.restore(snapshots[0])
    original.advance(0.5)
    copy.advance(0.7)  # somewhere else entirely, its tangents too
    copy.restore(snapshots[0])
    copy.advance(0.5)
    assert np.array_equal(original.arm.data.qpos, copy.arm.data.qpos)
    assert np.array_equal(original.read().x, copy.read().x)

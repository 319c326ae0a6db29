"""``myod check-wiring``'s open-loop probe of each motor's signs and spring zero (the Myorobotics motor
driver boards, motor-board profile): first on synthetic pushes whose answer is known, then on emulated
boards wired wrong in each way (alone and together) against a control motor wired right, then from the
command line: the file it writes makes a run that dislocates nothing, and a robot whose signs are not
known is refused."""

from __future__ import annotations

import ast
import itertools
import subprocess

import numpy as np
import pytest
import yaml

from conftest import MYOD, REPO, summary_of
from myod.bringup.signs import FLAT_M, OpenLoop, ProbeLimits, Push, judge, probe
from myod.config import ConfigError, load_config, parse_config, set_dotted, spring_max_of
from myod.registry import backend_entry, create_backend

SIM = REPO / "configs" / "motorboard-sim.yaml"
M_PER_COUNT, M_PER_TICK = 3.556e-7, 2e-5
LIMITS = ProbeLimits(duty=600, travel_m=0.026, spring_limit_m=0.0175, push_s=3.0, flat_ticks=25, changed_ticks=75)


def synthetic(duty_sign: int, *, direction: int, encoder_sign: int, spring_sign: int, offset: int,
              pretension_m: float = 0.015, noise: float = 0.0, rng=None) -> Push:  # noqa: ANN001
    """A push as a motor with these signs on a tendon at ``pretension_m`` of spring would give: paying out
    the spring relaxes to slack and stays there; winding in it compresses until the spring limit."""
    push = Push(duty_sign)
    lengthens = duty_sign * direction > 0
    for x in np.arange(0.0, LIMITS.travel_m + 1e-9, 2e-4):
        compression = max(0.0, pretension_m - x) if lengthens else pretension_m + x
        push.counts.append(duty_sign * encoder_sign * x / M_PER_COUNT)
        push.ticks.append(offset + spring_sign * compression / M_PER_TICK + (rng.normal(0, noise) if noise else 0.0))
        if not lengthens and x >= LIMITS.spring_limit_m:
            push.ended = "spring"
            return push
    push.ended = "travel"
    return push


@pytest.mark.parametrize("direction, encoder_sign, spring_sign", list(itertools.product((1, -1), repeat=3)))
def test_every_combination_of_signs_is_found_from_two_pushes(direction, encoder_sign, spring_sign):
    """Exactly without noise; with a noisy spring (2 ticks) the signs exactly, the zero within 4 ticks."""
    rng = np.random.default_rng(direction + 3 * encoder_sign + 7 * spring_sign + 20)
    for offset, noise in itertools.product((0, 700, -1200), (0.0, 2.0)):
        wiring = dict(direction=direction, encoder_sign=encoder_sign, spring_sign=spring_sign, offset=offset)
        found = judge(synthetic(+1, **wiring, noise=noise, rng=rng), synthetic(-1, **wiring, noise=noise, rng=rng),
                      LIMITS, M_PER_COUNT)
        assert found.problem is None, found.problem
        assert (found.direction, found.encoder_sign, found.spring_sign) == (direction, encoder_sign, spring_sign)
        assert abs(found.spring_offset_ticks - offset) <= (4 if noise else 0)


def test_what_two_pushes_cannot_tell_is_said_not_guessed():
    right = dict(direction=1, encoder_sign=1, spring_sign=1, offset=0)
    # A pretension deeper than the travel: neither push went slack, so which one paid out is not known.
    deep = judge(synthetic(+1, **right, pretension_m=0.05), synthetic(-1, **right, pretension_m=0.05), LIMITS,
                 M_PER_COUNT)
    assert deep.direction is None and "never went slack" in deep.problem
    # A dead spring sensor (a constant count): both pushes look slack.
    dead = [synthetic(s, **right) for s in (+1, -1)]
    for push in dead:
        push.ticks, push.ended = [123.0] * len(push.ticks), "travel"  # nothing stopped it before its travel
    assert "slack paying out either way" in judge(*dead, LIMITS, M_PER_COUNT).problem
    # A motor that did not move, and an encoder that counts the same way under both duties.
    still = [synthetic(s, **right) for s in (+1, -1)]
    for push in still:
        push.counts = [0.0] * len(push.counts)
    assert "stalled, unplugged" in judge(*still, LIMITS, M_PER_COUNT).problem
    same = [synthetic(s, **right) for s in (+1, -1)]
    same[1].counts = [-c for c in same[1].counts]
    assert "same way under both duties" in judge(*same, LIMITS, M_PER_COUNT).problem
    # The flat end is judged over FLAT_M: a spring still relaxing there is not yet slack.
    assert LIMITS.travel_m > 0.015 + FLAT_M


def emulated(motors: dict, told: dict | None = None, stand_s: float = 60.0):
    data = yaml.safe_load(SIM.read_text())
    set_dotted(data, "backend.options.stand_s", stand_s)
    data["backend"]["options"]["motors"].update(motors)
    data["backend"]["options"]["motor_board"].update(told or {})
    return parse_config(data, "emulated")


class Watched(OpenLoop):
    """OpenLoop that keeps, per cycle, what the emulated boards were told and the arm's true springs."""

    def __init__(self, *args, **kwargs) -> None:  # noqa: ANN002, ANN003
        super().__init__(*args, **kwargs)
        self.duties, self.springs, self.latched = [], [], []

    def step(self, duty: np.ndarray):  # noqa: ANN201
        readings = super().step(duty)
        emulator = self.backend.emulator
        self.duties.append(emulator.duty.copy())
        self.springs.append(emulator.arm.spring_deflection()[emulator.order])
        self.latched.append(self.backend.latches.latched.copy())
        return readings


def probed(config, muscles: list[str]):  # noqa: ANN001
    backend = create_backend(config)
    try:
        mechanics = backend.mechanics
        cycles = Watched(backend, config.period_s, lockstep=True)
        cycles.hold(0.1, len(config.muscles))
        before = backend.board_readings()[0]
        found = probe(cycles, config, muscles, lambda name: ProbeLimits.for_muscle(
            config, spring_max_of(config, config.muscles[config.muscle_names.index(name)]), mechanics.spring_m_per_tick),
            mechanics.m_per_count, mechanics.spring_m_per_tick, report=lambda text: None)
        moved_mm = (backend.board_readings()[0] - before) * mechanics.m_per_count * 1e3
        return (found, moved_mm, backend.health()["latched_motors"], backend.ground_truth()["dislocations"],
                cycles)
    finally:
        backend.close()


RIGHT = {"direction": 1, "encoder_sign": 1, "spring_sign": 1, "spring_offset_ticks": 0}
MISTAKES = {  # what the emulated biceps board does -> what the probe must find
    "leads swapped": ({"duty_sign": {"biceps": -1}}, {"direction": -1, "encoder_sign": -1}),
    "encoder reversed": ({"encoder_sign": {"biceps": -1}}, {"encoder_sign": -1}),
    "spring reversed and offset": ({"spring_sign": {"biceps": -1}, "spring_offset_ticks": {"biceps": 500}},
                                   {"spring_sign": -1, "spring_offset_ticks": 500}),
    "all together": ({"duty_sign": {"biceps": -1}, "encoder_sign": {"biceps": -1}, "spring_sign": {"biceps": -1},
                      "spring_offset_ticks": {"biceps": -900}},
                     {"direction": -1, "encoder_sign": 1, "spring_sign": -1, "spring_offset_ticks": -900}),
}


@pytest.mark.parametrize("mistake", list(MISTAKES))
def test_the_probe_finds_each_wiring_mistake_of_an_emulated_board_and_the_control_motor_right(mistake):
    """Whatever the host's tables say (here: wrong on purpose, all -1), the probe reads the boards' own
    counts: the mistaken biceps is found as it is, the triceps (wired right) as right. Its bounds hold:
    one motor driven at a time (every other duty 0), no spring beyond pretension + the spring limit, every
    motor back within half a millimetre of where it began, nothing latched or dislocated (on the stand)."""
    board, expected = MISTAKES[mistake]
    told = {table: {"biceps": -1, "triceps": -1} for table in ("direction", "encoder_sign", "spring_sign")}
    config = emulated(board, told)
    found, moved_mm, latched, dislocations, cycles = probed(config, ["biceps", "triceps"])
    assert {name: w.problem for name, w in found.items()} == {"biceps": None, "triceps": None}
    assert found["biceps"].as_config() == RIGHT | expected
    assert found["triceps"].as_config() == RIGHT
    assert np.abs(moved_mm).max() < 0.5 and latched == {} and dislocations == 0
    duties = np.array(cycles.duties)
    assert ((duties != 0).sum(axis=1) <= 1).all() and (duties != 0).any()
    assert np.abs(duties).max() <= 600.0
    pretension, limit = 0.3 * 0.05, ProbeLimits.for_muscle(config, 0.05, M_PER_TICK).spring_limit_m
    start = cycles.springs[0]
    assert (np.array(cycles.springs) <= np.maximum(start, pretension) + limit + 0.001).all()


def test_a_motor_that_cannot_move_gets_no_signs_and_is_latched_by_the_stall_rule():
    config = emulated({})
    backend = create_backend(config)
    backend.emulator.stalled.add(config.muscle_names.index("biceps"))
    cycles = Watched(backend, config.period_s, lockstep=True)
    try:
        m = backend.mechanics
        found = probe(cycles, config, ["biceps"],
                      lambda name: ProbeLimits.for_muscle(config, 0.05, m.spring_m_per_tick), m.m_per_count,
                      m.spring_m_per_tick, report=lambda text: None)
        latched = backend.health()["latched_motors"]
    finally:
        backend.close()
    assert found["biceps"].direction is None and "stalled, unplugged" in found["biceps"].problem
    assert "does not move when driven" in latched["biceps"]
    k = config.muscle_names.index("biceps")
    first = int(np.flatnonzero(np.array(cycles.latched)[:, k])[0])
    assert first > 0 and np.array(cycles.duties)[:first, k].any() and not np.array(cycles.duties)[first:].any()


def test_the_rules_that_read_through_the_signs_are_off_while_probing_and_back_once_rewired():
    """The emulated biceps' spring counts the other way: read through the host's default signs it is below
    its zero, which latches at once in a run; during the probe (which reads the boards raw) it does not;
    rewired with what the probe found the run reads it right, and rewired with the sign still wrong the
    rule latches it again."""
    config = emulated({"spring_sign": {"biceps": -1}})
    backend = create_backend(config)
    try:
        m = backend.mechanics
        found = probe(OpenLoop(backend, config.period_s, lockstep=True), config, ["biceps"],
                      lambda name: ProbeLimits.for_muscle(config, 0.05, m.spring_m_per_tick), m.m_per_count,
                      m.spring_m_per_tick, report=lambda text: None)
        assert found["biceps"].spring_sign == -1 and backend.health()["latched_motors"] == {}
        backend.rewire(backend.options.model_copy(update={"spring_sign": {"biceps": -1}}))
        backend.read()
        assert backend.health()["latched_motors"] == {}
        backend.rewire(backend.options.model_copy(update={"spring_sign": {}}))
        backend.read()
        assert "where no spring can be" in backend.health()["latched_motors"]["biceps"]
    finally:
        backend.close()


def write_config(tmp_path, motors: dict, extra: dict | None = None):  # noqa: ANN001
    data = yaml.safe_load(SIM.read_text())
    set_dotted(data, "backend.options.stand_s", 25.0)
    data["backend"]["options"]["motors"].update(motors)
    data.update(extra or {})
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


BOARDS = {"duty_sign": {"biceps": -1}, "encoder_sign": {"triceps": -1}, "spring_sign": {"shoulder_lat": -1},
          "spring_offset_ticks": {"shoulder_lat": 500}}


def test_check_wiring_writes_what_it_measured_and_the_written_config_runs_as_a_right_one(tmp_path):
    """Three boards wired wrong three ways: check-wiring --write finds each, the file it writes is taken
    through wiring_file, and the run on it is the run of boards wired right, bit for bit (the host sees
    what it would see from them); the same run without the file (the counterfactual) latches the
    reversed spring's motor on its first reading."""
    config = write_config(tmp_path, BOARDS)
    check = subprocess.run(MYOD + ["check-wiring", "--config", str(config), "--lockstep", "--only", "signs",
                                   "--stand-until", "25", "--muscles", "biceps,triceps,shoulder_lat", "--write",
                                   str(tmp_path / "wiring.yaml")], capture_output=True, text=True, timeout=300)
    assert check.returncode == 0, check.stdout + check.stderr[-2000:]
    assert [line for line in check.stdout.splitlines() if "pushing it both ways" in line] == [
        f"{name} ({i} of 3): pushing it both ways ..." for i, name in enumerate(["biceps", "triceps", "shoulder_lat"], 1)]
    written = yaml.safe_load((tmp_path / "wiring.yaml").read_text())["muscles"]
    assert written == {"biceps": RIGHT | {"direction": -1, "encoder_sign": -1},
                       "triceps": RIGHT | {"encoder_sign": -1},
                       "shoulder_lat": RIGHT | {"spring_sign": -1, "spring_offset_ticks": 500}}
    runs = {}
    for name, boards, extra, seconds in (("with", BOARDS, {"wiring_file": "wiring.yaml"}, 4), ("right", {}, {}, 4),
                                         ("without", BOARDS, {}, 3)):
        path = write_config(tmp_path, boards, extra | {"seed": 3})
        proc = subprocess.run(MYOD + ["run", "--config", str(path), "--lockstep", "--no-zenoh", "--duration",
                                      str(seconds)],
                              capture_output=True, text=True, timeout=300)
        assert "summary:" in proc.stdout, f"{name}: {proc.returncode} {proc.stderr[-3000:]}"
        runs[name] = summary_of(proc.stdout)
        runs[name]["backend"] = ast.literal_eval(runs[name]["backend"])
    assert runs["with"]["backend"]["latched_motors"] == {} and runs["with"]["dislocations"] == "0"
    assert runs["with"]["motion_amplitude_x"] == runs["right"]["motion_amplitude_x"]
    assert runs["with"]["final_setpoints"] == runs["right"]["final_setpoints"]
    latched = runs["without"]["backend"]["latched_motors"]  # the reversed spring at once, perhaps a motor too
    assert "where no spring can be" in latched["shoulder_lat"] and set(latched) <= {"biceps", "triceps", "shoulder_lat"}


def test_a_robot_whose_signs_are_not_known_is_refused_until_check_wiring_has_written_them(tmp_path):
    """The CAN driver with the motor-board profile (a real robot) refuses DEP, calibrate, jog and the
    jogs of check-wiring (every closed loop) while any connected motor's signs are not stated, naming the muscles and the command that measures them;
    check-config only warns. With the wiring file in place the refusal is gone."""
    data = yaml.safe_load((REPO / "configs" / "motorboard-robot.yaml").read_text())  # as shipped: not measured
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    entry = backend_entry("can")
    problem = entry.not_ready_to_drive(load_config(path))
    assert "shoulder_front" in problem and "myod check-wiring" in problem and "wiring_file" in problem
    # (--lockstep: refused before the backend's own answer, that it cannot run in lockstep)
    proc = subprocess.run(MYOD + ["run", "--config", str(path), "--lockstep", "--no-zenoh", "--duration", "1"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "not known" in proc.stderr and "check-wiring" in proc.stderr
    calibrate = subprocess.run(MYOD + ["calibrate", "--config", str(path), "--write", str(tmp_path / "c.yaml"),
                                       "--lockstep"],
                               capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert calibrate.returncode == 2 and "not known" in calibrate.stderr
    for command in (["jog", "biceps", "--by", "-0.1"], ["check-wiring", "--only", "jogs"]):  # closed loops too
        refused = subprocess.run(MYOD + command + ["--config", str(path), "--lockstep"], capture_output=True,
                                 text=True, timeout=60, stdin=subprocess.DEVNULL)
        assert refused.returncode == 2 and "not known" in refused.stderr, command
    check = subprocess.run(MYOD + ["check-config", str(path)], capture_output=True, text=True, timeout=60)
    assert check.returncode == 0 and "will refuse" in check.stderr
    names = [m["name"] for m in data["muscles"]]
    (tmp_path / "wiring.yaml").write_text("muscles:\n" + "".join(
        f"  {n}: {{direction: 1, encoder_sign: 1, spring_sign: 1, spring_offset_ticks: 0}}\n" for n in names[1:]))
    data["wiring_file"] = "wiring.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    assert entry.not_ready_to_drive(load_config(path)).startswith(f"the signs and spring zero of {names[0]} ")
    data["backend"]["options"]["motor_board"]["direction"] = {names[0]: 1}
    data["backend"]["options"]["motor_board"]["encoder_sign"] = {names[0]: 1}
    data["backend"]["options"]["motor_board"]["spring_sign"] = {names[0]: 1}
    data["backend"]["options"]["motor_board"]["spring_offset_ticks"] = {names[0]: 0}
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    assert entry.not_ready_to_drive(load_config(path)) is None


@pytest.mark.parametrize("content, extra, says", [
    ("muscles:\n  elbow: {direction: 1, encoder_sign: 1, spring_sign: 1, spring_offset_ticks: 0}\n", {},
     "wires 'elbow', which is not a muscle"),
    ("muscles:\n  biceps: {direction: 2, encoder_sign: 1, spring_sign: 1, spring_offset_ticks: 0}\n", {},
     "biceps.direction"),
    ("muscles:\n  biceps: {direction: 1, encoder_sign: 1, spring_sign: 1, spring_offset_ticks: 0}\n",
     {"direction": {"biceps": -1}}, "motor_board.direction.biceps: also in wiring_file"),
])
def test_a_bad_wiring_file_is_refused_naming_the_key(tmp_path, content, extra, says):
    (tmp_path / "wiring.yaml").write_text(content)
    data = yaml.safe_load(SIM.read_text())
    data["wiring_file"] = "wiring.yaml"
    data["backend"]["options"]["motor_board"].update(extra)
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    with pytest.raises(ConfigError, match=says.replace(".", r"\.")):
        load_config(path)


def test_a_wiring_file_is_refused_for_myods_own_boards(tmp_path):
    (tmp_path / "wiring.yaml").write_text("muscles: {}\n")
    data = yaml.safe_load((REPO / "configs" / "sim.yaml").read_text()) | {"wiring_file": "wiring.yaml"}
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    with pytest.raises(ConfigError, match="only for the motor-board profile"):
        load_config(path)


def test_when_the_probe_finds_no_signs_check_wiring_closes_no_loop_and_says_why(tmp_path):
    """A travel too short for the spring to go slack (2 mm against 15 mm of pretension): no signs for the
    biceps, nothing written, no jogs, and the robot's loop never runs (its state line never comes: only
    the model's does); the boards are left at duty 0."""
    config = write_config(tmp_path, {})
    proc = subprocess.run(MYOD + ["check-wiring", "--config", str(config), "--lockstep", "--stand-until", "25",
                                  "--muscles", "biceps", "--probe-travel", "0.002", "--write",
                                  str(tmp_path / "wiring.yaml")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stdout + proc.stderr[-2000:]
    assert "biceps: signs not found: its spring never went slack" in proc.stdout
    assert "not jogged: the signs of biceps were not found" in proc.stderr
    assert "not written: the signs of biceps were not found" in proc.stderr and not (tmp_path / "wiring.yaml").exists()
    assert proc.stderr.count("state: INIT ->") == 1  # the model's loop; the robot's never stepped

"""The daemon's configuration: YAML validated by pydantic on load.

Every problem is reported with the dotted key it concerns (``dep.kappa: ...``) so a user can fix the
file without reading a traceback; the CLI turns ``ConfigError`` into exit code 2.

Strict on purpose, because a config that half-works on a robot is worse than one that is refused:
every number has physical bounds, no bool or string passes for a number (nor a string for a bool),
NaN and infinity are refused, duplicate YAML keys and alias bombs are refused (``myod.yaml_safe``).
"""

from __future__ import annotations

import difflib
import logging
import re
import reprlib
import typing
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from myod.control import params
from myod.shipped import SHIPPED
from myod.yaml_safe import YamlError, load_yaml

log = logging.getLogger(__name__)
DEFAULT_CONFIG = SHIPPED / "sim.yaml"
MAX_QUOTED = 60  # characters of a bad value quoted in an error message


class ConfigError(Exception):
    """A config file that cannot be used; the message names each offending key."""


class ConfigModel(BaseModel):
    """The base of every model read from a config or scenario file (sections, backend options)."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


_Section = ConfigModel


def tunable(name: str, default: float, description: str) -> Any:
    """A field bounded like the live parameter of that name (``myod.control.params``): one set of bounds."""
    bound = params.BOUNDS[name]
    return Field(default=default, ge=bound.low, le=bound.high, description=description)


class MuscleCalibration(_Section):
    length_min_m: float = Field(ge=-1.0, le=1.0, description="tendon rest length (motor position) at l = -1, metres")
    length_max_m: float = Field(ge=-1.0, le=1.0, description="tendon rest length at l = +1, metres")
    spring_max_m: float = Field(gt=0, le=1.0, description="spring elongation at full scale, metres")

    @model_validator(mode="after")
    def _ordered(self) -> "MuscleCalibration":
        if not self.length_min_m < self.length_max_m:
            raise ValueError("length_min_m must be smaller than length_max_m")
        return self


class Muscle(_Section):
    name: str = Field(min_length=1, max_length=64, description="the muscle's name (the virtual arm: one of its model's 11)")
    id: int = Field(ge=0, le=255, description="muscle index on the bus / in the model")
    connected: bool = Field(default=True, description="false: the tendon is detached and left out of the controller")
    calibration: MuscleCalibration | None = Field(
        default=None, description="omit for the virtual arm to use the calibration derived from its model")


class Periodicity(_Section):
    enabled: bool = Field(default=False, description="the delay term Cd x_{t-T/2} with model -M")
    period_steps: int = Field(default=100, ge=2, le=100_000, description="T in control steps; the delay is T/2")

    @field_validator("period_steps")
    @classmethod
    def _even(cls, value: int) -> int:
        if value % 2:
            raise ValueError("must be even (the delay is T/2 steps)")
        return value


class DEPConfig(_Section):
    kappa: float = tunable("kappa", 0.4, "loop gain of the row-normalised C")
    tau: float = tunable("tau", 40.0, "history time scale of C, control steps")
    theta: int = Field(default=1, ge=1, le=100, description="time lag of the learning rule, control steps")
    r: float = tunable("r", 1e-3, "regularisation of 1/|xdot|^2")
    lam: float = Field(default=1e-6, gt=0, le=1, description="regularisation of the row normalisation")
    bias: float = tunable("bias", 0.0, "bias h of the motor output")
    periodicity: Periodicity = Periodicity()
    soft_start_s: float = Field(default=3.0, ge=0, le=60, description="output gain ramps 0 -> 1 over this long "
                                "after a start or reset (0: off, the paper's controller)")
    kappa_c: float | None = Field(default=None, gt=0, le=10, description="the critical gain measured for this robot "
                                  "(myod explore, myod run --find-kappa): the TUI shows kappa against it; the "
                                  "controller does not use it")


class Sensors(_Section):
    alpha: float = Field(default=0.1, gt=0, lt=1, description="pretension: s = 0 at alpha of full scale")
    pretension_n: float | None = Field(default=None, gt=0, le=10_000, description="pretension in newtons, in "
                                       "place of alpha, where the backend knows each spring's force (motor "
                                       "boards: motor_board.spring_type or spring_force_poly); alpha follows "
                                       "from it, one for all muscles")
    beta: float | Literal["auto"] = Field(
        default="auto", description="x = l + beta*s; auto: spring_max / half range, so x tracks path length")

    @field_validator("beta")
    @classmethod
    def _positive(cls, value: float | str) -> float | str:
        if value != "auto" and not 0 < value <= 100:
            raise ValueError("must be 'auto' or a number in (0, 100]")
        return value


class SafetyConfig(_Section):
    """Thresholds of the tension watchdog and the trips to SAFE_HOLD (docs/safety.md)."""

    enabled: bool = Field(default=True, description="false: no reflexes, no trips (tests only!)")
    slack_tension_fraction: float = Field(default=0.25, gt=0, lt=1,
                                          description="a tendon is slack below this fraction of pretension")
    slack_debounce_s: float = Field(default=0.03, ge=0, le=1, description="slack this long starts the reflex")
    slack_fault_s: float = Field(default=3.0, gt=0, le=30, description="slack this long trips SAFE_HOLD")
    slack_muscles_fault: int = Field(default=3, ge=1, le=255, description="this many slack at once trips "
                                     "SAFE_HOLD ...")
    slack_muscles_fault_s: float = Field(default=0.2, ge=0, le=5, description="... when each has been slack this "
                                         "long")
    over_tension_level: float = Field(default=0.6, gt=0, lt=1, description="a level of s: above it the "
                                  "tendon is not shortened further; below the spring's full scale 1 - alpha")
    reflex_rate_per_s: float = Field(default=4.0, gt=0, le=100, description="how fast the reflex takes up "
                                     "(l units/s)")
    reflex_reach: float = Field(default=1.0, ge=0, le=2, description="how far beyond l = -1 the reflex may shorten "
                                "(l units: at most one calibrated range, 2, further; keep it inside the motors' "
                                "travel)")
    setpoint_rate_per_s: float = Field(default=20.0, gt=0, le=1000, description="set-point rate limit (l units/s)")
    invalid_cycles_fault: int = Field(default=10, ge=1, description="consecutive cycles with invalid sensors "
                                      "(at most one second's worth)")
    overruns_fault: int = Field(default=20, ge=1, description="overruns within one second (at most rate_hz)")
    hold_ramp_s: float = Field(default=1.0, gt=0, le=5, description="ramp to the safe posture")
    freeze_fault_s: float = Field(default=0.25, ge=0.02, le=10, description="real time: a gap this long between "
                                  "two cycles (SIGSTOP, a stalled machine, a debugger) is a FAULT, every motor "
                                  "held, until clear_fault (the boards or myod guard took over meanwhile)")


class ZenohConfig(_Section):
    """State, parameters and commands for remote clients (docs/zenoh-api.md)."""

    enabled: bool = Field(default=True, description="false: no Zenoh interface (as --no-zenoh)")
    mode: Literal["peer", "client"] = Field(default="peer", description="client: connect to a zenohd router")
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"], max_length=16,
                              description="endpoints PROTOCOL/HOST:PORT to listen on, opened before the robot is armed")
    connect: list[str] = Field(default_factory=list, max_length=16,
                               description="endpoints to connect to (a router, other machines)")
    config_file: str | None = Field(default=None, description="a Zenoh JSON5 config (TLS, user/password), "
                                    "applied first; the keys above override it")
    state_decimation: int = Field(default=1, ge=1, le=1000, description="publish state every N-th cycle")
    controller_hz: float = Field(default=10.0, gt=0, le=100, description="rate of the C matrix messages")
    view_hz: float = Field(default=20.0, gt=0, le=100, description="rate of myod/<robot>/view, the state for eyes "
                           "(what the TUI reads: any number of TUIs cost the loop this, not the full rate)")
    read_only: bool = Field(default=False, description="params and cmd answer gets but refuse changes")

    @field_validator("listen", "connect")
    @classmethod
    def _endpoints(cls, endpoints: list[str]) -> list[str]:
        for endpoint in endpoints:
            problem = endpoint_problem(endpoint)
            if problem:
                raise ValueError(f"{_quote(endpoint)}: {problem}")
        return endpoints

    @field_validator("config_file")
    @classmethod
    def _exists(cls, path: str | None) -> str | None:
        if path is not None and not Path(path).is_file():
            raise ValueError(f"no such file {_quote(path)}")
        return path


class FoxgloveConfig(_Section):
    """A Foxglove WebSocket server in the daemon: the arm in 3D, plots by muscle, the events as a log
    (docs/foxglove.md). Recordings carry the same topics whether it is on or not."""

    enabled: bool = Field(default=False, description="true: serve Foxglove live (as myod run --foxglove)")
    host: str = Field(default="127.0.0.1", pattern=r"^[A-Za-z0-9.:-]+$", max_length=253,
                      description="address the server binds to; 0.0.0.0 lets other machines watch")
    port: int = Field(default=8765, ge=0, le=65535, description="its TCP port (0: any free port, logged)")
    legacy_port: int | None = Field(default=None, ge=0, le=65535, description="a second port for clients that "
                                    "offer only the protocol's older name foxglove.websocket.v1 (@foxglove/ws-protocol's "
                                    "FoxgloveClient, older Lichtblick; docs/foxglove.md); null: none")
    scene_hz: float = Field(default=20.0, gt=0, le=100, description="rate of the 3D scene (links and tendons), "
                            "for eyes: live and in recordings")
    plot_hz: float = Field(default=50.0, gt=0, le=1000, description="rate of state and muscles on the live server, "
                           "for eyes (recordings hold every cycle)")


_ENDPOINT = re.compile(r"(?P<proto>[a-z0-9-]+)/(?P<address>[^?#]+)(?:[?#].*)?")
_HOST_PORT = re.compile(r"(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+):(?P<port>[0-9]{1,5})")


def endpoint_problem(endpoint: str) -> str | None:
    """Why a Zenoh endpoint cannot work (None if it looks right): PROTOCOL/HOST:PORT for the IP links."""
    match = _ENDPOINT.fullmatch(endpoint)
    if match is None:
        return "expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447"
    if match["proto"] in ("tcp", "udp", "tls", "quic", "ws"):
        address = _HOST_PORT.fullmatch(match["address"])
        if address is None or not 0 <= int(address["port"]) <= 65535:
            return "expected HOST:PORT with a port in 0..65535"
    return None


class ProcessConfig(_Section):
    realtime_priority: int | None = Field(default=None, ge=1, le=99,
                                          description="SCHED_FIFO priority for the daemon, every thread (they share the GIL with the loop); none: normal")
    telemetry_thread: bool = Field(default=True, description="real time: Zenoh, Foxglove, the recording and the "
                                   "status run on a thread of their own; false: on the loop's thread (a control "
                                   "for tools/bench.py)")
    recording_process: Literal["lockstep", "always", "never"] = Field(
        default="lockstep", description="--record: when the recording's messages are built and written by a "
        "process of its own (the loop only packs numbers): in lockstep runs where this process may use more than "
        "one CPU (a fifth faster there, given a core to itself), always, or "
        "never (in the daemon's process; in real time on a 2-core machine this keeps the Zenoh state's "
        "latency tail half as long: docs/benchmarks.md)")


class BackendConfig(_Section):
    name: str = Field(default="sim", description="which backend drives the robot: sim, sim-can, sim-motor or can")
    options: dict[str, Any] = Field(default_factory=dict, description="validated by the chosen backend")


class NudgeConfig(_Section):
    """A meta-controller's signal superimposed on the controller's output over Zenoh (docs/zenoh-api.md,
    ``nudge``): its bounds, live-tunable as the parameters nudge_max and nudge_rate."""

    max: float = tunable("nudge_max", 0.3, "largest superimposed signal per muscle (|y|); more is clipped")
    rate_per_s: float = tunable("nudge_rate", 2.0, "fastest change of the superimposed signal, per second")


class Config(_Section):
    robot: str = Field(default="arm", pattern=r"^[A-Za-z0-9_-]+$", max_length=64,
                       description="the robot's name (letters, digits, _ and -): its Zenoh keys are myod/<robot>/...")
    rate_hz: float = Field(default=100.0, ge=10, le=1000, description="control rate; the watchdog needs >= 10 Hz")
    seed: int = Field(default=0, ge=0, le=2**32 - 1, description="seeds the simulator (start tilt, sensor noise)")
    backend: BackendConfig = BackendConfig()
    dep: DEPConfig = DEPConfig()
    sensors: Sensors = Sensors()
    safety: SafetyConfig = SafetyConfig()
    zenoh: ZenohConfig = ZenohConfig()
    foxglove: FoxgloveConfig = FoxgloveConfig()
    nudge: NudgeConfig = NudgeConfig()
    process: ProcessConfig = ProcessConfig()
    calibration_file: str | None = Field(default=None, description="the muscles' calibration as written by myod "
                                         "calibrate, a path relative to this config")
    wiring_file: str | None = Field(default=None, description="motor-board profile: each motor's signs and "
                                    "spring zero as written by myod check-wiring --write, a path relative to "
                                    "this config")
    muscles: list[Muscle] = Field(min_length=1)  # each muscle's keys are listed one by one

    @model_validator(mode="after")
    def _unique_muscles(self) -> "Config":
        for attribute in ("name", "id"):
            seen: set = set()
            for muscle in self.muscles:
                value = getattr(muscle, attribute)
                if value in seen:
                    raise ValueError(f"muscles: duplicate {attribute} {value!r}")
                seen.add(value)
        if not any(m.connected for m in self.muscles):
            raise ValueError("muscles: at least one muscle must be connected")
        return self

    @model_validator(mode="after")
    def _meaningful_at_this_rate(self) -> "Config":
        """Limits that only make sense together: a trip that can never fire is safety switched off."""
        safety, problems = self.safety, []
        if safety.over_tension_level >= 1 - self.sensors.alpha:
            problems.append(f"safety.over_tension_level: {safety.over_tension_level:g} can never be reached: s ends at "
                            f"1 - sensors.alpha = {1 - self.sensors.alpha:g} (the spring's full scale)")
        connected = sum(m.connected for m in self.muscles)
        if safety.slack_muscles_fault > connected:
            problems.append(f"safety.slack_muscles_fault: {safety.slack_muscles_fault} is more than the "
                            f"{connected} connected muscles: the trip could never fire")
        if safety.invalid_cycles_fault > self.rate_hz:
            problems.append(f"safety.invalid_cycles_fault: {safety.invalid_cycles_fault} cycles is more than one "
                            f"second at rate_hz {self.rate_hz:g}")
        if safety.freeze_fault_s < 2 * self.period_s:
            problems.append(f"safety.freeze_fault_s: {safety.freeze_fault_s:g} s is less than two cycles at rate_hz "
                            f"{self.rate_hz:g}: every late cycle would be a fault")
        if safety.overruns_fault > self.rate_hz:
            problems.append(f"safety.overruns_fault: {safety.overruns_fault} overruns cannot happen within one "
                            f"second at rate_hz {self.rate_hz:g}")
        for section, key in (("zenoh", "controller_hz"), ("zenoh", "view_hz"), ("foxglove", "scene_hz"),
                             ("foxglove", "plot_hz")):
            value = getattr(getattr(self, section), key)
            if value > self.rate_hz:
                problems.append(f"{section}.{key}: {value:g} is above rate_hz {self.rate_hz:g}")
        if problems:
            raise ValueError("\n".join(problems))
        return self

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def muscle_names(self) -> list[str]:
        return [m.name for m in self.muscles]

    def backend_options(self) -> BaseModel:
        """The backend's own options model, validated (ConfigError names backend.options.<key>)."""
        from myod.registry import backend_entry

        try:
            entry = backend_entry(self.backend.name)
        except KeyError as exc:
            raise ConfigError(f"backend.name: {exc.args[0]}") from None
        try:
            return entry.options.model_validate(self.backend.options)
        except ValidationError as exc:
            raise ConfigError(describe_errors(exc, prefix=("backend", "options"), model=entry.options)) from None


def _quote(value: object) -> str:
    """repr(value), at most MAX_QUOTED characters: an error message never repeats a huge value."""
    short = reprlib.Repr()
    short.maxlevel, short.maxstring, short.maxother, short.maxlong = 2, MAX_QUOTED, MAX_QUOTED, MAX_QUOTED
    text = short.repr(value)
    return text if len(text) <= MAX_QUOTED else text[:MAX_QUOTED - 3] + "..."


def describe_errors(exc: ValidationError, prefix: tuple = (), model: type[BaseModel] | None = None) -> str:
    """One line per problem, each starting with the dotted key, for a ConfigError. With ``model`` (what
    was validated) an unknown key gets the nearest known one suggested."""
    lines = []
    for error in exc.errors():
        loc = prefix + tuple(part for part in error["loc"] if not _is_union_branch(part))
        key = "".join(f"[{part}]" if isinstance(part, int) else f".{part}" for part in loc).lstrip(".")
        message = error["msg"].removeprefix("Value error, ")
        if error["type"] == "extra_forbidden":
            message = "unknown key" + _nearest_key(model, error["loc"])
        elif error["type"] not in ("missing", "value_error"):
            message += f" (got {_quote(error['input'])})"
        for line in message.splitlines():
            lines.append(line if key == "" and ":" in line.split()[0] else f"{key or 'config'}: {line}")
    return "\n".join(lines)


def _nearest_key(model: type[BaseModel] | None, loc: tuple) -> str:
    """" (did you mean 'kappa'?)" for a misspelt key at ``loc`` of ``model``, or ""."""
    for part in loc[:-1]:  # down to the section the key is in (list indices and union branches skipped)
        if model is None or isinstance(part, int) or _is_union_branch(part):
            continue
        field = model.model_fields.get(part)
        model = section_model(field.annotation) if field is not None else None
    if model is None or not isinstance(loc[-1], str):
        return ""
    near = difflib.get_close_matches(loc[-1], list(model.model_fields), n=1, cutoff=0.6)
    return f" (did you mean {near[0]!r}?)" if near else ""


def section_model(annotation: object) -> type[BaseModel] | None:
    """The config section inside an annotation (Model, Model | None, list[Model]); also what
    tools/config_reference.py documents."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in typing.get_args(annotation):
        found = section_model(arg)
        if found is not None:
            return found
    return None


def _is_union_branch(part: object) -> bool:
    return isinstance(part, str) and part in ("float", "int", "bool", "str", "literal['auto']")


# Keys renamed since they shipped: (section, old) -> new, and why; an old config gets an error naming the new key.
RENAMED = {("safety", "over_tension_s"): ("over_tension_level", "a level of s, not seconds")}


def _check_renamed(data: dict) -> None:
    for (section, old), (new, why) in RENAMED.items():
        if isinstance(data.get(section), dict) and old in data[section]:
            raise ConfigError(f"{section}.{old}: renamed to {section}.{new} ({why}); the value means the same")


def set_dotted(data: dict, dotted: str, value: Any) -> None:
    """In a config's YAML document, set ``a.b.c`` to ``value``, making the mappings on the way (for tools
    and tests that vary one key of a shipped config)."""
    *parents, last = dotted.split(".")
    node = data
    for i, key in enumerate(parents):
        node = node.setdefault(key, {})
        if not isinstance(node, dict):
            raise ConfigError(f"{dotted}: {'.'.join(parents[:i + 1])} is a value, not a section")
    node[last] = value


_DOTTED = re.compile(r"[A-Za-z_][\w-]*(\.[A-Za-z_][\w-]*)*")


def apply_settings(data: dict, settings: typing.Sequence[str]) -> None:
    """``KEY=VALUE`` settings (``myod run --set dep.kappa=0.3``) into a config's YAML document, each VALUE read
    as YAML (a number, a word, null, [a, list]); a list is replaced whole. The config's own checks then
    judge the result, naming the key."""
    for setting in settings:
        key, sep, value = setting.partition("=")
        if not sep or not _DOTTED.fullmatch(key.strip()):
            raise ConfigError(f"--set {setting!r}: expected KEY=VALUE with a dotted key, e.g. --set dep.kappa=0.3")
        key = key.strip()
        try:
            parsed = load_yaml(value) if value.strip() else None
        except YamlError as exc:
            raise ConfigError(f"--set {key}: {value!r} is not a YAML value ({exc})") from None
        try:
            set_dotted(data, key, parsed)
        except ConfigError as exc:
            raise ConfigError(f"--set {exc}") from None


def parse_config(data: Any, source: str = "config") -> Config:
    """Validate a loaded YAML document, including the backend's own options and muscle set."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping of keys at the top level")
    _check_renamed(data)
    # Top-level keys starting with "x-" hold YAML anchors for reuse (as in compose files): not config.
    data = {key: value for key, value in data.items() if not str(key).startswith("x-")}
    try:
        config = Config.model_validate(data)
    except ValidationError as exc:
        errors = [describe_errors(exc, model=Config), _backend_option_errors(data)]
        raise ConfigError("\n".join(e for e in errors if e)) from None
    config.backend_options()
    from myod.registry import backend_entry

    entry = backend_entry(config.backend.name)
    if config.sensors.pretension_n is not None:
        if entry.alpha_for_pretension is None:
            raise ConfigError(f"sensors.pretension_n: backend {config.backend.name!r} knows no spring's force in "
                              "newtons; give sensors.alpha (the pretension as a fraction of the spring's full scale)")
        config = _with_alpha(data, config, entry.alpha_for_pretension(config))
    entry.check(config)
    return config


def _with_alpha(data: dict, config: Config, alpha: float) -> Config:
    """The config validated again with ``sensors.alpha`` from ``sensors.pretension_n`` (a config that gives
    both is refused: which one would hold?)."""
    if "alpha" in config.sensors.model_fields_set:
        raise ConfigError("sensors.alpha, sensors.pretension_n: give one of the two (pretension as a fraction of "
                          "full scale, or in newtons)")
    data = dict(data) | {"sensors": dict(data["sensors"]) | {"alpha": round(alpha, 6)}}
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"sensors.pretension_n {config.sensors.pretension_n:g} N gives alpha {alpha:.4f}:\n"
                          + describe_errors(exc, model=Config)) from None


def spring_max_of(config: Config, muscle: Muscle) -> float:
    """The spring's full scale: the muscle's own, else the backend's default (the virtual arm's)."""
    if muscle.calibration is not None:
        return muscle.calibration.spring_max_m
    return float(getattr(config.backend_options(), "spring_max_m", 0.05))


def _backend_option_errors(data: dict) -> str:
    """The backend options' own errors, when the rest of the config has errors too: every problem is
    reported at once, not the options' only after the others are fixed."""
    from myod.registry import backend_entry

    backend = data.get("backend")
    if not isinstance(backend, dict) or not isinstance(backend.get("options", {}), dict):
        return ""
    try:
        options = backend_entry(str(backend.get("name", BackendConfig().name))).options
    except KeyError:
        return ""  # the unknown name is among the errors already
    try:
        options.model_validate(backend.get("options", {}))
    except ValidationError as exc:
        return describe_errors(exc, prefix=("backend", "options"), model=options)
    return ""


def read_yaml_file(path: Path, what: str = "config") -> Any:
    """A YAML file as data, or ConfigError: unreadable, not UTF-8, not YAML, duplicate keys, alias bombs."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read {what} ({exc.strerror})") from None
    return parse_yaml(raw, str(path))


def parse_yaml(raw: bytes | str, source: str) -> Any:
    try:
        return load_yaml(raw)
    except YamlError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def load_config(path: str | Path | None = None, *, calibration_may_be_missing: bool = False,
                settings: typing.Sequence[str] = ()) -> Config:
    """``calibration_may_be_missing``: a ``calibration_file`` not written yet is no error (myod calibrate).
    ``settings``: KEY=VALUE changes to the file's document before it is judged (``apply_settings``)."""
    path = Path(path) if path is not None else DEFAULT_CONFIG
    data = read_yaml_file(path)
    if settings:
        if not isinstance(data, dict):
            raise ConfigError(f"{path}: expected a mapping of keys at the top level")
        apply_settings(data, settings)
    data = with_wiring_file(with_calibration_file(data, path, calibration_may_be_missing), path)
    return parse_config(data, str(path) + (" with --set" if settings else ""))


class CalibrationFile(ConfigModel):
    """What ``myod calibrate --write`` writes: the calibration of each muscle, by name."""

    muscles: dict[str, MuscleCalibration]


def file_beside(config_path: Path, name: str) -> Path:
    """A file a config names (calibration_file, wiring_file): relative to the config's own directory."""
    return config_path.parent / name


def read_calibration_file(path: Path) -> dict[str, MuscleCalibration]:
    return _read_per_muscle(path, CalibrationFile, "calibration file")


def _read_per_muscle(path: Path, model: type[BaseModel], what: str) -> dict:
    """A machine-written per-muscle file (calibration, wiring) as its model's ``muscles``, or ConfigError
    naming the file and the key."""
    try:
        return model.model_validate(read_yaml_file(path, what)).muscles
    except ValidationError as exc:
        raise ConfigError("\n".join(f"{path}: {line}" for line in describe_errors(exc).splitlines())) from None


def _file_name(data: dict, key: str) -> str:
    name = data[key]
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{key}: expected a file name (got {_quote(name)})")
    return name


def with_calibration_file(data: Any, config_path: Path, may_be_missing: bool = False) -> Any:
    """The config document with each muscle's calibration taken from its ``calibration_file``; the file's
    measured entry wins over an inline one (the shipped robot configs carry first guesses), and the log
    says which muscles it overrode.

    A separate file, not the config rewritten: a machine-written file never touches the user's comments
    and layout, and one arm's calibration can be kept, compared and re-made on its own."""
    if not isinstance(data, dict) or data.get("calibration_file") is None:
        return data
    path = file_beside(config_path, _file_name(data, "calibration_file"))
    if may_be_missing and not path.exists():
        return data
    found = read_calibration_file(path)
    muscles = data.get("muscles")
    if not isinstance(muscles, list):
        return data  # the config's own validation names the problem
    named = {m.get("name"): k for k, m in enumerate(muscles) if isinstance(m, dict)}
    problems = [f"calibration_file: {path} calibrates {name!r}, which is not a muscle of this config"
                for name in found if name not in named]
    if problems:
        raise ConfigError("\n".join(problems))
    overridden = [name for name in found if "calibration" in muscles[named[name]]]
    if overridden:
        log.info("calibration_file %s overrides the inline calibration of %s", path, ", ".join(overridden))
    data = dict(data)
    data["muscles"] = [m | {"calibration": found[m["name"]].model_dump()}
                       if isinstance(m, dict) and m.get("name") in found else m for m in muscles]
    return data


class MotorWiring(ConfigModel):
    """One motor's signs and spring zero, as ``myod check-wiring`` measured them (motor-board profile)."""

    direction: Literal[1, -1] = Field(description="+1: a positive duty lengthens the tendon")
    encoder_sign: Literal[1, -1] = Field(description="+1: the encoder counts up under a positive duty")
    spring_sign: Literal[1, -1] = Field(description="+1: the spring's count goes up as it is compressed")
    spring_offset_ticks: int = Field(ge=-32768, le=32767, description="the spring's count when slack")


class WiringFile(ConfigModel):
    """What ``myod check-wiring --write`` writes: each motor's wiring, by muscle name."""

    muscles: dict[str, MotorWiring]


WIRING_TABLES = ("direction", "encoder_sign", "spring_sign", "spring_offset_ticks")  # motor_board's per-muscle


def read_wiring_file(path: Path) -> dict[str, MotorWiring]:
    return _read_per_muscle(path, WiringFile, "wiring file")


def with_wiring_file(data: Any, config_path: Path) -> Any:
    """The config document with ``backend.options.motor_board``'s per-muscle signs and zeros taken from its
    ``wiring_file`` (a separate, machine-written file, as for the calibration). A muscle set in both is an
    error naming the two places."""
    if not isinstance(data, dict) or data.get("wiring_file") is None:
        return data
    path = file_beside(config_path, _file_name(data, "wiring_file"))
    found = read_wiring_file(path)
    backend = data.get("backend")
    options = backend.get("options") if isinstance(backend, dict) else None
    if not isinstance(options, dict) or not (backend.get("name") == "sim-motor" or
                                             options.get("profile") == "motor-board"):
        raise ConfigError("wiring_file: only for the motor-board profile (backend can with profile: motor-board, "
                          "or sim-motor)")
    board = dict(options.get("motor_board") or {})
    muscles = data.get("muscles")
    named = {m.get("name") for m in muscles if isinstance(m, dict)} if isinstance(muscles, list) else set()
    problems = [f"wiring_file: {path} wires {muscle!r}, which is not a muscle of this config"
                for muscle in found if muscle not in named]
    for table in WIRING_TABLES:
        given = dict(board.get(table) or {})
        problems += [f"backend.options.motor_board.{table}.{muscle}: also in wiring_file {path}; keep one of the two"
                     for muscle in found if muscle in given]
        board[table] = given | {muscle: getattr(wiring, table) for muscle, wiring in found.items()}
    if problems:
        raise ConfigError("\n".join(problems))
    return data | {"backend": backend | {"options": options | {"motor_board": board}}}


def _loopback(host: str) -> bool:
    host = host.strip("[]")
    return host == "localhost" or host == "::1" or host.startswith("127.")


def config_warnings(config: Config) -> list[str]:
    """What a valid config switches off that a user must know about, at every start and in check-config."""
    from myod.registry import backend_entry

    warnings = []
    exposed = [e for e in config.zenoh.listen if not _loopback(e.split("/", 1)[-1].rsplit(":", 1)[0])]
    if exposed and config.zenoh.config_file is None:
        what = "read its state" if config.zenoh.read_only else "change its parameters and command the robot"
        warnings.append(f"zenoh.listen: {', '.join(exposed)} listens beyond this machine without authentication "
                        f"(no zenoh.config_file): anyone on the network can {what}")
    if config.foxglove.enabled and not _loopback(config.foxglove.host):
        warnings.append(f"foxglove.host: {config.foxglove.host} serves the robot's state and scene to anyone on the "
                        "network (the Foxglove server has no authentication)")
    if not config.safety.enabled:
        hardware = backend_entry(config.backend.name).drives_hardware
        warnings.append("safety.enabled: false: no tension reflex, no release block, no rate limit and no trips"
                        + (f" ON BACKEND {config.backend.name!r}, WHICH DRIVES HARDWARE: a slack tendon can "
                           "dislocate the shoulder" if hardware else " (the virtual arm; meant for tests)"))
    return warnings

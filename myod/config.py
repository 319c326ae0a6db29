"""The daemon's configuration: YAML validated by pydantic on load.

Every problem is reported with the dotted key it concerns (``dep.kappa: ...``) so a user can fix the
file without reading a traceback; the CLI turns ``ConfigError`` into exit code 2.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "configs" / "sim.yaml"


class ConfigError(Exception):
    """A config file that cannot be used; the message names each offending key."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid")


class MuscleCalibration(_Section):
    length_min_m: float = Field(description="tendon rest length (motor position) at l = -1, metres")
    length_max_m: float = Field(description="tendon rest length at l = +1, metres")
    spring_max_m: float = Field(gt=0, description="spring elongation at full scale, metres")

    @model_validator(mode="after")
    def _ordered(self) -> "MuscleCalibration":
        if not self.length_min_m < self.length_max_m:
            raise ValueError("length_min_m must be smaller than length_max_m")
        return self


class Muscle(_Section):
    name: str = Field(min_length=1)
    id: int = Field(ge=0, le=255, description="muscle index on the bus / in the model")
    connected: bool = True
    calibration: MuscleCalibration | None = Field(
        default=None, description="omit for the virtual arm to use the calibration derived from its model")


class Periodicity(_Section):
    enabled: bool = False
    period_steps: int = Field(default=100, ge=2, description="T in control steps; the delay is T/2")

    @field_validator("period_steps")
    @classmethod
    def _even(cls, value: int) -> int:
        if value % 2:
            raise ValueError("must be even (the delay is T/2 steps)")
        return value


class DEPConfig(_Section):
    kappa: float = Field(default=0.4, gt=0, description="loop gain of the row-normalised C")
    tau: float = Field(default=40.0, ge=1, description="history time scale of C, control steps")
    theta: int = Field(default=1, ge=1, description="time lag of the learning rule, control steps")
    r: float = Field(default=1e-3, gt=0, description="regularisation of 1/|xdot|^2")
    lam: float = Field(default=1e-6, gt=0, description="regularisation of the row normalisation")
    bias: float = 0.0
    periodicity: Periodicity = Periodicity()
    soft_start_s: float = Field(default=3.0, ge=0, description="output gain ramps 0 -> 1 over this long after "
                                "a start or reset (0: off, the paper's controller)")

    @field_validator("kappa", "tau", "r", "lam", "bias")
    @classmethod
    def _finite(cls, value: float) -> float:
        if not math.isfinite(value):
            raise ValueError("must be a finite number")
        return value


class Sensors(_Section):
    alpha: float = Field(default=0.1, gt=0, lt=1, description="pretension: s = 0 at alpha of full scale")
    beta: float | Literal["auto"] = Field(
        default="auto", description="x = l + beta*s; auto: spring_max / half range, so x tracks path length")

    @field_validator("beta")
    @classmethod
    def _positive(cls, value: float | str) -> float | str:
        if value != "auto" and not (math.isfinite(value) and value > 0):
            raise ValueError("must be 'auto' or a finite number > 0")
        return value


class SafetyConfig(_Section):
    """Thresholds of the tension watchdog and the trips to SAFE_HOLD (README: Safety)."""

    enabled: bool = Field(default=True, description="false: no reflexes, no trips (tests only!)")
    slack_tension_fraction: float = Field(default=0.25, gt=0, lt=1,
                                          description="a tendon is slack below this fraction of pretension")
    slack_debounce_s: float = Field(default=0.03, ge=0, description="slack this long starts the reflex")
    slack_fault_s: float = Field(default=3.0, gt=0, description="slack this long trips SAFE_HOLD")
    slack_muscles_fault: int = Field(default=3, ge=1, description="this many slack at once trips SAFE_HOLD ...")
    slack_muscles_fault_s: float = Field(default=0.2, ge=0, description="... when each has been slack this long")
    over_tension_s: float = Field(default=0.8, description="s above this blocks further shortening")
    reflex_rate_per_s: float = Field(default=4.0, gt=0, description="how fast the reflex takes up (l units/s)")
    reflex_reach: float = Field(default=1.0, ge=0, le=10, description="how far beyond l = -1 the reflex may shorten "
                                "(l units; keep it inside the motors' travel)")
    setpoint_rate_per_s: float = Field(default=20.0, gt=0, description="set-point rate limit (l units/s)")
    invalid_cycles_fault: int = Field(default=10, ge=1, description="consecutive cycles with invalid sensors")
    overruns_fault: int = Field(default=20, ge=1, description="overruns within one second")
    hold_ramp_s: float = Field(default=1.0, gt=0, description="ramp to the safe posture")


class ZenohConfig(_Section):
    """State, parameters and commands for remote clients (docs/zenoh-api.md)."""

    enabled: bool = True
    mode: Literal["peer", "client"] = Field(default="peer", description="client: connect to a zenohd router")
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    connect: list[str] = Field(default_factory=list)
    config_file: str | None = Field(default=None, description="a Zenoh JSON5 config (TLS, user/password), "
                                    "applied first; the keys above override it")
    state_decimation: int = Field(default=1, ge=1, description="publish state every N-th cycle")
    controller_hz: float = Field(default=10.0, gt=0, le=100, description="rate of the C matrix messages")
    read_only: bool = Field(default=False, description="params and cmd answer gets but refuse changes")


class ProcessConfig(_Section):
    realtime_priority: int | None = Field(default=None, ge=1, le=99,
                                          description="SCHED_FIFO priority for the control loop; none: normal")


class BackendConfig(_Section):
    name: str = "sim"
    options: dict[str, Any] = Field(default_factory=dict, description="validated by the chosen backend")


class Config(_Section):
    robot: str = Field(default="arm", pattern=r"^[A-Za-z0-9_-]+$")
    rate_hz: float = Field(default=100.0, gt=0, le=1000)
    seed: int = 0
    backend: BackendConfig = BackendConfig()
    dep: DEPConfig = DEPConfig()
    sensors: Sensors = Sensors()
    safety: SafetyConfig = SafetyConfig()
    zenoh: ZenohConfig = ZenohConfig()
    process: ProcessConfig = ProcessConfig()
    muscles: list[Muscle] = Field(min_length=1)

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

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def muscle_names(self) -> list[str]:
        return [m.name for m in self.muscles]

    def backend_options(self) -> BaseModel:
        """The backend's own options model, validated (ConfigError names backend.options.<key>)."""
        from myod.backend import backend_entry

        try:
            entry = backend_entry(self.backend.name)
        except KeyError as exc:
            raise ConfigError(f"backend.name: {exc.args[0]}") from None
        try:
            return entry.options.model_validate(self.backend.options)
        except ValidationError as exc:
            raise ConfigError(_describe(exc, prefix=("backend", "options"))) from None


def _describe(exc: ValidationError, prefix: tuple = ()) -> str:
    lines = []
    for error in exc.errors():
        loc = prefix + tuple(error["loc"])
        key = "".join(f"[{part}]" if isinstance(part, int) else f".{part}" for part in loc).lstrip(".")
        message = error["msg"].removeprefix("Value error, ")
        if error["type"] == "extra_forbidden":
            message = "unknown key"
        elif error["type"] != "missing":
            message += f" (got {error['input']!r})"
        lines.append(f"{key or 'config'}: {message}")
    return "\n".join(lines)


def parse_config(data: Any, source: str = "config") -> Config:
    """Validate a loaded YAML document, including the backend's own options and muscle set."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping of keys at the top level")
    # Top-level keys starting with "x-" hold YAML anchors for reuse (as in compose files): not config.
    data = {key: value for key, value in data.items() if not str(key).startswith("x-")}
    try:
        config = Config.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_describe(exc)) from None
    config.backend_options()
    from myod.backend import backend_entry

    backend_entry(config.backend.name).check(config)
    return config


def load_config(path: str | Path | None = None) -> Config:
    path = Path(path) if path is not None else DEFAULT_CONFIG
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config ({exc.strerror})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from None
    return parse_config(data, str(path))

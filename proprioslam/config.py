"""One config object for map reconstruction, one section per stage, defaults in the stages.

Each stage owns its config dataclass (next to the algorithm it tunes); this module gathers
them so a whole reconstruction is described by one file, and the config actually used is
written next to every output (``config.json``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from proprioslam.contact import ContactConfig
from proprioslam.contour import ContourConfig
from proprioslam.match import MatchConfig
from proprioslam.motion_model import MotionModelConfig
from proprioslam.occupancy_grid import GridConfig
from proprioslam.self_occupancy import SelfOccupancyConfig
from proprioslam.stable_pose import StablePoseConfig


class ConfigError(ValueError):
    """A config file or value the user gave is wrong; the message is one line."""


@dataclass
class GraphConfig:
    """How the pose graph is built and solved."""

    max_match_span: int = 2  # match stable pose i with i+1 .. i+span (overlapping poses)
    cycle_confirmation: bool = True  # take back gated matches a match triangle agrees with
    robust: str | None = "huber"  # robust kernel on match factors (None, huber, cauchy, ...)
    robust_k: float = 1.345
    # the same kernel on an odometry step that a cycle-confirmed match of span 1 measures: the
    # cycle says that step slipped, so the step must not outweigh the matches that agree
    robust_slipped_odometry: bool = True
    method: str = "lm"  # "lm" (batch Levenberg-Marquardt) or "isam2"
    prior_sigma_xy: float = 1e-4
    prior_sigma_theta: float = 1e-5

    def __post_init__(self) -> None:
        from proprioslam.pose_graph import ROBUST_KERNELS

        if self.method not in ("lm", "isam2"):
            raise ValueError(f"unknown graph method {self.method!r}: 'lm' or 'isam2'")
        if self.robust is not None and self.robust not in ROBUST_KERNELS:
            raise ValueError(
                f"unknown robust kernel {self.robust!r}: null or one of {', '.join(ROBUST_KERNELS)}"
            )


def _typed(value: Any, hint: Any) -> Any:
    """``value`` as the field type ``hint`` wants it (JSON lists become tuples), or TypeError.

    Why: a config file is typed by hand; a string where a number belongs must fail when the
    config is read, in one line, not as a traceback in the middle of a run.
    """
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _typed(value, inner)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise TypeError("a list")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_typed(v, args[0]) for v in value)
        if len(value) != len(args):
            raise TypeError(f"a list of {len(args)}")
        return tuple(_typed(v, a) for v, a in zip(value, args, strict=True))
    if hint is bool:
        if not isinstance(value, bool):
            raise TypeError("true or false")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise TypeError("an integer")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise TypeError("a number")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise TypeError("a string")
        return value
    return value


def _describe(hint: Any) -> str:
    names = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}
    args = typing.get_args(hint)
    if typing.get_origin(hint) in (typing.Union, types.UnionType) and type(None) in args:
        (inner,) = [a for a in args if a is not type(None)]
        return f"{_describe(inner)} or null"
    if typing.get_origin(hint) is tuple:
        return "a list of numbers" if args and args[-1] is not Ellipsis else "a list of lists"
    return names.get(hint, str(hint))


@dataclass
class MapConfig:
    """Everything that tunes `proprioslam map`."""

    motion_model: MotionModelConfig = field(default_factory=MotionModelConfig)
    stable_pose: StablePoseConfig = field(default_factory=StablePoseConfig)
    contour: ContourConfig = field(default_factory=ContourConfig)
    match: MatchConfig = field(default_factory=MatchConfig)
    graph: GraphConfig = field(default_factory=GraphConfig)
    self_occupancy: SelfOccupancyConfig = field(default_factory=SelfOccupancyConfig)
    contact: ContactConfig = field(default_factory=ContactConfig)
    grid: GridConfig = field(default_factory=GridConfig)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> MapConfig:
        """Build from nested dicts; unknown sections or keys are an error, not ignored."""
        if not isinstance(data, dict):
            raise ConfigError("config must be a table of sections")
        sections = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - set(sections))
        if unknown:
            raise ConfigError(f"unknown config section(s): {', '.join(unknown)}")
        built = {}
        for name, f in sections.items():
            section_cls = f.default_factory  # type: ignore[misc]
            values = data.get(name, {})
            if not isinstance(values, dict):
                raise ConfigError(f"config section [{name}] must be a table")
            known = {sf.name for sf in dataclasses.fields(section_cls)}
            bad = sorted(set(values) - known)
            if bad:
                raise ConfigError(f"unknown key(s) in [{name}]: {', '.join(bad)}")
            hints = typing.get_type_hints(section_cls)
            typed = {}
            for key, value in values.items():
                try:
                    typed[key] = _typed(value, hints[key])
                except TypeError:
                    raise ConfigError(
                        f"bad value in [{name}]: {key} must be {_describe(hints[key])}, "
                        f"got {value!r}"
                    ) from None
                if isinstance(typed[key], float) and math.isnan(typed[key]):
                    raise ConfigError(f"bad value in [{name}]: {key} must not be NaN")
            try:
                built[name] = section_cls(**typed)
            except (TypeError, ValueError) as exc:
                raise ConfigError(f"bad value in [{name}]: {exc}") from None
        return cls(**built)


def load_config(path: str | Path | None) -> MapConfig:
    """Read a JSON or TOML config file (sections as in `MapConfig`); None gives defaults."""
    if path is None:
        return MapConfig()
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    text = path.read_text()
    try:
        data = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"cannot parse config {path}: {exc}") from None
    return MapConfig.from_dict(data)

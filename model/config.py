"""Checkpoint configuration: the public Meta Motivo `config.json`, parsed into strict dataclasses.

Missing fields fall back to the reference defaults and unknown fields are ignored (the public layout grows
over time), but every value that is present is type- and range-checked, and an unknown architecture name is an
error: a silently wrong network is worse than a refusal.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal, get_args, get_origin, get_type_hints

ArchitectureName = Literal["simple", "residual"]


class ConfigError(ValueError):
    """A config.json that does not describe a model this package can build."""


@dataclass(frozen=True)
class BackwardConfig:
    hidden_dim: int = 256
    hidden_layers: int = 2
    norm: bool = True


@dataclass(frozen=True)
class ForwardConfig:
    hidden_dim: int = 1024
    model: ArchitectureName = "simple"
    hidden_layers: int = 1
    embedding_layers: int = 2
    num_parallel: int = 2
    ensemble_mode: Literal["batch"] = "batch"


@dataclass(frozen=True)
class ActorConfig:
    hidden_dim: int = 1024
    model: ArchitectureName = "simple"
    hidden_layers: int = 1
    embedding_layers: int = 2


@dataclass(frozen=True)
class ArchiConfig:
    z_dim: int = 100
    norm_z: bool = True
    f: ForwardConfig = field(default_factory=ForwardConfig)
    b: BackwardConfig = field(default_factory=BackwardConfig)
    actor: ActorConfig = field(default_factory=ActorConfig)


@dataclass(frozen=True)
class ModelConfig:
    obs_dim: int
    action_dim: int
    archi: ArchiConfig = field(default_factory=ArchiConfig)
    norm_obs: bool = True
    seq_length: int = 8
    actor_std: float = 0.2
    inference_batch_size: int = 500_000

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, raw: Any, source: str = "config") -> ModelConfig:
        """Parse a config mapping; `source` names the file in error messages."""
        config = _parse(cls, raw, source)
        _check_sizes(config, source)
        return config


def _parse(cls: type, raw: Any, where: str) -> Any:
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: expected an object, got {type(raw).__name__}")
    hints = get_type_hints(cls)
    values = {}
    for f in dataclasses.fields(cls):
        key = f"{where}.{f.name}"
        if f.name not in raw:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(f"{key}: required field is missing")
            continue
        values[f.name] = _parse_value(hints[f.name], raw[f.name], key)
    return cls(**values)


def _parse_value(hint: Any, value: Any, key: str) -> Any:
    if dataclasses.is_dataclass(hint):
        return _parse(hint, value, key)
    if get_origin(hint) is Literal:
        allowed = get_args(hint)
        if value not in allowed:
            raise ConfigError(f"{key}: unknown value {value!r}, expected one of {list(allowed)}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ConfigError(f"{key}: expected a positive integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value < 0:
            raise ConfigError(f"{key}: expected a non-negative number, got {value!r}")
        return float(value)
    raise TypeError(f"unsupported config field type {hint!r}")  # a bug here, not in the file


def _check_sizes(config: ModelConfig, source: str) -> None:
    # Both embeddings emit hidden_dim / 2 features that the trunk concatenates back to hidden_dim.
    for name in ("f", "actor"):
        hidden = getattr(config.archi, name).hidden_dim
        if hidden % 2:
            raise ConfigError(f"{source}.archi.{name}.hidden_dim: must be even, got {hidden}")
        layers = getattr(config.archi, name).embedding_layers
        if layers < 2:
            raise ConfigError(f"{source}.archi.{name}.embedding_layers: must be at least 2, got {layers}")

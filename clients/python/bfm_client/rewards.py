"""`R`: rewards written like the library (`R.move(speed=2) * R.raise_arms("high", "high")`) that become JSON specs.

`a * b` is a product, `a + b` a sum, `0.5 * a` a weight (a product's weights are exponents, a sum's
coefficients), and `R.min / R.max / R.geometric / R.sum / R.product` take any number of terms. `.spec()` is the
JSON the server takes (see `sim/rewards.py`): `{"name", "params"}` or `{"combine", "terms": [{"weight", ...}]}`,
weights and params written only where they are not the defaults. The server validates names and values.
"""

from __future__ import annotations

import numbers
from typing import Any

# The library's rewards and the order of their parameters (for positional arguments), as GET /model's
# `reward_details` lists them; a test checks this table against the server. `R.term` reaches any other name.
PARAMS: dict[str, tuple[str, ...]] = {
    "stand": (),
    "walk": (),
    "run": (),
    "move": ("speed", "angle"),
    "raise_arms": ("left", "right"),
    "crouch": ("head_height", "margin"),
    "sit": ("pelvis_height", "head_height", "margin"),
    "lie_down": ("face", "max_height"),
    "spin": ("speed",),
    "jump": ("height", "velocity"),
    "head_height": ("low", "high", "margin"),
    "hands_height": ("low", "high", "margin"),
    "still": ("margin",),
}
COMBINES = ("sum", "product", "min", "max", "geometric")


def _weight(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"a reward weight is a number, got {type(value).__name__}")
    return float(value)


def _plain(value: Any) -> Any:
    return value.item() if hasattr(value, "item") and not isinstance(value, (str, bytes)) else value


class Reward:
    """A reward spec under construction; immutable, combined with * + - and numbers."""

    def __init__(self, node: dict[str, Any], weight: float = 1.0) -> None:
        self._node = node  # {"name", "params"?} or {"combine", "terms": [Reward, ...]}
        self.weight = weight

    def _term(self) -> dict[str, Any]:
        node = dict(self._node)
        if "terms" in node:
            node["terms"] = [t._term() for t in node["terms"]]
        return node if self.weight == 1.0 else {"weight": self.weight, **node}

    def spec(self) -> dict[str, Any]:
        """The JSON spec; a weight on the whole reward becomes a one-term sum (a bare spec has no weight)."""
        if self.weight == 1.0:
            return self._term()
        return {"combine": "sum", "terms": [self._term()]}

    def _parts(self, combine: str) -> list[Reward]:
        # Unweighted compositions of the same kind flatten: a * b * c is one product of three terms.
        if self._node.get("combine") == combine and self.weight == 1.0:
            return list(self._node["terms"])
        return [self]

    def __mul__(self, other: Any) -> Reward:
        if isinstance(other, Reward):
            return combine("product", *self._parts("product"), *other._parts("product"))
        return Reward(self._node, self.weight * _weight(other))

    def __rmul__(self, other: Any) -> Reward:
        return Reward(self._node, self.weight * _weight(other))

    def __add__(self, other: Reward) -> Reward:
        if not isinstance(other, Reward):
            return NotImplemented
        return combine("sum", *self._parts("sum"), *other._parts("sum"))

    def __neg__(self) -> Reward:
        return Reward(self._node, -self.weight)

    def __sub__(self, other: Reward) -> Reward:
        return self + (-other) if isinstance(other, Reward) else NotImplemented

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Reward) and self.spec() == other.spec()

    def __hash__(self) -> int:
        return hash(repr(self))

    def __repr__(self) -> str:
        return f"Reward({self.spec()!r})"


def term(name: str, /, **params: Any) -> Reward:
    """A library reward by name with keyword parameters (any name the server knows)."""
    node: dict[str, Any] = {"name": name}
    if params:
        node["params"] = {k: _plain(v) for k, v in params.items()}
    return Reward(node)


def combine(how: str, *terms: Reward) -> Reward:
    if how not in COMBINES:
        raise ValueError(f"unknown combine {how!r}; allowed: {list(COMBINES)}")
    if not terms or not all(isinstance(t, Reward) for t in terms):
        raise TypeError(f"R.{how} takes one or more rewards")
    return Reward({"combine": how, "terms": list(terms)})


class _Builder:
    """`R.<name>(*params, **params)` for every library reward, and the compositions."""

    term = staticmethod(term)

    def __getattr__(self, name: str):
        if name in COMBINES:
            return lambda *terms: combine(name, *terms)
        if name not in PARAMS:
            raise AttributeError(f"unknown reward {name!r}; known: {sorted(PARAMS)} (R.term(name, ...) for others)")

        def build(*args: Any, **params: Any) -> Reward:
            order = PARAMS[name]
            if len(args) > len(order):
                raise TypeError(f"R.{name} takes at most {len(order)} positional parameters {order}, got {len(args)}")
            clash = sorted(set(order[: len(args)]) & set(params))
            if clash:
                raise TypeError(f"R.{name}: {clash} given twice")
            return term(name, **dict(zip(order, args, strict=False)), **params)

        build.__name__ = build.__qualname__ = name
        return build

    def __dir__(self) -> list[str]:
        return [*PARAMS, *COMBINES, "term"]


R = _Builder()


def as_spec(reward: Reward | str | dict[str, Any]) -> str | dict[str, Any]:
    """What a `reward=` argument sends: a builder's spec, a name or a spec dict as given."""
    if isinstance(reward, Reward):
        return reward.spec()
    if isinstance(reward, (str, dict)):
        return reward
    raise TypeError(f"a reward is an R expression, a name or a spec dict, got {type(reward).__name__}")

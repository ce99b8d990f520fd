"""What a component config (the EA's, the learner's, the surrogate's, the interaction mode's) is: a frozen
dataclass that checks its own fields when it is made, so an invalid one cannot exist; and the one way any config
refuses a value, naming the field, the value and what is allowed."""
from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Component:
    """Base of the component configs. ``key`` is the ``Config`` field that holds one (``config.ea``), which its
    error messages name; a subclass checks its own fields in ``__post_init__`` with the helpers below, and
    ``Config`` checks the rules between components."""
    key = ""          # set by each subclass: the Config field that holds it

    def replace(self, **kw):
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(kw) - names)
        if unknown:
            raise ValueError(f"unknown config field(s) {', '.join(f'{self.key}.{k}' for k in unknown)}: "
                             f"{self.key} has {', '.join(sorted(names))}")
        return dataclasses.replace(self, **kw)

    def to_dict(self) -> dict:
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
                for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, d: dict):
        fields = {f.name: f for f in dataclasses.fields(cls)}
        d = {k: (tuple(v) if isinstance(v, list) and k in fields and isinstance(fields[k].default, tuple) else v)
             for k, v in d.items()}
        return cls().replace(**d)


def need(ok: bool, field: str, value, allowed: str) -> None:
    """``config.<field> = <value> is not allowed: <field> must be <allowed>`` unless ``ok``."""
    if not ok:
        raise ValueError(f"config.{field} = {value!r} is not allowed: {field} must be {allowed}")


def is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def need_choice(component, prefix: str, name: str, choices: tuple) -> None:
    v = getattr(component, name)
    need(v in choices, f"{prefix}.{name}", v, f"one of {choices}")


def need_ints(component, prefix: str, names: tuple, minimum: int) -> None:
    for name in names:
        v = getattr(component, name)
        need(is_int(v) and v >= minimum, f"{prefix}.{name}" if prefix else name, v, f"an integer >= {minimum}")


def need_bools(component, prefix: str, names: tuple) -> None:
    for name in names:
        v = getattr(component, name)
        need(isinstance(v, bool), f"{prefix}.{name}" if prefix else name, v, "True or False")


def need_widths(component, prefix: str, names: tuple) -> None:
    for name in names:
        v = getattr(component, name)
        need(isinstance(v, tuple) and len(v) >= 1 and all(is_int(w) and w >= 1 for w in v), f"{prefix}.{name}", v,
             "a non-empty tuple of integers >= 1")

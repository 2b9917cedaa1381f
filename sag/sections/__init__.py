"""Configuration sections: one frozen dataclass per role, read by :mod:`sag.config`.

Choice fields are ``Literal[...]`` annotations, the one place their choices are written:
:func:`check_choices` (each section's ``__post_init__``) and the loader both read them.
"""

from __future__ import annotations

import dataclasses
import typing


def choices(tp: object) -> tuple:
    """The values of a ``Literal[...]`` type."""
    return typing.get_args(tp)


def check_choices(obj: object) -> None:
    """Refuse a value outside its field's ``Literal[...]`` choices, naming class and field."""
    hints = typing.get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        tp = hints.get(f.name)
        if typing.get_origin(tp) is typing.Literal:
            value = getattr(obj, f.name)
            if value not in typing.get_args(tp):
                raise ValueError(
                    f"{type(obj).__name__}.{f.name} must be one of {typing.get_args(tp)}, " f"got {value!r}"
                )

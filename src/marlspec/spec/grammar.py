"""The event grammar of spec v1 as data.

This is the single source of the event order: :mod:`marlspec.checks.order` compiles it into an
automaton, and :func:`render` prints it in the notation of the spec document (a test compares the
two). Each production also names the scope of the events written directly in it, which fixes
the indices those events carry.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Final, TypeAlias

from marlspec.contracts.events import Event, Scope

__all__ = [
    "GRAMMAR",
    "PRODUCTION_SCOPES",
    "START",
    "Alt",
    "Expr",
    "Opt",
    "Ref",
    "Seq",
    "Star",
    "Sym",
    "render",
]


@dataclass(frozen=True, slots=True)
class Sym:
    """One event."""

    event: Event


@dataclass(frozen=True, slots=True)
class Ref:
    """A reference to another production."""

    name: str


@dataclass(frozen=True, slots=True)
class Seq:
    """Items in order."""

    items: tuple[Expr, ...]


@dataclass(frozen=True, slots=True)
class Alt:
    """Exactly one of the options."""

    options: tuple[Expr, ...]


@dataclass(frozen=True, slots=True)
class Opt:
    """Zero or one."""

    item: Expr


@dataclass(frozen=True, slots=True)
class Star:
    """Zero or more."""

    item: Expr


Expr: TypeAlias = Sym | Ref | Seq | Alt | Opt | Star

_E = Event
START: Final = "run"

GRAMMAR: Final[MappingProxyType[str, Expr]] = MappingProxyType(
    {
        "run": Seq(
            (
                Sym(_E.TRAIN_START),
                Star(Ref("episode")),
                Opt(Sym(_E.EXCEPTION)),
                Sym(_E.TRAIN_END),
            )
        ),
        "episode": Seq(
            (
                Sym(_E.EPISODE_START),
                Alt(
                    (
                        Seq((Sym(_E.RESET), Star(Ref("step")), Opt(Ref("failed_step")))),
                        Sym(_E.EXCEPTION),
                    )
                ),
                Sym(_E.EPISODE_END),
                Sym(_E.FLUSH),
            )
        ),
        "step": Seq((Sym(_E.BEFORE_STEP), Sym(_E.AFTER_STEP))),
        "failed_step": Seq((Sym(_E.BEFORE_STEP), Sym(_E.EXCEPTION))),
    }
)
"""Productions in document order; ``run`` is the start symbol."""

PRODUCTION_SCOPES: Final[MappingProxyType[str, Scope]] = MappingProxyType(
    {"run": Scope.RUN, "episode": Scope.EPISODE, "step": Scope.STEP, "failed_step": Scope.STEP}
)
"""The scope of the events written directly in each production."""


def _render(expr: Expr, *, top: bool = False) -> str:
    match expr:
        case Sym(event):
            return event.value
        case Ref(name):
            return name
        case Seq(items):
            body = " ".join(_render(i) for i in items)
            return body if top else f"( {body} )"
        case Alt(options):
            return "( " + " | ".join(_render(o, top=True) for o in options) + " )"
        case Opt(item):
            return f"[{_render(item, top=True)}]"
        case Star(item):
            return _render(item) + "*"
    raise TypeError(f"not a grammar expression: {expr!r}")


def render() -> str:
    """The grammar in the notation of DESIGN.md and the spec, one production per line."""
    width = max(len(name) for name in GRAMMAR)
    return "\n".join(
        f"{name.ljust(width)} := {_render(expr, top=True)}" for name, expr in GRAMMAR.items()
    )

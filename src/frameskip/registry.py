"""Strategies of one kind chosen by name (selection, progress prior, VAC encoder).

A :class:`Registry` maps names to strategies; an unknown name raises ``ValueError`` listing
the valid ones, so a config key, a command-line option and a Python argument all fail the
same way::

    PRIORS = Registry("importance.tpi_prior")

    @PRIORS.register("gaussian")
    def gaussian(cfg, stage_progress=None): ...

    PRIORS["gaussian"]     # the function
    PRIORS.names()         # ("gaussian", ...), in registration order
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Generic, TypeVar

T = TypeVar("T")


class Registry(Generic[T]):
    """Named strategies of one ``kind`` (the word used in error messages).

    ``also`` lists names that are valid where the registry is consulted but handled
    elsewhere (e.g. ``off``); they appear in the error message only.
    """

    def __init__(self, kind: str, also: tuple[str, ...] = ()) -> None:
        self.kind = kind
        self.also = also
        self._items: dict[str, T] = {}

    def register(self, name: str) -> Callable[[T], T]:
        """Decorator: ``@REGISTRY.register("name")`` adds the decorated object under ``name``."""

        def add(item: T) -> T:
            if name in self._items:
                raise ValueError(f"{self.kind} {name!r} is registered twice")
            self._items[name] = item
            return item

        return add

    def names(self) -> tuple[str, ...]:
        return tuple(self._items)

    def check(self, name: object) -> str:
        """``name`` if it is registered, else ``ValueError`` listing the valid names."""
        if not isinstance(name, str) or name not in self._items:
            valid = ", ".join((*self._items, *self.also))
            raise ValueError(f"unknown {self.kind} {name!r}; valid: {valid}")
        return name

    def __getitem__(self, name: str) -> T:
        return self._items[self.check(name)]

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and name in self._items

    def __iter__(self) -> Iterator[str]:
        return iter(self._items)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}: {', '.join(self._items)})"

"""A registry of named parts whose modules are imported on first use.

Encoders, policy backends and recipe kinds are chosen by name; their modules are heavy
(LeRobot, transformers), so each name maps to the module that registers it and is
imported only when that name is asked for.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

from frtc_data.errors import FrtcUserError, did_you_mean


class LazyRegistry[T]:
    """``name -> T``, filled by ``register(name)`` when a name's module is imported."""

    def __init__(self, what: str, modules: dict[str, str]) -> None:
        self.what = what  # how users call a part, for messages ("encoder", "recipe kind")
        self.modules = modules  # name -> module that registers it
        self._entries: dict[str, T] = {}

    def names(self) -> list[str]:
        """Every known name."""
        return sorted(self.modules)

    def register(self, name: str) -> Callable[[T], T]:
        """Decorator storing its argument under ``name``."""

        def wrap(entry: T) -> T:
            self._entries[name] = entry
            return entry

        return wrap

    def get(self, name: str) -> T:
        """The entry ``name``, importing its module on first use; a user error if unknown."""
        if name not in self._entries:
            module = self.modules.get(name)
            if module is None:
                raise FrtcUserError(
                    f"unknown {self.what} '{name}'{did_you_mean(name, self.modules)}; "
                    f"choose one of {', '.join(self.names())}"
                )
            try:
                importlib.import_module(module)
            except ModuleNotFoundError as err:
                if err.name is not None and not module.startswith(err.name):
                    raise
                raise FrtcUserError(
                    f"{self.what} '{name}' is not available in this install ({module} is missing)"
                ) from err
            if name not in self._entries:
                raise FrtcUserError(f"{module} does not register the {self.what} '{name}'")
        return self._entries[name]

"""Registry of BO methods: a new method is one new module here with a ``@register`` class."""

from __future__ import annotations

import importlib

from dogbo.bo.methods.base import Method, SettingData, TrialResult

_REGISTRY: dict[str, type[Method]] = {}
_MODULES = ("se", "dog", "adjusted_dog", "cost_prior", "ite")


def register(cls: type[Method]) -> type[Method]:
    if not cls.name or cls.name in _REGISTRY:
        raise ValueError(f"method name {cls.name!r} is empty or taken")
    _REGISTRY[cls.name] = cls
    return cls


def _load() -> None:
    for mod in _MODULES:
        importlib.import_module(f"dogbo.bo.methods.{mod}")


def get(name: str) -> type[Method]:
    """The method class registered as ``name``."""
    _load()
    if name in _REGISTRY:
        return _REGISTRY[name]
    raise ValueError(f"unknown method {name!r}; allowed: {', '.join(_REGISTRY)}")


def available() -> list[str]:
    _load()
    return sorted(_REGISTRY)


__all__ = ["Method", "SettingData", "TrialResult", "register", "get", "available"]

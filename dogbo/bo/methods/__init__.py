"""Registry of BO methods: a new method is one new module here with a ``@register`` class."""

from __future__ import annotations

import importlib
import inspect

from dogbo.bo.methods.base import Method, SettingData, TrialResult

_REGISTRY: dict[str, type[Method]] = {}
_MODULES = ("se", "dog", "adjusted_dog", "cost_prior", "ite", "random_search")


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


def create(name: str, data: SettingData, options: dict | None = None) -> Method:
    """An instance of method ``name``; unknown options fail with the method's allowed ones."""
    cls = get(name)
    options = dict(options or {})
    params = inspect.signature(cls.__init__).parameters
    if not any(p.kind is p.VAR_KEYWORD for p in params.values()):
        allowed = [n for n in params if n not in ("self", "data")]
        unknown = sorted(set(options) - set(allowed))
        if unknown:
            raise ValueError(f"method {name!r} has no option(s) {unknown}; allowed: {', '.join(allowed) or 'none'}")
    return cls(data, **options)


def available() -> list[str]:
    _load()
    return sorted(_REGISTRY)


__all__ = ["Method", "SettingData", "TrialResult", "register", "get", "create", "available"]

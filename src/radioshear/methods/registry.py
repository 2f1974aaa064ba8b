"""Shape methods by name.

Built-in methods are listed here as ``name -> "module:Class"`` and imported only when asked
for, so a method's heavy dependencies (torch, numba) load only when it is used.  Methods of
other packages register themselves with :func:`register`.
"""

from __future__ import annotations

import importlib

from ..errors import ConfigError

__all__ = ["register", "get_method", "available_methods"]

_BUILTIN = {
    "moments": "radioshear.methods.moments:MomentsMethod",
    "supercals": "radioshear.methods.supercals:SuperCALS",
    "lensfit": "radioshear.methods.lensfit:LensFit",
    "deepshape": "radioshear.methods.deepshape:DeepShape",
}
_REGISTERED: dict[str, type] = {}


def register(name: str):
    """Class decorator: make a :class:`~radioshear.methods.base.ShapeMethod` findable."""

    def deco(cls):
        cls.name = name
        _REGISTERED[name] = cls
        return cls

    return deco


def available_methods() -> list[str]:
    """Names of every method (built in and registered), sorted."""
    return sorted(set(_BUILTIN) | set(_REGISTERED))


def method_class(name: str) -> type:
    """The class of the method called ``name`` (imported on first use).

    Raises
    ------
    ConfigError
        ``name`` is not a method (named ``method``).
    """
    if isinstance(name, str) and name in _REGISTERED:
        return _REGISTERED[name]
    if not isinstance(name, str) or name not in _BUILTIN:
        raise ConfigError("method", name, f"one of {', '.join(available_methods())}")
    module, cls = _BUILTIN[name].split(":")
    return getattr(importlib.import_module(module), cls)


def get_method(name: str, **options):
    """An instance of the method called ``name`` (options passed to its constructor)."""
    return method_class(name)(**options)

"""The methods by name: ``clik.method.name`` selects one of the registered methods."""

from cclik_drake.core.methods.base import Method
from cclik_drake.exceptions import ConfigError

__all__ = ["get_method", "method_names", "register_method", "unregister_method"]

_METHODS: dict[str, Method] = {}


def register_method(method: Method) -> Method:
    """Make ``method`` selectable as ``clik.method.name = method.name``.

    Raises:
        ConfigError: The name is empty or taken.
    """
    if not method.name or method.name in _METHODS:
        raise ConfigError(f"cannot register a method named {method.name!r}: "
                          f"{'taken' if method.name else 'empty name'}")
    _METHODS[method.name] = method
    return method


def unregister_method(name: str) -> None:
    """Remove a registered method (for tests registering their own)."""
    _METHODS.pop(name, None)


def method_names() -> tuple[str, ...]:
    """The registered method names, in registration order."""
    return tuple(_METHODS)


def get_method(name: str) -> Method:
    """The method registered as ``name``.

    Raises:
        ConfigError: No method is registered under ``name``.
    """
    method = _METHODS.get(name)
    if method is None:
        raise ConfigError(f"unknown method name {name!r}; expected one of "
                          f"{', '.join(_METHODS)}")
    return method

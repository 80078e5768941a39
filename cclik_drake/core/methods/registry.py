"""The methods by name and by config class.

``clik.method.name`` selects a method by name; the YAML tag of a config (``!HybridMethod``)
selects it by its config class. :func:`register_method` adds a method that
``clik_step`` runs; :func:`register_method_config` adds a name and config class only, for
a method another system runs (``drake_diffik``). Listeners added with
:func:`add_registry_listener` are told of every change (the scenario's config refreshes
the YAML choices of ``clik.method`` this way).
"""

import dataclasses
from collections.abc import Callable

from cclik_drake.core.methods.base import Method, MethodParams
from cclik_drake.exceptions import ConfigError

__all__ = [
    "add_registry_listener",
    "get_method",
    "method_config_class",
    "method_config_classes",
    "method_names",
    "register_method",
    "register_method_config",
    "selectable_method_names",
    "unregister_method",
]

_METHODS: dict[str, Method] = {}
_CONFIGS: dict[str, type[MethodParams]] = {}
_LISTENERS: list[Callable[[], None]] = []


def _camel(name: str) -> str:
    return "".join(part[:1].upper() + part[1:] for part in name.split("_"))


def _unknown(name: str) -> ConfigError:
    return ConfigError(f"unknown method name {name!r}; expected one of "
                       f"{', '.join(_CONFIGS)}")


def register_method_config(name: str, config_class: type[MethodParams]) -> type[MethodParams]:
    """Make ``name`` (and the YAML tag ``!{config_class.__name__}``) selectable.

    For a method that ``clik_step`` does not run (:func:`register_method` calls this for
    the ones it does).

    Raises:
        ConfigError: The name is empty or taken, the class is no :class:`MethodParams`
            dataclass, or it (or its class name, the tag) is taken.
    """
    if not name or name in _CONFIGS:
        raise ConfigError(f"cannot register a method named {name!r}: "
                          f"{'taken' if name else 'empty name'}")
    if not (isinstance(config_class, type) and issubclass(config_class, MethodParams)
            and dataclasses.is_dataclass(config_class)):
        raise ConfigError(f"method {name!r}: config_class must be a MethodParams dataclass, "
                          f"got {config_class!r}")
    tags = {cls.__name__: other for other, cls in _CONFIGS.items()}
    if config_class.__name__ in tags:
        raise ConfigError(f"method {name!r}: the config class (tag !{config_class.__name__}) "
                          f"is taken by method {tags[config_class.__name__]!r}")
    config_class.registered_name = name
    _CONFIGS[name] = config_class
    _notify()
    return config_class


def register_method(method: Method) -> Method:
    """Make ``method`` selectable as ``clik.method.name = method.name`` and by the tag of
    its config class (an empty ``{Name}Method`` config made here when it has none).

    Raises:
        ConfigError: As :func:`register_method_config`.
    """
    if not method.name or method.name in _CONFIGS:
        raise ConfigError(f"cannot register a method named {method.name!r}: "
                          f"{'taken' if method.name else 'empty name'}")
    config_class = method.config_class
    if config_class is None:
        config_class = dataclasses.make_dataclass(f"{_camel(method.name)}Method", [],
                                                  bases=(MethodParams,))
        config_class.__doc__ = f"Method ``{method.name}``'s config (no own parameters)."
        config_class.__module__ = type(method).__module__
    register_method_config(method.name, config_class)
    _METHODS[method.name] = method
    return method


def unregister_method(name: str) -> None:
    """Remove a registered method or method config (for tests registering their own)."""
    _METHODS.pop(name, None)
    config_class = _CONFIGS.pop(name, None)
    if config_class is not None:
        config_class.registered_name = ""
        _notify()


def add_registry_listener(listener: Callable[[], None]) -> None:
    """Call ``listener()`` now and after every registration change."""
    _LISTENERS.append(listener)
    listener()


def _notify() -> None:
    for listener in _LISTENERS:
        listener()


def method_names() -> tuple[str, ...]:
    """The names of the methods ``clik_step`` runs, in registration order."""
    return tuple(_METHODS)


def selectable_method_names() -> tuple[str, ...]:
    """Every valid ``clik.method.name`` (:func:`method_names` and the method configs of
    other systems), in registration order."""
    return tuple(_CONFIGS)


def method_config_classes() -> tuple[type[MethodParams], ...]:
    """The config classes of :func:`selectable_method_names`, in the same order."""
    return tuple(_CONFIGS.values())


def method_config_class(name: str) -> type[MethodParams]:
    """The config class of the method named ``name``.

    Raises:
        ConfigError: No method is registered under ``name`` (naming the valid ones).
    """
    config_class = _CONFIGS.get(name)
    if config_class is None:
        raise _unknown(name)
    return config_class


def get_method(name: str) -> Method:
    """The method registered as ``name``.

    Raises:
        ConfigError: No method ``clik_step`` runs is registered under ``name``.
    """
    method = _METHODS.get(name)
    if method is None:
        raise ConfigError(f"unknown method name {name!r}; expected one of "
                          f"{', '.join(_METHODS)}")
    return method

"""The functions a worker process may run, by name: registered with :func:`task`, resolved in the worker.

A task travels to a worker as its registered name and the module that
defines it (:func:`reference`); the worker imports that module, which
registers the task, and looks the name up (:func:`resolve`). Only registered
functions run in a worker: a mistyped name is refused with the names known.
"""
from __future__ import annotations

import importlib
from typing import Any, Callable, Dict, Tuple

#: task name -> function
REGISTRY: Dict[str, Callable[..., Any]] = {}


def task(name: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Register the decorated function as the worker task ``name``; keyword arguments and its
    return value must be JSON-able."""
    def register(fn: Callable[..., Any]) -> Callable[..., Any]:
        known = REGISTRY.get(name)
        if known is not None and (known.__module__, known.__qualname__) != (fn.__module__, fn.__qualname__):
            raise ValueError(f"task {name!r}: registered twice ({known.__module__}.{known.__qualname__}, "
                             f"{fn.__module__}.{fn.__qualname__})")
        REGISTRY[name] = fn
        fn.task_name = name
        return fn
    return register


def reference(fn: Callable[..., Any]) -> Tuple[str, str]:
    """(name, defining module) of a registered task, as it travels to a worker."""
    name = getattr(fn, "task_name", None)
    if name is None or REGISTRY.get(name) is not fn:
        raise TypeError(f"{getattr(fn, '__qualname__', fn)!r} is not a registered task (cosim.runtime.tasks.task)")
    return name, fn.__module__


def resolve(name: str, module: str) -> Callable[..., Any]:
    """The task ``name``, after importing ``module`` (which registers it); ValueError if unknown."""
    importlib.import_module(module)
    fn = REGISTRY.get(name)
    if fn is None:
        raise ValueError(f"unknown task {name!r} (module {module}); known: {', '.join(sorted(REGISTRY)) or 'none'}")
    return fn

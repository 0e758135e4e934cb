"""Agent classes by name, filled by each agent module as it is imported, so that shared
code (checkpoint loading, the CLI) finds a class without importing any one method."""

from __future__ import annotations

#: ``imle train --agent NAME`` -> class.
AGENT_CLASSES: dict[str, type] = {}


def register_agent(name: str):
    """Class decorator: make an agent class known as ``name`` (and by its class name)."""

    def register(cls: type) -> type:
        AGENT_CLASSES[name] = cls
        return cls

    return register


def agent_class_named(class_name: str, module: str | None = None) -> type | None:
    """The registered class whose ``__name__`` is ``class_name`` (a checkpoint's
    ``agent_class``). ``module``: the module that defines it (checkpoints record it), which
    is imported to register it; without one (older checkpoints) the package face is
    imported, which registers the built-in agents."""
    import importlib

    if module:
        try:
            importlib.import_module(module)
        except ImportError:
            pass  # a module moved or renamed since: fall back to the built-ins
    found = _named(class_name)
    if found is None:
        importlib.import_module("imle_agents")
        found = _named(class_name)
    return found


def checkpoint_agent_class(meta: dict, role: str = "") -> type | None:
    """The class a checkpoint's ``meta`` names (``role="base_"``: a fine-tuned agent's
    base agent)."""
    return agent_class_named(meta.get(f"{role}agent_class"), meta.get(f"{role}agent_module"))


def _named(class_name: str) -> type | None:
    return next((c for c in AGENT_CLASSES.values() if c.__name__ == class_name), None)

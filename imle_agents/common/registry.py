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


def agent_class_named(class_name: str) -> type | None:
    """The registered class whose ``__name__`` is ``class_name`` (a checkpoint's
    ``agent_class``), importing the built-in agents first."""
    import imle_agents  # noqa: F401  - registers IMLEAgent and the baselines

    return next((c for c in AGENT_CLASSES.values() if c.__name__ == class_name), None)

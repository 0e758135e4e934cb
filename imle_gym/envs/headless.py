"""Offscreen MuJoCo renderers that are freed before MuJoCo's own exit hook.

MuJoCo registers an ``atexit`` hook that terminates the EGL display when its first
renderer is made; a renderer freed after that (by garbage collection at exit) raises
``EGLError`` noise. Exit hooks run last-registered first, so :func:`make_renderer`
registers ours after MuJoCo's and it closes every env that still holds renderers.
"""

from __future__ import annotations

import atexit
import weakref

import mujoco

_OWNERS: weakref.WeakSet = weakref.WeakSet()


def _close_owners() -> None:
    for owner in list(_OWNERS):
        owner.close()


def make_renderer(model: mujoco.MjModel, size: int, owner) -> mujoco.Renderer:
    """A ``size`` x ``size`` renderer for ``model``; ``owner.close()`` frees it at exit."""
    try:
        renderer = mujoco.Renderer(model, size, size)
    except mujoco.FatalError as err:
        raise RuntimeError(
            f"MuJoCo cannot render ({err}). Headless machines need MUJOCO_GL=egl (or "
            "osmesa) set before mujoco is first imported; imle_gym sets it when imported "
            "first and no DISPLAY is set.") from err
    if not _OWNERS:
        atexit.unregister(_close_owners)
        atexit.register(_close_owners)
    _OWNERS.add(owner)
    return renderer


class Renderers:
    """The offscreen renderers of one env's model, one per image size, made on first use
    and freed by :meth:`close` (at the latest at exit, before MuJoCo's EGL teardown)."""

    def __init__(self, model: mujoco.MjModel, owner, flags_off=()) -> None:
        self.model, self.owner, self.flags_off = model, owner, tuple(flags_off)
        self._by_size: dict[int, mujoco.Renderer] = {}

    def render(self, data: mujoco.MjData, size: int, camera):
        if size not in self._by_size:
            self._by_size[size] = make_renderer(self.model, size, self.owner)
        renderer = self._by_size[size]
        renderer.update_scene(data, camera=camera)
        for flag in self.flags_off:
            renderer.scene.flags[flag] = False
        return renderer.render()

    def close(self) -> None:
        for renderer in self._by_size.values():
            renderer.close()
        self._by_size.clear()

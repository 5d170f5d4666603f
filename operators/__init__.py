"""The Blender-facing layer of Implicit Modeling (thin: the logic lives in the engine).

Subpackages, each with one job:

- :mod:`.properties` RNA settings on objects (``Object.implicit``, ``Object.implicit_cache``).
- :mod:`.convert` Blender data <-> engine scene description, engine mesh -> Blender mesh.
- :mod:`.runtime` what runs by itself: the update pipeline, live (depsgraph / undo / load /
  timer) and frame / render handlers, and the one live-state object
  (:data:`.runtime.state.STATE`).
- :mod:`.ops` the operators (``bpy.ops.implicit.*``) by job: add, misc, import/export, bake.
- :mod:`.ui` panels, menus and the viewport overlay.
- :mod:`.demos` ready-made example models (not registered).

:func:`register` registers, in this order (:data:`MODULES`):

1. ``properties``: the property groups and the ``Object.implicit`` /
   ``Object.implicit_cache`` pointers, before anything that reads them;
2. ``runtime``: the ``depsgraph_update_post``, ``load_post``, ``save_pre``, ``undo_post``,
   ``redo_post`` (live), ``frame_change_post``, ``render_init``,
   ``render_complete``, ``render_cancel`` and ``load_post`` (frames) handlers;
3. ``ops``: every ``IMPLICIT_OT_*`` operator (:data:`.ops.CLASSES`);
4. ``ui``: the source list, the panels (parents first), the Shift+A menu and
   File > Import / Export entries, the overlay's draw handler (not in background mode).

:func:`unregister` runs in reverse, then forgets the live state; the live
timer goes with ``runtime``.
"""

import importlib

#: Registration order; unregistration runs in reverse.
MODULES = ("properties", "runtime", "ops", "ui")
_registered = []


def _modules():
    return [importlib.import_module(f"{__package__}.{name}") for name in MODULES]


def register():
    from .runtime.state import STATE

    STATE.clear()
    for module in _modules():
        module.register()
        _registered.append(module)


def unregister():
    from .runtime.state import STATE

    while _registered:
        _registered.pop().unregister()
    STATE.clear()
    STATE.render_finished()
    from ..implicit_addon.jit import threads

    threads.shutdown()  # the kernels' idle worker threads go with the add-on

"""What runs by itself once the add-on is enabled: handlers, the timer, and their state.

- :mod:`.state` :data:`~.state.STATE`, the one object holding what the layer
  remembers between calls (keyed by ``session_uid``; cleared on load and unregister).
- :mod:`.update` one model, once: scene dict -> engine -> mesh -> the model's mesh.
- :mod:`.live` depsgraph / undo / load handlers and the debounce timer (live re-meshing).
- :mod:`.frames` frame-change and render handlers (animation, renders, live velocity).
- :mod:`.cache` where a model's bake cache lives; opening it once per index version.
- :mod:`.handlers` installing ``bpy.app.handlers`` entries without duplicates.
- :mod:`.export_marker` the pass-through modifier that makes Blender's Alembic and USD
  exporters write a live model's every frame (added to models, and to old files on load).
"""

from . import export_marker, frames, live

#: Registered in this order, unregistered in reverse.
MODULES = (live, frames, export_marker)


def register():
    for module in MODULES:
        module.register()


def unregister():
    for module in reversed(MODULES):
        module.unregister()

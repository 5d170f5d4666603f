"""The Blender-facing layer of Implicit Modeling.

Modules, each with one job:

- :mod:`.properties` RNA settings on objects (model, source, group, warp).
- :mod:`.scene_from_blender` Blender objects -> engine scene dict (through a depsgraph).
- :mod:`.mesh_writer` engine :class:`Mesh` -> Blender mesh datablock.
- :mod:`.live` the update pipeline, depsgraph/undo/load handlers, debounce timer.
- :mod:`.metaballs` native Blender metaball family -> scene dict.
- :mod:`.ops` operators (``bpy.ops.implicit.*``).
- :mod:`.ui` panels, source list, Shift+A menu.
- :mod:`.overlay` viewport drawing of skeletons and radii (gpu module).

Registration order matters: properties before anything that reads them,
and unregistration runs in reverse.
"""

import importlib

_MODULE_NAMES = ("properties", "live", "ops", "ui", "overlay", "animation")
_registered = []


def _modules():
    return [importlib.import_module(f"{__package__}.{name}") for name in _MODULE_NAMES]


def register():
    for module in _modules():
        module.register()
        _registered.append(module)


def unregister():
    while _registered:
        _registered.pop().unregister()

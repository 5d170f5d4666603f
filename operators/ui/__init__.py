"""What the artist sees: panels, menus and the viewport overlay.

- :mod:`.panels` the sidebar tab "Implicit" (model, sources, animation & cache),
  the Object properties panel, the source list.
- :mod:`.menus` Shift+A > Implicit, File > Import / Export entries.
- :mod:`.overlay` viewport drawing of skeletons and radii (``gpu``; not in background mode).
- :mod:`.gizmos` the active source's radius ring and weight handle.
"""

from . import gizmos, menus, overlay, panels

#: Registered in this order, unregistered in reverse.
MODULES = (panels, menus, overlay, gizmos)


def register():
    for module in MODULES:
        module.register()


def unregister():
    for module in reversed(MODULES):
        module.unregister()

"""The operators (``bpy.ops.implicit.*``), one module per job.

- :mod:`.add` add a model, a source, a group or a warp; make objects sources.
- :mod:`.misc` Update Now, Convert to Mesh, Select Sources.
- :mod:`.import_export` scene files (JSON) in and out, Blender metaballs in, animation out.
- :mod:`.bake` Bake Animation, Clear Cache and Play Bake (:mod:`.alembic_frame` writes Alembic frames).
- :mod:`.blobs` Join Blobs / Separate Blobs: point empties <-> one multi-blob mesh source.
- :mod:`.common` what they share (active model, poll messages, placing new objects).

Operators that change Blender data are undo-aware (``{'REGISTER', 'UNDO'}``);
those that only write or delete files (bake, clear cache, export animation)
are ``{'REGISTER'}``. Every ``poll`` says why it is greyed out.
"""

import bpy

from . import add, bake, blobs, import_export, misc

#: Every operator class, in registration order.
CLASSES = add.CLASSES + misc.CLASSES + blobs.CLASSES + import_export.CLASSES + bake.CLASSES


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)

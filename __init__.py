"""Implicit Modeling: skeletal implicit surfaces (metaballs, convolution
surfaces, blends, warps) as live Blender meshes.

Entry point of the Blender extension. Nothing happens at import time: the
Blender layer lives in :mod:`.operators` and the bpy-free field engine in
:mod:`.implicit_addon`; :func:`register` wires the former into Blender.
"""


def register():
    from . import operators

    operators.register()


def unregister():
    from . import operators

    operators.unregister()

"""One baked frame to an Alembic file, through Blender's own exporter (the only Alembic writer here).

The frame's engine mesh goes into a temporary object (same materials as the
model, identity transform) that alone is exported, for that one frame, with
``wm.alembic_export(start=f, end=f, selected=True)``; a bake writes one file
per frame (``frames/frame.0001.abc``, played with the cache file's *Sequence*
option), so farm chunks never rewrite each other's files.

Blender 5.0's exporter writes positions, faces, normals, velocities
(``.velocities``), UV maps and corner byte colors, but no generic
attributes. So the frame also gets what survives it: the point ``color``
as the corner byte color ``Color``, and ``rest_position`` as the two UV
maps ``rest_xy`` and ``rest_z`` (``(z, 0)``); use the USD format to keep
every attribute as it is.

Alembic files are not byte-reproducible (the exporter stamps the date and
orders some blocks differently): the cache index records each file's
digest and compares decoded data, never bytes, across bakes.
"""

import bpy
import numpy as np

from ..convert import mesh_writer
from ..runtime.cache import ALEMBIC_OBJECT as TEMP  # the object path is /TEMP/TEMP


def _survivors(me, engine_mesh):
    """Attributes the exporter drops, carried the ways it keeps (see the module docs)."""
    faces = np.asarray(engine_mesh.faces, dtype=np.int64).reshape(-1)
    color = engine_mesh.vertex_attributes.get("color")
    if color is not None and len(color) == len(engine_mesh.vertices):
        old = me.attributes.get("Color")
        if old is not None:
            me.attributes.remove(old)
        c = me.color_attributes.new("Color", "BYTE_COLOR", "CORNER")
        c.data.foreach_set("color", np.asarray(color, dtype=np.float32)[faces].ravel())
        me.color_attributes.active_color = c
    rest = engine_mesh.vertex_attributes.get("rest_position")
    if rest is not None and len(rest) == len(engine_mesh.vertices):
        r = np.asarray(rest, dtype=np.float32).reshape(-1, 3)[faces]
        me.uv_layers.new(name="rest_xy").data.foreach_set("uv", r[:, :2].ravel())
        z = np.stack([r[:, 2], np.zeros(len(r), np.float32)], axis=1)
        me.uv_layers.new(name="rest_z").data.foreach_set("uv", z.ravel())


def export(context, model, engine_mesh, frame, path):
    """Write ``engine_mesh`` as frame ``frame`` of an Alembic file at ``path``."""
    scene = context.scene
    me = bpy.data.meshes.new(TEMP)
    for mat in model.data.materials:
        me.materials.append(mat)
    mesh_writer.write_mesh(me, engine_mesh, smooth=model.implicit.model.smooth_shading)
    if len(me.vertices):
        _survivors(me, engine_mesh)
    ob = bpy.data.objects.new(TEMP, me)
    selected = [o for o in context.view_layer.objects if o.select_get()]
    active = context.view_layer.objects.active
    scene.collection.objects.link(ob)
    try:
        for o in selected:
            o.select_set(False)
        ob.select_set(True)
        context.view_layer.objects.active = ob
        result = bpy.ops.wm.alembic_export(
            filepath=str(path), start=int(frame), end=int(frame), selected=True, flatten=True,
            uvs=True, normals=True, vcolors=True, face_sets=True, orcos=False,
            export_custom_properties=False, evaluation_mode="RENDER", init_scene_frame_range=False,
            as_background_job=False)
        if result != {"FINISHED"}:
            raise OSError(f"Blender's Alembic exporter did not write {path}")
    finally:
        bpy.data.objects.remove(ob)
        bpy.data.meshes.remove(me)
        for o in selected:
            if o.name in context.view_layer.objects:
                o.select_set(True)
        context.view_layer.objects.active = active

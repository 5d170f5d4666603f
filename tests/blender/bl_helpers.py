"""Helpers shared by the bpy tests."""

import bpy


def new_model(voxel=0.05, threshold=0.5, blend="SUM", name="Model"):
    """A model object with no sources, linked to the scene."""
    me = bpy.data.meshes.new(name)
    model = bpy.data.objects.new(name, me)
    model.implicit.role = "MODEL"
    model.implicit.model.voxel_size = voxel
    model.implicit.model.threshold = threshold
    model.implicit.group.blend = blend
    bpy.context.scene.collection.objects.link(model)
    return model


def add_empty(parent, name, location=(0, 0, 0), radius=1.0, kernel="WYVILL", weight=1.0, role="SOURCE"):
    obj = bpy.data.objects.new(name, None)
    bpy.context.scene.collection.objects.link(obj)
    obj.parent = parent
    obj.location = location
    obj.implicit.role = role
    src = obj.implicit.source
    src.radius, src.kernel, src.weight = radius, kernel, weight
    return obj


def verts(model):
    import numpy as np

    me = model.data
    co = np.zeros(len(me.vertices) * 3)
    me.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)

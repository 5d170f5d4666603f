"""Blender's own Alembic and USD exporters see a live model's animation: the export marker.

Both exporters decide once, on the first frame they write, whether an
object is animated, and write every later frame of an object they judged
static as nothing at all (Alembic) or as one default-time sample (USD). The
test (``AbstractHierarchyWriter::check_is_animated``,
``source/blender/io/common/intern/abstract_hierarchy_iterator.cc``) looks
for animation data on the object's data, shape keys, deforming physics, or
*any modifier other than Subdivision Surface*. A model's mesh has none of
them -- the add-on rewrites it from a frame handler, which the exporters do
run at every frame -- so without help they write frame 1's mesh at every
frame.

The help is the cheapest thing that passes the test: a Geometry Nodes
modifier, **Implicit Export Marker**, whose node group (``.Implicit
Pass-Through``, a leading dot keeps it out of Blender's data-block menus)
links its geometry input straight to its output. It changes nothing (the
evaluated mesh shares the written mesh's arrays: implicit sharing, no
copy), costs nothing measurable per update (``bench --attributes``), and
is saved with the file, so a ``.blend`` exported on a machine without the
add-on behaves the same. Drivers or keyframes on the mesh do not work
instead: keyframes on the mesh are not detected, and a driver on a mesh
whose topology a handler changes crashes Blender 5.0.1 on the next frame
change.

Every model gets the marker (:func:`ensure`) when its role becomes Model,
and models of files saved before it existed get theirs on load
(:func:`on_load_post`); when an object stops being a model (Convert to Mesh,
or its role set to None) the marker goes (:func:`remove`). The marker is
found by its node group (the group carries :data:`GROUP_TAG`), so renaming
or reordering the modifier does no harm.
"""

import bpy
from bpy.app.handlers import persistent

from . import handlers

#: Name given to the modifier.
MODIFIER_NAME = "Implicit Export Marker"
#: Name of its node group (the leading dot hides it from data-block menus).
GROUP_NAME = ".Implicit Pass-Through"
#: Custom property marking the add-on's pass-through group.
GROUP_TAG = "implicit_passthrough"


def is_marker_group(group):
    """True for the add-on's pass-through node group."""
    return group is not None and bool(group.get(GROUP_TAG))


def passthrough_group():
    """The add-on's pass-through Geometry Nodes group (made once per file)."""
    for group in bpy.data.node_groups:
        if is_marker_group(group) and group.library is None:
            return group
    group = bpy.data.node_groups.new(GROUP_NAME, "GeometryNodeTree")
    group[GROUP_TAG] = 1
    group.description = ("Implicit Modeling: geometry in, geometry out. Marks a model as animated for "
                         "Blender's Alembic and USD exporters")
    group.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    group.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    gi = group.nodes.new("NodeGroupInput")
    go = group.nodes.new("NodeGroupOutput")
    gi.location, go.location = (-200.0, 0.0), (200.0, 0.0)
    group.links.new(gi.outputs[0], go.inputs[0])
    return group


def markers(obj):
    """The export-marker modifiers on ``obj``."""
    return [md for md in obj.modifiers if md.type == "NODES" and is_marker_group(md.node_group)]


def _editable(obj):
    return obj.library is None and obj.override_library is None


def ensure(obj):
    """Give model ``obj`` its export marker (nothing if it has one, or is linked). Returns the modifier."""
    found = markers(obj)
    if found:
        return found[0]
    if obj.type != "MESH" or not _editable(obj):
        return None
    md = obj.modifiers.new(MODIFIER_NAME, "NODES")
    md.node_group = passthrough_group()
    md.show_expanded = False  # one collapsed line in the stack
    return md


def remove(obj):
    """Take the export marker off ``obj`` (a model turned into a plain mesh). Returns how many went."""
    if not _editable(obj):
        return 0
    found = markers(obj)
    for md in found:
        obj.modifiers.remove(md)
    return len(found)


def sync(obj):
    """Marker on a model, none on anything else (called when an object's role changes)."""
    if obj is None or not isinstance(obj, bpy.types.Object):
        return
    if obj.type == "MESH" and obj.implicit.role == "MODEL":
        ensure(obj)
    else:
        remove(obj)


def ensure_all(data=None):
    """Markers on every model of ``data`` (default ``bpy.data``); the names of the models marked now."""
    data = bpy.data if data is None else data
    done = []
    for obj in data.objects:
        if obj.type == "MESH" and obj.implicit.role == "MODEL" and not markers(obj) and ensure(obj):
            done.append(obj.name)
    return done


@persistent
def on_load_post(*_args):
    """Versioning: models saved before the marker existed get one when their file is opened."""
    ensure_all()


def ensure_all_once():
    try:
        ensure_all()
    except (AttributeError, ReferenceError):  # data restricted while Blender starts: load_post covers it
        pass
    return None  # a one-shot timer


HANDLERS = (("load_post", on_load_post),)


def register():
    handlers.install(HANDLERS)
    # Enabling the add-on in an open file: mark its models once the data is accessible.
    bpy.app.timers.register(ensure_all_once, first_interval=0.0)


def unregister():
    handlers.remove(HANDLERS)
    if bpy.app.timers.is_registered(ensure_all_once):
        bpy.app.timers.unregister(ensure_all_once)

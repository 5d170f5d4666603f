"""Native Blender metaballs -> an Implicit Model on the same iso-surface.

Blender's metaball field (``source/blender/blenkernel/intern/mball_tessellate.cc``,
``densfunc``) is, for each element in its own frame (``imat`` maps a point of
the basis object's space into the element's frame: basis object -> world ->
element object -> element location -> element rotation)::

    q = p - clamp(p, -e, e)            e = half extents: ball (0,0,0),
                                       capsule (size_x,0,0), plane (x,y,0),
                                       cube (x,y,z); ellipsoid: q = p / size
    F(p) = sum  s * (1 - |q|^2 / R^2)^3   for |q| < R (s = stiffness, <= 10,
                                       negative for negative elements)

and the surface is ``F = threshold`` of the metaball data of the family's
*basis* object (the one whose name has no ``.NNN`` suffix). That is exactly
the engine's ``blender`` kernel with the weight as stiffness, so the imported
model lies on Blender's own iso-surface; only the tessellation differs.

Balls and ellipsoids become point sources (empties whose transform carries
the element's location, rotation and ellipsoid size); capsules, planes and
cubes become empties with the matching half extents.
"""

import re

import bpy
from mathutils import Matrix, Quaternion, Vector

#: Blender clamps stiffness to this ("too big stiffness seems only ugly").
MAX_STIFFNESS = 10.0

_SUFFIX = re.compile(r"^(.*)\.(\d+)$")


def base_name(name):
    m = _SUFFIX.match(name)
    return m.group(1) if m else name


def family(obj, objects=None):
    """Metaball objects of ``obj``'s family (same base name), basis first."""
    if objects is None:
        objects = bpy.context.scene.objects
    base = base_name(obj.name)
    members = [o for o in objects if o.type == "META" and base_name(o.name) == base]
    members.sort(key=lambda o: (o.name != base, o.name))
    return members


def element_matrix(basis, obj, elem):
    """Element frame -> basis-object space (Blender's ``mat`` in ``init_meta``)."""
    pos = Matrix.Translation(Vector(elem.co))
    rot = Quaternion(elem.rotation).to_matrix().to_4x4()
    return basis.matrix_world.inverted_safe() @ obj.matrix_world @ pos @ rot


def elements(obj, objects=None):
    """``(matrix, element)`` of every visible element of the family, in basis space."""
    members = family(obj, objects)
    basis = members[0]
    out = []
    for o in members:
        for e in o.data.elements:
            if not e.hide:
                out.append((element_matrix(basis, o, e), e))
    return basis, out


def import_family(context, obj):
    """Create an Implicit Model reproducing ``obj``'s metaball family.

    The model sits at the basis object's transform; its threshold and voxel
    sizes are the metaball's threshold and (render) resolution.
    """
    context.view_layer.update()
    basis, elems = elements(obj)
    if not elems:
        raise ValueError(f"{obj.name}: the metaball family has no visible elements")
    mb = basis.data
    me = bpy.data.meshes.new(basis.name + " Implicit")
    model = bpy.data.objects.new(basis.name + " Implicit", me)
    model.matrix_world = basis.matrix_world
    model.implicit.role = "MODEL"
    ms = model.implicit.model
    ms.threshold = mb.threshold
    ms.voxel_size = mb.resolution
    ms.render_voxel_size = mb.render_resolution
    # Blender's "Update on Edit": Always is full resolution while editing (no preview), Half
    # our half-resolution preview, Fast (no polygonizing while editing) On Release, Never Manual
    ms.update_mode = {"FAST": "RELEASE", "NEVER": "MANUAL"}.get(mb.update_method, "LIVE")
    ms.preview = "OFF" if mb.update_method == "UPDATE_ALWAYS" else "HALF"
    model.implicit.group.blend = "SUM"
    for slot in basis.material_slots:
        me.materials.append(slot.material)
    coll = context.collection or context.scene.collection
    coll.objects.link(model)
    for i, (m, e) in enumerate(elems):
        src_obj = bpy.data.objects.new(f"{basis.name}.elem.{i:03d}", None)
        src_obj.empty_display_size = e.radius
        src = src_obj.implicit.source
        src_obj.implicit.role = "SOURCE"
        src.kernel = "BLENDER"
        src.surface = "DISTANCE"
        src.radius = e.radius
        s = min(e.stiffness, MAX_STIFFNESS)
        src.weight = -s if e.use_negative else s
        if e.type == "ELLIPSOID":
            m = m @ Matrix.Diagonal((e.size_x, e.size_y, e.size_z, 1.0))
        src.shape = "POINT"
        if e.type in {"CAPSULE", "PLANE", "CUBE"}:
            ext = {"CAPSULE": (e.size_x, 0, 0), "PLANE": (e.size_x, e.size_y, 0),
                   "CUBE": (e.size_x, e.size_y, e.size_z)}[e.type]
            src.extent = ext
        coll.objects.link(src_obj)
        src_obj.parent = model
        src_obj.matrix_parent_inverse = Matrix.Identity(4)
        src_obj.matrix_basis = m
    return model

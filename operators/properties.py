"""RNA settings of Implicit Modeling, stored on objects (``Object.implicit``).

Every setting is a real RNA property, so it can be keyframed, driven and
edited on many selected objects at once (Alt-click / Alt-drag). One pointer
``Object.implicit`` holds a :class:`ImplicitObjectSettings` whose ``role``
says what the object is:

- ``MODEL``: an ordinary mesh object whose mesh the add-on writes; its
  settings are in ``implicit.model`` and its own children are combined by
  ``implicit.group`` (the model is the root group).
- ``SOURCE``: a skeleton below a model (empty, curve, mesh, armature);
  ``implicit.source``.
- ``GROUP``: an empty whose children are blended by ``implicit.group``.
- ``WARP``: an empty (twist / bend / taper about its local axis) or a
  lattice (free-form deformation) deforming its children; ``implicit.warp``.

A model's bake cache and motion-blur settings are a second pointer,
``Object.implicit_cache`` (:class:`ImplicitCacheSettings`).

Enum identifiers are stable (explicit numbers) so saved files keep their
meaning when items are added; the enums of engine settings (kernels,
meshers, blends, warps, shapes, surfaces...) come from the engine's tables
in :mod:`implicit_addon.choices` (:func:`enum_items`).
"""

import bpy
from bpy.props import (
    BoolProperty,
    EnumProperty,
    FloatProperty,
    FloatVectorProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from ..implicit_addon.choices import (
    BLEND_CHOICES,
    CACHE_FORMAT_CHOICES,
    CSG_MODE_CHOICES,
    KERNEL_CHOICES,
    MESHER_CHOICES,
    MORPH_MODE_CHOICES,
    RICCI_MODE_CHOICES,
    SHAPE_CHOICES,
    SURFACE_CHOICES,
    VELOCITY_CHOICES,
    WARP_CHOICES,
)

# ---------------------------------------------------------------------------
# enum items: (identifier, name, description, number)


def enum_items(choices):
    """Blender enum items of an engine choice table (:mod:`implicit_addon.choices`).

    The table is the one place an option is named, labelled and numbered;
    its identifiers and numbers are the ones saved in .blend files.
    """
    return [(c.identifier, c.label, c.description, c.number) for c in choices]


ROLE_ITEMS = [
    ("NONE", "None", "Not part of an implicit model", 0),
    ("MODEL", "Model", "Implicit model: this mesh is the polygonized surface", 1),
    ("SOURCE", "Source", "Skeleton of the field (point, curve, mesh, bones, primitive)", 2),
    ("GROUP", "Group", "Blends its children with one blend / CSG / morph rule", 3),
    ("WARP", "Warp", "Deforms the space of its children (twist, bend, taper, lattice)", 4),
]

UPDATE_MODE_ITEMS = [
    ("LIVE", "Live", "Re-mesh while sources are being edited (debounced)", 0),
    ("RELEASE", "On Release", "Re-mesh once editing pauses (heavy models)", 1),
    ("MANUAL", "Manual", "Re-mesh only with Update Now", 2),
]

RESOLUTION_MODE_ITEMS = [
    ("ABSOLUTE", "Voxel Size", "Voxel sizes in scene units (Viewport / Render Voxel Size)", 0),
    ("RELATIVE", "Relative", "Voxels across the model's bounds (Viewport / Render Resolution): "
     "the mesh keeps its detail however large the model is", 1),
]

PREVIEW_ITEMS = [
    ("OFF", "Off", "Always mesh at the viewport resolution", 0),
    ("HALF", "Half", "While edits arrive in quick succession mesh 2x coarser, refine when they stop", 1),
    ("THIRD", "Third", "While edits arrive in quick succession mesh 3x coarser, refine when they stop", 2),
    ("QUARTER", "Quarter", "While edits arrive in quick succession mesh 4x coarser, refine when done", 3),
]

MESHER_ITEMS = enum_items(MESHER_CHOICES)

KERNEL_ITEMS = enum_items(KERNEL_CHOICES)

SURFACE_ITEMS = enum_items(SURFACE_CHOICES)

SHAPE_ITEMS = enum_items(SHAPE_CHOICES)

MESH_ELEMENT_ITEMS = [
    ("VERTICES", "Vertices", "One point blob per vertex (point clouds, particles)", 0),
    ("EDGES", "Edges", "One segment per edge", 1),
    ("FACES", "Faces", "One triangle per (triangulated) face", 2),
]

THICKNESS_ITEMS = [
    ("CONSTANT", "Constant", "Every element has the source's radius", 0),
    ("VERTEX_GROUP", "Vertex Group", "Radius times the vertex group's weight", 1),
    ("ATTRIBUTE", "Attribute", "Radius times a float point attribute", 2),
]

#: Group blend types (the engine node type of each is its choice's name).
BLEND_ITEMS = enum_items(BLEND_CHOICES)

RICCI_MODE_ITEMS = enum_items(RICCI_MODE_CHOICES)

CSG_MODE_ITEMS = enum_items(CSG_MODE_CHOICES)

MORPH_CURVE_ITEMS = enum_items(MORPH_MODE_CHOICES)

WARP_ITEMS = enum_items(WARP_CHOICES)

AXIS_ITEMS = [("X", "X", "", 0), ("Y", "Y", "", 1), ("Z", "Z", "", 2)]

VELOCITY_ITEMS = enum_items(VELOCITY_CHOICES)

VELOCITY_USE_ITEMS = [
    ("AUTO", "When Needed", "Renders with motion blur, exports (render evaluation) and bakes compute it; "
     "scrubbing and playback cost what meshing costs", 0),
    ("ALWAYS", "Always", "Every frame change writes it, also while scrubbing (for viewport-evaluated "
     "exports and scripts that read it)", 1),
]

#: Default bake cache folder, relative to the .blend.
CACHE_ROOT = "//implicit_cache/"
#: Bake formats (the engine's table).
CACHE_FORMAT_ITEMS = enum_items(CACHE_FORMAT_CHOICES)


def _tag_update(self, context):
    """Property edits do not always reach the depsgraph (ID properties of a
    pointer group do); flag the owning object so live models re-mesh."""
    owner = self.id_data
    if owner is not None:
        owner.update_tag()


def _role_update(self, context):
    """A new model gets the export marker, an object that stops being one loses it."""
    _tag_update(self, context)
    from .runtime import export_marker

    export_marker.sync(self.id_data)


# ---------------------------------------------------------------------------


def _set_absolute(self, context):
    """Setting a voxel size (panel or script) means absolute sizes: what files and
    scripts written before relative resolutions existed keep meaning."""
    if self.resolution_mode != "ABSOLUTE":
        self.resolution_mode = "ABSOLUTE"
    _tag_update(self, context)


def _set_relative(self, context):
    if self.resolution_mode != "RELATIVE":
        self.resolution_mode = "RELATIVE"
    _tag_update(self, context)


#: Version of the model settings this add-on writes (``settings_version``):
#: 0 = saved before ``resolution_mode`` existed (absolute voxel sizes only).
SETTINGS_VERSION = 1
#: Settings only a version-0 add-on had written on a model it had meshed or set up.
_VERSION_0_MARKS = ("voxel_size", "render_voxel_size", "last_vertices", "last_seconds", "last_mesher")


def resolution_mode(ms):
    """``ms.resolution_mode``, reading models saved before it existed as ``"ABSOLUTE"``.

    A pure read (it also serves evaluated copies during renders): a version-0
    model that was meshed or had a voxel size set keeps its absolute voxel
    sizes; :func:`upgrade` writes that down.
    """
    if ms.settings_version >= 1 or ms.is_property_set("resolution_mode"):
        return ms.resolution_mode
    if any(ms.is_property_set(p) for p in _VERSION_0_MARKS):
        return "ABSOLUTE"
    return ms.resolution_mode


def upgrade(model):
    """Bring ``model``'s settings to :data:`SETTINGS_VERSION` (load, save, first meshing).

    Returns True when something was written. Library data is left alone
    (:func:`resolution_mode` reads it right all the same).
    """
    ms = model.implicit.model
    if ms.settings_version >= SETTINGS_VERSION or model.library is not None:
        return False
    mode = resolution_mode(ms)
    if ms.resolution_mode != mode:
        ms.resolution_mode = mode
    ms.settings_version = SETTINGS_VERSION
    return True


class ImplicitModelSettings(bpy.types.PropertyGroup):
    """Settings of an implicit model (on the model's mesh object)."""

    threshold: FloatProperty(
        name="Threshold", default=0.5, soft_min=1e-3, soft_max=5.0, precision=3,
        description="Iso-value T of the surface F = T (inside is F > T)", update=_tag_update,
    )
    resolution_mode: EnumProperty(
        name="Resolution", items=RESOLUTION_MODE_ITEMS, default="RELATIVE", update=_tag_update,
        description="How the mesh's grid spacing is given: relative to the model's size, or in scene units",
    )
    resolution: IntProperty(
        name="Viewport Resolution", default=96, min=2, soft_min=8, soft_max=512, max=4096,
        update=_set_relative,
        description="Voxels across the longest side of the model's bounds in the viewport (the voxel size "
                    "snaps to steps of 2^(1/4), so small edits keep it)",
    )
    render_resolution: IntProperty(
        name="Render Resolution", default=256, min=2, soft_min=8, soft_max=1024, max=8192,
        update=_set_relative,
        description="Voxels across the longest side of the model's bounds in final renders and bakes",
    )
    voxel_size: FloatProperty(
        name="Viewport Voxel Size", default=0.05, min=1e-9, soft_min=1e-4, soft_max=1.0, precision=4,
        subtype="DISTANCE", unit="LENGTH", update=_set_absolute,
        description="Grid spacing of the mesh in the viewport (smaller = finer, slower); setting it "
                    "switches Resolution to Voxel Size",
    )
    render_voxel_size: FloatProperty(
        name="Render Voxel Size", default=0.02, min=1e-9, soft_min=1e-4, soft_max=1.0, precision=4,
        subtype="DISTANCE", unit="LENGTH", update=_set_absolute,
        description="Grid spacing used when rendering (final frames); setting it switches Resolution "
                    "to Voxel Size",
    )
    preview: EnumProperty(
        name="Preview", items=PREVIEW_ITEMS, default="HALF", update=_tag_update,
        description="While edits arrive in quick succession (a drag, a slider) and a viewport update would "
                    "take longer than a frame, mesh this much coarser; refine once edits stop",
    )
    settings_version: IntProperty(
        name="Settings Version", default=0, options={"HIDDEN"},
        description="Version of these settings (files from before resolution modes read as Voxel Size)",
    )
    mesher: EnumProperty(name="Mesher", items=MESHER_ITEMS, default="AUTO", update=_tag_update)
    adaptivity: FloatProperty(
        name="Adaptivity", default=0.0, min=0.0, max=1.0, update=_tag_update,
        description="Merge flat regions into larger faces (OpenVDB mesher only)",
    )
    update_mode: EnumProperty(name="Update", items=UPDATE_MODE_ITEMS, default="LIVE", update=_tag_update)
    smooth_shading: BoolProperty(
        name="Smooth Shading", default=True, update=_tag_update,
        description="Shade smooth with normals from the field gradient (else flat)",
    )
    rest_coordinates: BoolProperty(
        name="Rest Coordinates", default=True, update=_tag_update,
        description="Texture coordinates that follow the sources: the rest_position attribute (Attribute "
                    "node, Geometry) and the UVMap UV map",
    )
    memory_limit: IntProperty(
        name="Memory Limit (MB)", default=1024, min=16, soft_max=8192, update=_tag_update,
        description="Refuse (with a message) any update that would need more memory",
    )
    use_bounds: BoolProperty(
        name="Limit to Box", default=False, update=_tag_update,
        description="Mesh only inside the Bounds box (always used for unbounded fields: planes, quadrics)",
    )
    bounds_min: FloatVectorProperty(
        name="Bounds Min", size=3, default=(-2.0, -2.0, -2.0), subtype="XYZ", unit="LENGTH",
        update=_tag_update, description="Lower corner of the meshing box (model space)",
    )
    bounds_max: FloatVectorProperty(
        name="Bounds Max", size=3, default=(2.0, 2.0, 2.0), subtype="XYZ", unit="LENGTH",
        update=_tag_update, description="Upper corner of the meshing box (model space)",
    )
    show_overlay: BoolProperty(
        name="Show Skeletons", default=True,
        description="Draw source skeletons and radii of influence in the viewport",
    )
    # -- last update (written by the add-on) ------------------------------
    last_error: StringProperty(name="Last Error", default="")
    last_seconds: FloatProperty(name="Last Update Time", default=0.0, unit="TIME_ABSOLUTE")
    last_vertices: IntProperty(name="Vertices", default=0)
    last_faces: IntProperty(name="Faces", default=0)
    last_elements: IntProperty(name="Elements", default=0)
    last_mesher: StringProperty(name="Mesher Used", default="")
    last_remesh: StringProperty(
        name="Last Re-mesh", default="",
        description="How the last viewport update re-meshed: incremental (only the blocks the edit "
                    "touched), full, or unchanged",
    )
    last_level: StringProperty(
        name="Level on Screen", default="",
        description="Level of the mesh shown: PREVIEW (coarser, while editing), VIEWPORT or RENDER",
    )
    last_voxel_size: FloatProperty(
        name="Voxel Size Used", default=0.0, precision=4, subtype="DISTANCE", unit="LENGTH",
        description="Voxel size of the mesh shown",
    )


class ImplicitSourceSettings(bpy.types.PropertyGroup):
    """A skeleton of the field (on an empty, curve, mesh or armature)."""

    enabled: BoolProperty(name="Enabled", default=True, update=_tag_update)
    shape: EnumProperty(
        name="Shape", items=SHAPE_ITEMS, default="POINT", update=_tag_update,
        description="What an empty source stands for",
    )
    kernel: EnumProperty(name="Kernel", items=KERNEL_ITEMS, default="WYVILL", update=_tag_update)
    blobbiness: FloatProperty(
        name="Blobbiness", default=1.0, min=0.01, soft_max=10.0, update=_tag_update,
        description="Gaussian kernel: how soft the falloff is",
    )
    exponent: FloatProperty(
        name="Exponent", default=2.0, min=0.1, soft_max=8.0, update=_tag_update,
        description="Inverse power kernel exponent",
    )
    surface: EnumProperty(name="Surface", items=SURFACE_ITEMS, default="DISTANCE", update=_tag_update)
    radius: FloatProperty(
        name="Radius", default=1.0, min=1e-12, soft_min=1e-4, soft_max=10.0, subtype="DISTANCE",
        unit="LENGTH",
        update=_tag_update,
        description="Radius of influence (empties); scale of the per-point radii (curves, meshes, bones)",
    )
    weight: FloatProperty(
        name="Weight", default=1.0, soft_min=-5.0, soft_max=5.0, update=_tag_update,
        description="Strength of the field; negative subtracts matter (exact shapes: sphere, torus, "
        "plane, quadric, superquadric have no strength, a negative weight cuts them from their siblings)",
    )
    color: FloatVectorProperty(
        name="Color", subtype="COLOR", size=4, min=0.0, max=1.0, default=(0.8, 0.8, 0.8, 1.0),
        update=_tag_update, description="Color blended onto the mesh's color attribute",
    )
    material_slot: IntProperty(
        name="Material Slot", default=0, min=0, max=32766, update=_tag_update,
        description="Material slot of the model used where this source dominates",
    )
    extent: FloatVectorProperty(
        name="Extent", size=3, min=0.0, soft_max=10.0, default=(0.0, 0.0, 0.0), subtype="XYZ",
        update=_tag_update,
        description="Point sources: half extents of the skeleton box in the empty's frame "
        "(0 = point, X only = capsule, X and Y = rectangle, all = rounded box; Blender metaball "
        "capsule/plane/cube)",
    )
    # -- mesh sources -----------------------------------------------------
    mesh_elements: EnumProperty(
        name="Elements", items=MESH_ELEMENT_ITEMS, default="VERTICES", update=_tag_update
    )
    use_particles: BoolProperty(
        name="Use Particles", default=False, update=_tag_update,
        description="Mesh sources: one point blob per alive particle of the object's particle systems "
        "(radius = Radius x particle size) instead of the mesh elements",
    )
    thickness: EnumProperty(name="Thickness", items=THICKNESS_ITEMS, default="CONSTANT", update=_tag_update)
    vertex_group: StringProperty(name="Vertex Group", default="", update=_tag_update)
    attribute: StringProperty(name="Attribute", default="radius", update=_tag_update)
    # -- blobs of mesh vertices and point clouds: per-point values from named attributes
    weight_attribute: StringProperty(
        name="Weight Attribute", default="weight", update=_tag_update,
        description="Float point attribute scaling each vertex blob's Weight (absent: the source's Weight)",
    )
    color_attribute: StringProperty(
        name="Color Attribute", default="color", update=_tag_update,
        description="Color point attribute giving each vertex blob's color (absent: the source's Color)",
    )
    material_attribute: StringProperty(
        name="Material Attribute", default="material", update=_tag_update,
        description="Integer point attribute giving each vertex blob's material slot (absent: the "
                    "source's Material Slot)",
    )
    # -- armatures --------------------------------------------------------
    deform_bones_only: BoolProperty(name="Deform Bones Only", default=True, update=_tag_update)
    # -- curves -----------------------------------------------------------
    curve_resolution: IntProperty(
        name="Curve Resolution", default=0, min=0, max=256, update=_tag_update,
        description="Samples per segment (0 = the curve's own resolution)",
    )
    # -- primitive parameters ---------------------------------------------
    rounding: FloatProperty(
        name="Rounding", default=0.0, min=0.0, soft_max=1.0, subtype="DISTANCE", update=_tag_update,
        description="Box: corner rounding radius",
    )
    minor_radius: FloatProperty(
        name="Minor Radius", default=0.25, min=1e-4, soft_max=5.0, subtype="DISTANCE", update=_tag_update,
        description="Torus: tube radius (the major radius is Radius)",
    )
    exponent_1: FloatProperty(
        name="Exponent 1", default=1.0, min=0.05, soft_max=4.0, update=_tag_update,
        description="Superquadric: north-south squareness e1",
    )
    exponent_2: FloatProperty(
        name="Exponent 2", default=1.0, min=0.05, soft_max=4.0, update=_tag_update,
        description="Superquadric: east-west squareness e2",
    )
    quadric_diagonal: FloatVectorProperty(
        name="Quadric x^2 y^2 z^2", size=3, default=(1.0, 1.0, 1.0), update=_tag_update,
        description="Quadric: coefficients of x^2, y^2, z^2",
    )
    quadric_cross: FloatVectorProperty(
        name="Quadric xy yz zx", size=3, default=(0.0, 0.0, 0.0), update=_tag_update,
        description="Quadric: coefficients of xy, yz, zx",
    )
    quadric_linear: FloatVectorProperty(
        name="Quadric x y z", size=3, default=(0.0, 0.0, 0.0), update=_tag_update,
        description="Quadric: coefficients of x, y, z",
    )
    quadric_constant: FloatProperty(
        name="Quadric Constant", default=-1.0, update=_tag_update, description="Quadric: constant term"
    )


class ImplicitGroupSettings(bpy.types.PropertyGroup):
    """How a group (or the model's root) blends its children."""

    blend: EnumProperty(name="Blend", items=BLEND_ITEMS, default="SUM", update=_tag_update)
    blend_radius: FloatProperty(
        name="Blend Radius", default=0.2, min=0.0, soft_max=2.0, subtype="DISTANCE", update=_tag_update,
        description="Smooth CSG / Barthe: width of the rounded transition (a length)",
    )
    ricci_exponent: FloatProperty(
        name="Ricci Exponent", default=2.0, min=1.0, soft_max=32.0, update=_tag_update,
        description="Ricci blend exponent n (1 = sum, large = hard union)",
    )
    ricci_mode: EnumProperty(name="Ricci Mode", items=RICCI_MODE_ITEMS, default="UNION", update=_tag_update)
    thumbweight: FloatProperty(
        name="Thumbweight", default=2.0, min=1.0, soft_max=16.0, update=_tag_update,
        description="Super-elliptic blend: exponent of the blend's corner (larger = sharper)",
    )
    improved: BoolProperty(
        name="Gradient-Angle Variant", default=False, update=_tag_update,
        description="Super-elliptic blend: the improved variant (exactly two children)",
    )
    csg_mode: EnumProperty(name="Mode", items=CSG_MODE_ITEMS, default="UNION", update=_tag_update,
                           description="Polynomial / p-norm blend: union, intersection or difference")
    poly_n: IntProperty(
        name="n", default=1, min=0, max=8, update=_tag_update,
        description="Polynomial blend: exponent n of (1 - (d/R)^2)^n; the fillet is C^(n+1)",
    )
    poly_a: FloatProperty(
        name="a", default=1.0, min=0.0, soft_max=4.0, update=_tag_update,
        description="Polynomial blend: coefficient a of (a + b (d/R)^2)",
    )
    poly_b: FloatProperty(
        name="b", default=0.0, soft_min=-1.0, soft_max=8.0, update=_tag_update,
        description="Polynomial blend: coefficient b (a + b >= 0; b = n a flattens the profile)",
    )
    pnorm_exponent: FloatProperty(
        name="p", default=2.0, min=1.0, soft_max=16.0, update=_tag_update,
        description="p-norm blend: exponent p (1 = chamfer, 2 = round, large = sharp)",
    )
    morph_factor: FloatProperty(
        name="Factor", default=0.0, min=0.0, max=1.0, update=_tag_update,
        description="Morph: 0 = first child, 1 = second child",
    )
    morph_curve: EnumProperty(name="Interpolation", items=MORPH_CURVE_ITEMS, default="LINEAR",
                              update=_tag_update)
    offset_distance: FloatProperty(
        name="Offset Distance", default=0.1, soft_min=-1.0, soft_max=1.0, subtype="DISTANCE",
        update=_tag_update, description="Offset: how far the surface moves out (negative: in)",
    )
    shell_thickness: FloatProperty(
        name="Shell Thickness", default=0.1, min=1e-4, soft_max=1.0, subtype="DISTANCE",
        update=_tag_update, description="Shell: wall thickness (centered on the child's surface)",
    )
    enabled: BoolProperty(name="Enabled", default=True, update=_tag_update)


class ImplicitWarpSettings(bpy.types.PropertyGroup):
    """A space deformation applied to the warp's children."""

    warp: EnumProperty(name="Warp", items=WARP_ITEMS, default="TWIST", update=_tag_update)
    axis: EnumProperty(name="Axis", items=AXIS_ITEMS, default="Z", update=_tag_update)
    bend_toward: EnumProperty(
        name="Toward", items=AXIS_ITEMS, default="X", update=_tag_update,
        description="Bend: the axis the bent part curves toward",
    )
    amount: FloatProperty(
        name="Amount", default=0.5, soft_min=-10.0, soft_max=10.0, update=_tag_update,
        description="Twist: radians per unit; Bend: curvature (1/radius); Taper: scale change per unit",
    )
    use_range: BoolProperty(
        name="Limit Bend", default=False, update=_tag_update,
        description="Bend: only bend between Range min and max along the axis (straight beyond)",
    )
    bend_range: FloatVectorProperty(
        name="Range", size=2, default=(-1.0, 1.0), update=_tag_update,
        description="Bend: the part of the axis that bends",
    )
    normalize: BoolProperty(
        name="Normalize", default=False, update=_tag_update,
        description="Divide the warped field by its stretch so distances (CSG blend radii) stay honest",
    )
    lattice: PointerProperty(
        name="Lattice", type=bpy.types.Object, update=_tag_update,
        poll=lambda self, obj: obj.type == "LATTICE",
        description="Lattice object for free-form deformation (when the warp is an empty)",
    )
    enabled: BoolProperty(name="Enabled", default=True, update=_tag_update)


class ImplicitObjectSettings(bpy.types.PropertyGroup):
    """``Object.implicit``: the object's role and its settings for that role."""

    role: EnumProperty(name="Role", items=ROLE_ITEMS, default="NONE", update=_role_update)
    model: PointerProperty(type=ImplicitModelSettings)
    source: PointerProperty(type=ImplicitSourceSettings)
    group: PointerProperty(type=ImplicitGroupSettings)
    warp: PointerProperty(type=ImplicitWarpSettings)


class ImplicitCacheSettings(bpy.types.PropertyGroup):
    """Bake cache and motion blur settings of a model (``Object.implicit_cache``)."""

    use_cache: BoolProperty(
        name="Use Cache", default=True,
        description="Play back and render baked frames instead of re-meshing (when current)",
    )
    directory: StringProperty(
        name="Cache Folder", default=CACHE_ROOT, subtype="DIR_PATH",
        options={"PATH_SUPPORTS_BLEND_RELATIVE"},
        description="Folder holding one cache folder per model (relative to the .blend)",
    )
    velocity: EnumProperty(name="Velocity", items=VELOCITY_ITEMS, default="FULL",
                           description="Per-vertex velocity written for Cycles motion blur")
    format: EnumProperty(
        name="Format", items=CACHE_FORMAT_ITEMS, default="USD",
        description="Frame files of the bake; USD and Alembic play through Blender's Mesh Sequence Cache "
                    "modifier, also where the add-on is not installed")
    cache_id: StringProperty(
        name="Cache Id", default="", options={"HIDDEN"},
        description="This model's own folder inside the cache folder (set by its first bake)")
    velocity_use: EnumProperty(
        name="Compute Velocity", items=VELOCITY_USE_ITEMS, default="AUTO",
        description="When live frames carry the velocity attribute (baked frames always do)",
    )
    baked_frames: IntProperty(name="Baked Frames", default=0)
    last_bake: StringProperty(name="Last Bake", default="")
    last_problem: StringProperty(
        name="Cache Problem", default="",
        description="The last baked frame that failed verification and was meshed live instead")


CLASSES = (
    ImplicitModelSettings,
    ImplicitSourceSettings,
    ImplicitGroupSettings,
    ImplicitWarpSettings,
    ImplicitObjectSettings,
    ImplicitCacheSettings,
)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Object.implicit = PointerProperty(type=ImplicitObjectSettings, name="Implicit Modeling")
    bpy.types.Object.implicit_cache = PointerProperty(type=ImplicitCacheSettings, name="Implicit Cache")


def unregister():
    for prop in ("implicit_cache", "implicit"):
        if hasattr(bpy.types.Object, prop):
            delattr(bpy.types.Object, prop)
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)

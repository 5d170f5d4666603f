"""Panels: the sidebar tab "Implicit" (model, sources, animation & cache), the
Object properties panel, and the source list."""

import bpy

from ..convert import scene_from_blender as sfb
from ..properties import resolution_mode
from ..runtime import cache

_ICONS = {"SOURCE": "OUTLINER_OB_EMPTY", "GROUP": "GROUP", "WARP": "MOD_SIMPLEDEFORM"}


class IMPLICIT_UL_sources(bpy.types.UIList):
    """The model's sources, groups and warps with their key settings.

    Lists ``bpy.data.objects`` filtered to the active model's tree (in tree
    order), so nothing has to be kept in sync and drawing writes nothing.
    """

    def draw_item(self, context, layout, data, item, icon, active_data, active_property, index=0):
        obj = item
        s = obj.implicit
        row = layout.row(align=True)
        depth = 0
        p = obj.parent
        while p is not None and sfb.role(p) != "MODEL":
            depth += 1
            p = p.parent
        row.label(text="  " * depth + obj.name, icon=_ICONS.get(s.role, "DOT"))
        if s.role == "SOURCE":
            row.prop(s.source, "enabled", text="")
            row.prop(s.source, "weight", text="")
            row.prop(s.source, "radius", text="")
        elif s.role == "GROUP":
            row.prop(s.group, "enabled", text="")
            row.prop(s.group, "blend", text="")
        elif s.role == "WARP":
            row.prop(s.warp, "enabled", text="")
            row.prop(s.warp, "warp", text="")

    def filter_items(self, context, data, propname):
        objects = getattr(data, propname)
        model = sfb.find_model(context.object) if context.object is not None else None
        tree = sfb.source_tree(model) if model is not None else []
        rank = {o.name: i for i, o in enumerate(tree)}
        flags = [self.bitflag_filter_item if o.name in rank else 0 for o in objects]
        order = sorted(range(len(objects)), key=lambda i: rank.get(objects[i].name, len(rank) + i))
        new_order = [0] * len(objects)
        for pos, i in enumerate(order):
            new_order[i] = pos
        return flags, new_order


def draw_model_settings(layout, model):
    ms = model.implicit.model
    col = layout.column()
    col.use_property_split = True
    col.use_property_decorate = True
    col.prop(ms, "threshold")
    col.prop(ms, "resolution_mode")
    if resolution_mode(ms) == "RELATIVE":
        col.prop(ms, "resolution")
        col.prop(ms, "render_resolution")
    else:
        col.prop(ms, "voxel_size")
        col.prop(ms, "render_voxel_size")
    col.prop(ms, "preview")
    col.prop(ms, "mesher")
    sub = col.column()
    sub.active = ms.mesher in {"OPENVDB", "AUTO"}
    sub.prop(ms, "adaptivity")
    col.prop(ms, "update_mode")
    col.prop(ms, "smooth_shading")
    col.prop(ms, "rest_coordinates")
    col.prop(ms, "memory_limit")
    col.prop(ms, "use_bounds")
    sub = col.column()
    sub.prop(ms, "bounds_min")
    sub.prop(ms, "bounds_max")
    col.prop(ms, "show_overlay")
    col.prop(model.implicit.group, "blend", text="Root Blend")
    draw_group_params(col, model.implicit.group)


def draw_group_params(col, g):
    if g.blend in {"SMOOTH_UNION", "SMOOTH_INTERSECTION", "SMOOTH_DIFFERENCE", "SUPER_ELLIPTIC", "POLYNOMIAL",
                   "P_NORM"}:
        col.prop(g, "blend_radius")
    if g.blend in {"POLYNOMIAL", "P_NORM"}:
        col.prop(g, "csg_mode")
    if g.blend == "POLYNOMIAL":
        col.prop(g, "poly_n")
        col.prop(g, "poly_a")
        col.prop(g, "poly_b")
        if g.poly_a + g.poly_b < 0:
            col.label(text="a + b must be >= 0", icon="ERROR")
    if g.blend == "P_NORM":
        col.prop(g, "pnorm_exponent")
    if g.blend == "BRANCH":
        col.label(text="First child (by name) is the parent limb", icon="INFO")
    if g.blend == "RICCI":
        col.prop(g, "ricci_exponent")
        col.prop(g, "ricci_mode")
    if g.blend == "SUPER_ELLIPTIC":
        col.prop(g, "thumbweight")
        col.prop(g, "improved")
    if g.blend == "MORPH":
        col.prop(g, "morph_factor")
        col.prop(g, "morph_curve")
    if g.blend == "OFFSET":
        col.prop(g, "offset_distance")
    if g.blend == "SHELL":
        col.prop(g, "shell_thickness")


def draw_stats(layout, model):
    ms = model.implicit.model
    box = layout.box()
    if ms.last_error:
        box.alert = True
        for i, line in enumerate(_wrap(ms.last_error, 48)):
            box.label(text=line, icon="ERROR" if i == 0 else "BLANK1")
        box.alert = False
    box.label(text=f"{ms.last_vertices:,} vertices, {ms.last_faces:,} faces", icon="MESH_DATA")
    box.label(text=f"{ms.last_elements:,} elements, {ms.last_seconds * 1000:.0f} ms"
              + (f" ({ms.last_mesher})" if ms.last_mesher else ""), icon="TIME")
    if ms.last_remesh.startswith("incremental"):
        box.label(text=f"Re-meshed {ms.last_remesh[len('incremental: '):]}", icon="MOD_REMESH")
    level = level_text(ms)
    if level:
        box.label(text=level, icon="SHADING_WIRE" if ms.last_level == "PREVIEW" else "SHADING_SOLID")
    if ms.update_mode == "MANUAL":
        box.label(text="Manual: edits show after Update Now", icon="INFO")


def level_text(ms):
    """Which level is on screen: ``"Preview, voxel 0.297 (refines when edits stop)"``, ..."""
    if not ms.last_level:
        return ""
    text = f"{ms.last_level.title()}, voxel {ms.last_voxel_size:.3g}"
    if ms.last_level == "PREVIEW":
        text += " (refines when edits stop)"
    return text


def _wrap(text, width):
    words, lines, cur = text.split(), [], ""
    for w in words:
        if cur and len(cur) + 1 + len(w) > width:
            lines.append(cur)
            cur = w
        else:
            cur = f"{cur} {w}" if cur else w
    return lines + ([cur] if cur else [])


def draw_object_settings(layout, obj):
    s = obj.implicit
    col = layout.column()
    col.use_property_split = True
    if s.role == "SOURCE":
        src = s.source
        col.prop(src, "enabled")
        if obj.type == "EMPTY":
            col.prop(src, "shape")
        if obj.type == "MESH":
            col.prop(src, "use_particles")
            col.prop(src, "mesh_elements")
            col.prop(src, "thickness")
            if src.thickness == "VERTEX_GROUP":
                col.prop_search(src, "vertex_group", obj, "vertex_groups")
            elif src.thickness == "ATTRIBUTE":
                col.prop(src, "attribute")
        if (obj.type == "MESH" and src.mesh_elements == "VERTICES") or obj.type == "POINTCLOUD":
            col.prop(src, "weight_attribute")  # per-blob values (absent attributes: the settings below)
            col.prop(src, "color_attribute")
            col.prop(src, "material_attribute")
        if obj.type == "ARMATURE":
            col.prop(src, "deform_bones_only")
        if obj.type == "CURVE":
            col.prop(src, "curve_resolution")
        is_kernel = not (obj.type == "EMPTY" and src.shape not in {"POINT", "BOX"})
        if is_kernel:
            col.prop(src, "kernel")
            if src.kernel == "GAUSSIAN":
                col.prop(src, "blobbiness")
            if src.kernel == "INVERSE_POWER":
                col.prop(src, "exponent")
            if obj.type != "EMPTY":
                col.prop(src, "surface")
                if src.surface == "CONVOLUTION" and not sfb.convolves(src.kernel):
                    col.label(text="No closed-form convolution for this kernel", icon="ERROR")
        col.prop(src, "radius", text="Radius" if obj.type == "EMPTY" else "Radius Scale")
        if obj.type == "EMPTY" and src.shape == "POINT":
            col.prop(src, "extent")
        if src.shape == "BOX":
            col.prop(src, "rounding")
        if src.shape == "TORUS":
            col.prop(src, "minor_radius")
        if src.shape == "SUPERQUADRIC":
            col.prop(src, "exponent_1")
            col.prop(src, "exponent_2")
        if src.shape == "QUADRIC":
            col.prop(src, "quadric_diagonal")
            col.prop(src, "quadric_cross")
            col.prop(src, "quadric_linear")
            col.prop(src, "quadric_constant")
        col.prop(src, "weight")
        col.prop(src, "color")
        col.prop(src, "material_slot")
    elif s.role == "GROUP":
        col.prop(s.group, "enabled")
        col.prop(s.group, "blend")
        draw_group_params(col, s.group)
    elif s.role == "WARP":
        w = s.warp
        col.prop(w, "enabled")
        if obj.type != "LATTICE":
            col.prop(w, "warp")
            if w.warp == "FFD":
                col.prop(w, "lattice")
            else:
                col.prop(w, "axis")
                col.prop(w, "amount")
                if w.warp == "BEND":
                    col.prop(w, "bend_toward")
                    col.prop(w, "use_range")
                    sub = col.column()
                    sub.active = w.use_range
                    sub.prop(w, "bend_range")
                col.prop(w, "normalize")


class _ImplicitPanel:
    @classmethod
    def poll(cls, context):
        return context.object is not None and sfb.find_model(context.object) is not None


class IMPLICIT_PT_model(bpy.types.Panel):
    """Always shown in the "Implicit" tab: the active model, or how to start one."""

    bl_label = "Implicit Model"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Implicit"

    @classmethod
    def poll(cls, context):
        return context.mode == "OBJECT"

    def draw(self, context):
        model = sfb.find_model(context.object) if context.object is not None else None
        layout = self.layout
        if model is None:
            layout.label(text="Select a model or one of its sources", icon="INFO")
            layout.operator("implicit.add_model", icon="META_BALL")
            layout.operator("implicit.import_metaballs", icon="OUTLINER_OB_META")
            layout.operator("implicit.import_scene", icon="IMPORT")
            return
        row = layout.row(align=True)
        row.operator("implicit.update", icon="FILE_REFRESH")
        row.operator("implicit.select_sources", text="", icon="RESTRICT_SELECT_OFF")
        row.operator("implicit.bake", text="", icon="RENDER_ANIMATION")
        layout.label(text=model.name, icon="META_BALL")
        draw_model_settings(layout, model)
        draw_stats(layout, model)


class IMPLICIT_PT_sources(_ImplicitPanel, bpy.types.Panel):
    bl_label = "Sources"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Implicit"

    def draw(self, context):
        model = sfb.find_model(context.object)
        layout = self.layout
        layout.template_list("IMPLICIT_UL_sources", "", bpy.data, "objects",
                             context.window_manager, "implicit_active_object", rows=4)
        row = layout.row(align=True)
        row.operator_menu_enum("implicit.add_source", "kind", text="Add Source", icon="ADD")
        row.operator_menu_enum("implicit.add_group", "blend", text="Group", icon="GROUP")
        row.operator_menu_enum("implicit.add_warp", "warp", text="Warp", icon="MOD_SIMPLEDEFORM")
        layout.operator("implicit.make_source", text="Make Selected Sources", icon="LINKED")
        row = layout.row(align=True)
        row.operator("implicit.join_blobs", icon="STICKY_UVS_LOC")
        row.operator("implicit.separate_blobs", icon="STICKY_UVS_DISABLE")
        obj = context.object
        if obj is not model and sfb.role(obj) in sfb.ROLES_IN_TREE:
            box = layout.box()
            box.label(text=f"{obj.name} ({obj.implicit.role.title()})")
            draw_object_settings(box, obj)


class IMPLICIT_PT_object(_ImplicitPanel, bpy.types.Panel):
    """Object properties: the same settings for the active object."""

    bl_label = "Implicit Modeling"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "object"

    def draw(self, context):
        obj = context.object
        model = sfb.find_model(obj)
        layout = self.layout
        if obj is model:
            draw_model_settings(layout, model)
            draw_stats(layout, model)
        elif sfb.role(obj) in sfb.ROLES_IN_TREE:
            draw_object_settings(layout, obj)
        else:
            layout.label(text=f"Below model {model.name} (not a source)")
            layout.operator("implicit.make_source")


class IMPLICIT_PT_animation(_ImplicitPanel, bpy.types.Panel):
    """Sidebar > Implicit > Implicit Model > Animation & Cache."""

    bl_label = "Animation & Cache"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Implicit"
    bl_parent_id = "IMPLICIT_PT_model"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        model = sfb.find_model(context.object)
        cs = model.implicit_cache
        layout = self.layout
        layout.use_property_split = True
        layout.prop(cs, "velocity")
        sub = layout.column()
        sub.active = cs.velocity != "NONE"
        sub.prop(cs, "velocity_use")
        layout.prop(cs, "format")
        layout.prop(cs, "use_cache")
        layout.prop(cs, "directory")
        row = layout.row(align=True)
        row.operator("implicit.bake", icon="RENDER_ANIMATION")
        row.operator("implicit.clear_cache", icon="TRASH")
        layout.operator("implicit.export_animation", icon="EXPORT")
        draw_cache_status(layout, model)


def draw_cache_status(layout, model):
    """What the bake panel says about the model's cache (folder, frames, how it plays, problems)."""
    cs = model.implicit_cache
    if cache.cache_root(model) is None:
        layout.label(text="Save the .blend to bake (the cache goes next to it)", icon="INFO")
        return
    baked = cache.open_cache(model)
    if baked is None or not baked.frames:
        layout.label(text="Not baked: frames re-mesh live", icon="INFO")
        return
    f = baked.frames
    fmt = {"usd": "USD", "abc": "Alembic", "npz": ".npz"}[baked.frame_format]
    layout.label(text=f"Baked {len(f)} frames ({f[0]}-{f[-1]}), {fmt}", icon="CHECKMARK")
    md = cache.playback_modifier(model)
    if md is not None:
        layout.label(text="Plays through Blender's Mesh Sequence Cache (no add-on needed)", icon="MODIFIER")
    elif baked.frame_format != "npz":
        layout.operator("implicit.play_bake", icon="PLAY")
    if baked.bad_entries:
        layout.label(text=f"{len(baked.bad_entries)} malformed index entries skipped", icon="ERROR")
    if cs.last_problem:
        col = layout.column(align=True)
        col.alert = True
        col.label(text=cs.last_problem, icon="ERROR")
        col.label(text="That frame was meshed live instead")


#: Parents before children (the animation panel sits inside the model panel).
CLASSES = (IMPLICIT_UL_sources, IMPLICIT_PT_model, IMPLICIT_PT_sources, IMPLICIT_PT_object,
           IMPLICIT_PT_animation)


def _activate_listed(wm, context):
    """Clicking a row of the source list makes that object active and selected."""
    i = wm.implicit_active_object
    if 0 <= i < len(bpy.data.objects):
        obj = bpy.data.objects[i]
        if obj.name in context.view_layer.objects:
            for o in context.selected_objects:
                o.select_set(False)
            obj.select_set(True)
            context.view_layer.objects.active = obj


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.WindowManager.implicit_active_object = bpy.props.IntProperty(
        name="Active Source", default=-1, update=_activate_listed, options={"SKIP_SAVE"})


def unregister():
    del bpy.types.WindowManager.implicit_active_object
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)

"""The add-on's enums are the engine's choice tables (implicit_addon.choices), as Blender registered them."""

import bpy
import pytest


def rna_items(struct, prop):
    """The enum items Blender registered for ``struct.prop`` (a property group or an operator)."""
    if struct.startswith("IMPLICIT_OT_"):
        rna = getattr(bpy.ops.implicit, struct[len("IMPLICIT_OT_"):]).get_rna_type()
    else:
        from implicit_modeling.operators import properties

        rna = getattr(properties, struct).bl_rna
    return [(e.identifier, e.name, e.description, e.value) for e in rna.properties[prop].enum_items]


def table_items(table):
    return [(c.identifier, c.label, c.description, c.number) for c in table]


ENUMS = [
    ("ImplicitModelSettings", "mesher", "MESHER_CHOICES"),
    ("ImplicitSourceSettings", "kernel", "KERNEL_CHOICES"),
    ("ImplicitSourceSettings", "surface", "SURFACE_CHOICES"),
    ("ImplicitSourceSettings", "shape", "SHAPE_CHOICES"),
    ("ImplicitGroupSettings", "blend", "BLEND_CHOICES"),
    ("ImplicitGroupSettings", "ricci_mode", "RICCI_MODE_CHOICES"),
    ("ImplicitGroupSettings", "morph_curve", "MORPH_MODE_CHOICES"),
    ("ImplicitGroupSettings", "csg_mode", "CSG_MODE_CHOICES"),
    ("ImplicitWarpSettings", "warp", "WARP_CHOICES"),
    ("ImplicitCacheSettings", "velocity", "VELOCITY_CHOICES"),
    ("ImplicitCacheSettings", "format", "CACHE_FORMAT_CHOICES"),
    ("IMPLICIT_OT_add_group", "blend", "BLEND_CHOICES"),
    ("IMPLICIT_OT_add_warp", "warp", "WARP_CHOICES"),
]


@pytest.mark.parametrize("struct, prop, table", ENUMS, ids=lambda v: v if isinstance(v, str) else None)
def test_registered_enum_is_the_engine_table(addon, struct, prop, table):
    from implicit_modeling.implicit_addon import choices

    assert rna_items(struct, prop) == table_items(getattr(choices, table))


def test_scene_maps_follow_the_tables(addon):
    from implicit_modeling.implicit_addon import choices as C
    from implicit_modeling.operators.convert import scene_from_blender as sfb

    assert sfb.KERNEL_NAMES == {c.identifier: c.name for c in C.KERNEL_CHOICES}
    assert sfb.MESHER_NAMES == {c.identifier: c.name for c in C.MESHER_CHOICES}
    assert {k: v[0] for k, v in sfb.BLENDS.items()} == {c.identifier: c.name for c in C.BLEND_CHOICES}

"""Geometry Nodes point output as point blobs: a mesh object whose modifier outputs points.

The evaluated object's geometry set holds the points (``to_mesh()`` does
not see them); each becomes a blob whose radius, weight and color come from
the points' attributes, checked against the analytic radius of a lone blob.
"""

import bpy
import numpy as np
from bl_helpers import VOXEL, analytic_radius, components, mesh, new_model, source, update, verts

SPOTS = [(-3.0, 0.0, 0.0), (0.0, 0.0, 0.0), (3.0, 0.0, 0.0)]


def points_modifier(obj, radius, stores):
    """GN on ``obj``: Mesh to Points (``radius``), then Store Named Attribute per ``stores`` item
    ``(name, data_type, value)`` on the points."""
    tree = bpy.data.node_groups.new("ToPoints", "GeometryNodeTree")
    tree.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    tree.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    gi, go = tree.nodes.new("NodeGroupInput"), tree.nodes.new("NodeGroupOutput")
    to_points = tree.nodes.new("GeometryNodeMeshToPoints")
    to_points.inputs["Radius"].default_value = radius
    tree.links.new(gi.outputs[0], to_points.inputs["Mesh"])
    last = to_points.outputs[0]
    for name, data_type, value in stores:
        st = tree.nodes.new("GeometryNodeStoreNamedAttribute")
        st.data_type, st.domain = data_type, "POINT"
        st.inputs["Name"].default_value = name
        st.inputs["Value"].default_value = value
        tree.links.new(last, st.inputs["Geometry"])
        last = st.outputs[0]
    tree.links.new(last, go.inputs[0])
    md = obj.modifiers.new("GN", "NODES")
    md.node_group = tree
    return md


def distances(model):
    v = verts(model)
    return np.min([np.linalg.norm(v - np.array(p), axis=1) for p in SPOTS], axis=0), v


def test_geometry_nodes_points_are_blobs_with_their_attributes(scene):
    model = new_model(voxel=VOXEL)
    obj = source(model, "Scatter", mesh("Scatter", SPOTS), radius=1.0, kernel="WYVILL", weight=1.0,
                 weight_attribute="w", color_attribute="col")
    md = points_modifier(obj, 0.4, [("w", "FLOAT", 2.0), ("col", "FLOAT_COLOR", (1.0, 0.0, 0.0, 1.0))])
    update(model)
    assert model.implicit.model.last_error == ""
    d, v = distances(model)
    assert components(model) == 3
    # a lone blob of radius 0.4 and weight 2 (the "w" attribute times the source's weight 1)
    assert np.abs(d - analytic_radius("wyvill", 0.4, 2.0, 0.5)).max() < 0.1 * VOXEL
    col = model.data.color_attributes.active_color
    c = np.zeros(len(model.data.vertices) * 4)
    col.data.foreach_get("color", c)
    assert np.allclose(c.reshape(-1, 4)[:, :3], (1, 0, 0), atol=1e-3)
    # without the modifier the same object's vertices are blobs of the source's radius and weight
    md.show_viewport = False
    update(model)
    d, _ = distances(model)
    assert components(model) == 3
    assert np.abs(d - analytic_radius("wyvill", 1.0, 1.0, 0.5)).max() < 0.1 * VOXEL


def test_geometry_nodes_points_take_the_radius_from_a_named_attribute(scene):
    model = new_model(voxel=VOXEL)
    obj = source(model, "Scatter", mesh("Scatter", SPOTS), radius=2.0, kernel="WYVILL",
                 thickness="ATTRIBUTE", attribute="size")
    points_modifier(obj, 0.4, [("size", "FLOAT", 0.3)])
    update(model)
    d, _ = distances(model)
    # the "size" attribute (0.3) times the source's Radius (2), not the points' own radius (0.4)
    assert np.abs(d - analytic_radius("wyvill", 0.6, 1.0, 0.5)).max() < 0.1 * VOXEL
    from implicit_modeling.operators.runtime.update import update_model

    obj.implicit.source.attribute = "nothing"  # a missing attribute: a clear message, not a crash
    update_model(model, force=True)
    assert "Scatter" in model.implicit.model.last_error and "'nothing'" in model.implicit.model.last_error


def _balls_nodes(d):
    stack, out = [d["root"]], []
    while stack:
        n = stack.pop()
        if n.get("type") == "balls":
            out.append(n)
        stack.extend(n.get("children", []))
    return out


def test_a_particle_system_of_thousands_is_one_balls_node_of_its_particles(scene):
    from implicit_modeling.operators.convert import scene_from_blender as sfb

    model = new_model(voxel=0.05)
    model.location = (0.5, 0.0, 0.0)  # the blobs are in the model's space
    me = mesh("Emitter", [(-2, -2, 0), (2, -2, 0), (2, 2, 0), (-2, 2, 0)], faces=[(0, 1, 2, 3)])
    emitter = source(model, "Emitter", me, radius=0.5, use_particles=True)
    emitter.modifiers.new("Particles", "PARTICLE_SYSTEM")
    ps = emitter.particle_systems[0].settings
    ps.count, ps.frame_start, ps.frame_end, ps.lifetime = 5000, 1, 1, 100
    ps.physics_type, ps.particle_size, ps.size_random = "NO", 0.4, 0.5
    scene.frame_set(2)
    dg = bpy.context.evaluated_depsgraph_get()
    parts = emitter.evaluated_get(dg).particle_systems[0].particles
    loc = np.array([p.location[:] for p in parts])  # one by one here: the reference
    size = np.array([p.size for p in parts])
    (node,) = _balls_nodes(sfb.scene_dict_for(model, dg))
    assert len(loc) == 5000 and size.std() > 0.02  # random sizes: per-particle radii
    assert np.allclose(node["centers"], loc - (0.5, 0.0, 0.0), atol=1e-6)
    assert np.allclose(node["radii"], 0.5 * size, rtol=1e-6)
    update(model)
    assert model.implicit.model.last_error == "" and len(model.data.vertices) > 1000

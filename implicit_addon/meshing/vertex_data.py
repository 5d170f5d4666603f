"""Per-vertex data of an extracted mesh: normals, attributes, curvatures.

Normals come from the field's analytic gradient (``-grad F / |grad F|``),
colors, dominant element, material and rest coordinates from the leaves
(:meth:`~implicit_addon.field.node.Node.accumulate_attributes`), and mean
and Gaussian curvature from the Hessian.

Which attributes are computed is a set of *groups* (:data:`ATTRIBUTE_GROUPS`),
given to :func:`.polygonize.polygonize` as ``attributes``.
"""

import numpy as np

from ..errors import ModelError
from ..field.attributes import AttributeAccumulator
from ..field.node import as_points

#: Attribute groups: name -> (vertex attributes it adds, what they are).
ATTRIBUTE_GROUPS = {
    "color": (("color", "material", "element"),
              "blended source colors, the dominant source's material slot and index "
              "(and each face's material)"),
    "rest": (("rest_position", "uv"),
             "coordinates that stick: the position in the dominant sources' own frames, blended "
             "(rest_position), and a 2D texture coordinate from the dominant source's chart (uv)"),
}
#: What ``attributes=True`` computes.
DEFAULT_ATTRIBUTES = frozenset({"color", "rest"})


def attribute_set(spec, path="attributes"):
    """The attribute groups asked for by ``spec``, as a frozenset.

    ``True`` is :data:`DEFAULT_ATTRIBUTES`, ``False`` or ``None`` nothing, a
    string one group, an iterable of strings those groups. Raises ModelError
    naming ``path`` for anything else.
    """
    if spec is True:
        return DEFAULT_ATTRIBUTES
    if spec is False or spec is None:
        return frozenset()
    names = [spec] if isinstance(spec, str) else spec
    try:
        names = list(names)
    except TypeError:
        raise ModelError(path, f"must be true, false or a list of {', '.join(ATTRIBUTE_GROUPS)}, "
                         f"got {type(spec).__name__}") from None
    for i, name in enumerate(names):
        if name not in ATTRIBUTE_GROUPS:
            where = path if isinstance(spec, str) else f"{path}[{i}]"
            known = ", ".join(ATTRIBUTE_GROUPS)
            raise ModelError(where, f"unknown attribute group {name!r} (known: {known})")
    return frozenset(names)


def vertex_data(model, mesh, attributes, curvature, evaluate=None, accumulate=None):
    """Fill ``mesh.normals`` and, when asked, its attributes and curvatures (in place).

    ``attributes`` names the groups to compute (:func:`attribute_set`).

    ``evaluate(points, rows)`` (values, gradients) and ``accumulate(points,
    acc)`` replace the model's own evaluation (the block fast paths).
    """
    v = as_points(mesh.vertices) if len(mesh.vertices) else np.zeros((0, 3))
    if len(v) == 0:
        mesh.normals = np.zeros((0, 3))
        return
    if evaluate is None:
        def evaluate(p, rows):
            return model.evaluate(p)
    # Chunks of spatially coherent vertices (they come out block by block)
    # keep the evaluator's working arrays in cache.
    step = 262144
    g = np.empty((len(v), 3))
    for s in range(0, len(v), step):
        g[s:s + step] = evaluate(v[s:s + step], slice(s, s + step))[1]
    gn = np.sqrt(np.einsum("ni,ni->n", g, g))
    gn[gn == 0] = 1.0
    np.negative(gn, out=gn)
    mesh.normals = g / gn[:, None]
    groups = attribute_set(attributes)
    if groups:
        acc = AttributeAccumulator(len(v), rest="rest" in groups)
        (accumulate or model.root.accumulate_attributes)(v, acc)
        if "color" in groups:
            mesh.vertex_attributes["color"] = acc.colors()
            mesh.vertex_attributes["material"] = acc.material.copy()
            mesh.vertex_attributes["element"] = acc.element.copy()
            mesh.element_names = list(acc.names)
            m = acc.material[mesh.faces]
            mesh.face_attributes["material"] = np.where(m[:, 1] == m[:, 2], m[:, 1], m[:, 0])
        if "rest" in groups:
            rest = acc.rest_positions(v)  # a vertex no source reaches keeps its own position
            mesh.vertex_attributes["rest_position"] = rest
            mesh.vertex_attributes["uv"] = acc.uvs(rest)
    if curvature:
        H, K = curvatures(g, model.root.hessians(v))
        mesh.vertex_attributes["mean_curvature"] = H
        mesh.vertex_attributes["gaussian_curvature"] = K


def curvatures(g, hess):
    """Mean and Gaussian curvature of the level set from gradient and Hessian.

    Goldman's closed forms [1]_: for a field ``f`` increasing outward,
    ``H = (|grad f|^2 tr(Hf) - grad f^T Hf grad f) / (2 |grad f|^3)`` and
    ``K = -det([[Hf, grad f^T], [grad f, 0]]) / |grad f|^4``. Our fields
    increase *inward* (inside is ``F > T``), so ``f = -F``: ``H`` changes
    sign, ``K`` (even in ``f``) does not. A sphere of radius ``r`` gets
    ``H = 1/r`` and ``K = 1/r^2``.

    References
    ----------
    .. [1] R. Goldman, "Curvature Formulas for Implicit Curves and
           Surfaces," Computer Aided Geometric Design, vol. 22, no. 7,
           pp. 632-658, 2005.
    """
    g = np.asarray(g, dtype=np.float64)
    hess = np.asarray(hess, dtype=np.float64)
    g2 = np.einsum("ni,ni->n", g, g)
    gn = np.sqrt(g2)
    safe = np.where(gn > 0, gn, np.inf)
    tr = np.trace(hess, axis1=1, axis2=2)
    ghg = np.einsum("ni,nij,nj->n", g, hess, g)
    H = -(g2 * tr - ghg) / (2.0 * safe**3)
    m = np.zeros((len(g), 4, 4))
    m[:, :3, :3] = hess
    m[:, :3, 3] = g
    m[:, 3, :3] = g
    K = -np.linalg.det(m) / safe**4
    return H, K

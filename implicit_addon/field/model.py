"""A blob tree with its threshold: what the polygonizer meshes."""

import numpy as np

from .bounds import Box
from .node import DEFAULT_THRESHOLD


class Model:
    """A blob tree with its threshold: the thing that gets polygonized.

    Parameters
    ----------
    root : Node
        The tree. The model keeps its own copy bound to ``threshold``
        (:meth:`Node.bind`): ``root`` itself is left as it was, so other
        models over the same tree, at other thresholds, evaluate
        independently of this one.
    threshold : float
        Iso-value ``T``; the surface is ``F = T``, inside ``F > T``.

    Attributes
    ----------
    root : Node
        The bound copy of the tree that this model evaluates.
    """

    def __init__(self, root, threshold=DEFAULT_THRESHOLD, name="model"):
        if not np.isfinite(threshold):
            raise ValueError("threshold must be finite")
        self.threshold = float(threshold)
        self.root = root.bind(self.threshold)
        self.name = name

    @classmethod
    def over_bound(cls, root, threshold, name="model"):
        """A model over ``root``, a tree already bound to ``threshold`` (:meth:`Node.bind`), as is.

        For a tree assembled from the bound nodes of other models of the same
        threshold (:class:`..scene.reuse.SceneReuse`): binding it again would
        copy every node and drop what each has packed.
        """
        model = cls.__new__(cls)
        model.threshold = float(threshold)
        if getattr(root, "iso", None) != model.threshold:
            raise ValueError("over_bound: the tree is not bound to this threshold")
        model.root = root
        model.name = name
        return model

    def values(self, points):
        return self.root.values(points)

    def gradients(self, points):
        return self.root.gradients(points)

    def evaluate(self, points):
        return self.root.evaluate(points)

    def normals(self, points):
        return self.root.normals(points)

    def classify(self, points, tol=1e-9):
        return self.root.classify(points, tol)

    def bounds(self):
        """Box holding the whole inside region ``F > T`` (or ``None``)."""
        b = self.root.bounds(self.threshold)
        return b if b is None else Box(b.lo, b.hi)

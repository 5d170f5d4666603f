"""The scene-file format: its version, top-level keys, limits, and the loaded :class:`Scene`.

A scene file is one JSON object::

    {
      "format": "implicit-modeling-scene",
      "version": 1,
      "name": "blobs",
      "threshold": 0.5,
      "materials": ["skin", "eyes"],
      "voxel_size": 0.05,
      "root": {"type": "sum", "children": [{"type": "ball", "radius": 1.0}]}
    }

``root`` is the blob tree; every node is an object with a ``type`` naming a
registered node class (:data:`.registry.NODE_TYPES`), which reads its own
fields in ``from_dict``. Everything else is optional. The full format is
documented in ``docs/scene-format.md``; :mod:`.readers` loads it and
:mod:`.writers` writes it.
"""

from dataclasses import dataclass, field

from ..field.bounds import Box
from ..field.model import Model

#: Value of the top-level ``"format"`` key.
FORMAT = "implicit-modeling-scene"
#: Newest scene version this code reads (and the one it writes).
VERSION = 1

#: Largest grid resolution a scene may ask for (voxels along the longest
#: side). The polygonizer's memory budget refuses far smaller grids than
#: this; the cap only catches nonsense early with a clear path.
MAX_RESOLUTION = 1 << 16

#: Largest magnitude of any number in a scene. Geometry this far out
#: overflows squared distances and grid arithmetic; it is always a mistake.
MAX_MAGNITUDE = 1e12

#: Top-level keys, with a one-line meaning (used by ``docs`` tests too).
TOP_LEVEL_KEYS = {
    "format": f'must be "{FORMAT}"',
    "version": f"scene format version, integer 1..{VERSION}",
    "name": "model name (string)",
    "threshold": "iso-value T of the surface F = T (inside is F > T)",
    "root": "the blob tree (a node object)",
    "materials": "material slot names (array of strings); node 'material' fields index it",
    "voxel_size": "default mesh voxel size (> 0)",
    "resolution": "default voxels along the longest side of the bounds (integer >= 2)",
    "bounds": "meshing region [[xmin, ymin, zmin], [xmax, ymax, zmax]]",
    "mesher": "default mesher: auto, numpy, skimage or openvdb",
    "adaptivity": "default mesh adaptivity in [0, 1] (OpenVDB mesher)",
    "attributes": "per-vertex attribute groups to compute: array of \"color\", \"rest\" (default both)",
    "animation": "keyframe tracks applied per frame (see docs/animation.md)",
    "metadata": "free-form object kept as is (pipeline data: author, asset id...)",
    "comment": "a note for people (anything), kept on save",
}

#: Deepest nesting of JSON objects and arrays in a scene (the tree below
#: ``root`` takes two levels per node, so about 127 node levels). Deeper
#: documents are refused when read: every later stage (building, saving,
#: Blender's import) walks the tree recursively.
MAX_NESTING = 256

#: Scene ``type`` of a node replaced at load time by another file's root.
INCLUDE = "include"
#: Deepest chain of files including files.
MAX_INCLUDE_DEPTH = 16
#: Largest scene file read (the top-level one or an included one).
MAX_FILE_BYTES = 1 << 30
#: Most nodes of a scene's tree once its includes are expanded, counted
#: before anything is expanded or built (ten includes of ten includes...
#: multiply: five levels of ten make 100 000 nodes from a few hundred bytes).
#: A point cloud is one ``balls`` node whatever its size.
MAX_NODES = 20_000


@dataclass(frozen=True)
class LoadLimits:
    """What reading a scene may do: which files ``include`` reaches, and how much it may build.

    Attributes
    ----------
    allow_include_outside : bool
        Let ``include`` name absolute paths and files outside the folder of
        the including file (default: confined to that folder and below).
    max_file_bytes : int
        Largest scene file read (:data:`MAX_FILE_BYTES`).
    max_nodes : int
        Most nodes of the expanded tree (:data:`MAX_NODES`).
    budget_bytes : int or None
        Memory the reading and building may take (default: the meshing
        budget :data:`~implicit_addon.meshing.lattice.DEFAULT_BUDGET`);
        ``0`` turns the check off.
    """

    allow_include_outside: bool = False
    max_file_bytes: int = MAX_FILE_BYTES
    max_nodes: int = MAX_NODES
    budget_bytes: int = None


@dataclass
class Scene:
    """A loaded scene: the model plus the settings stored beside it.

    Attributes
    ----------
    model : Model
        The blob tree bound to its threshold.
    name : str
    materials : list of str
        Material slot names; a node's ``material`` index refers to them.
    voxel_size, resolution : float or int or None
        Default meshing density (at most one of them is set).
    bounds : Box or None
        Region to mesh (default: the model's own bounds).
    mesher : str
    adaptivity : float
    attributes : list of str or None
        Attribute groups to compute (:data:`..meshing.vertex_data.ATTRIBUTE_GROUPS`),
        as written; ``None``: not set (the default groups).
    metadata : dict
        Free-form data carried through load and save untouched.
    animation : dict or None
        The raw ``"animation"`` section (validated by
        :class:`~implicit_addon.animation.tracks.Animation`), written back unchanged on save.
    frame : float or None
        The frame the model was built at (``None``: the values as written).
    comment : any
        The top-level ``"comment"``, written back on save.
    source : str
        File name (or ``"<string>"``) it was read from.
    tree_bytes : int
        Estimated memory of the built tree (what the loader's budget check
        counted; meshing it needs its own).
    """

    model: Model
    name: str = "model"
    materials: list = field(default_factory=list)
    voxel_size: float = None
    resolution: int = None
    bounds: Box = None
    mesher: str = "auto"
    adaptivity: float = 0.0
    attributes: list = None
    metadata: dict = field(default_factory=dict)
    animation: dict = None
    frame: float = None
    comment: object = None
    source: str = "<string>"
    tree_bytes: int = 0

    def mesh_settings(self):
        """Keyword arguments for :func:`polygonize.polygonize` from the scene."""
        out = {
            "voxel_size": self.voxel_size,
            "resolution": self.resolution,
            "bounds": self.bounds,
            "mesher": self.mesher,
            "adaptivity": self.adaptivity,
        }
        if self.attributes is not None:  # else polygonize's default
            out["attributes"] = list(self.attributes)
        return out

"""Voxel sizes: absolute, or relative to the model's size, and the meshing levels.

A model gives its grid spacing one of two ways (``implicit.model.resolution_mode``):

``ABSOLUTE``
    *Viewport / Render Voxel Size* in scene units (what Blender's metaball does:
    a model twice as large has twice as many voxels across).
``RELATIVE`` (the default)
    *Viewport / Render Resolution*: about that many voxels across the longest
    side of the model's meshing box, so the mesh keeps its detail (and its
    cost) whatever the model's size. The voxel size is snapped to a power of
    ``2 ** (1 / STEPS_PER_OCTAVE)``: dragging a blob changes the box a little
    on every step, and an unchanged voxel size is what lets the incremental
    re-mesher redo only the blocks the blob reaches; it changes (one full
    re-mesh) only when the box has grown or shrunk by ~19 %. Snapping in
    powers of two also makes a model scaled by 2 mesh exactly like the
    original scaled by 2.

Levels: ``VIEWPORT`` and ``RENDER`` use their own size; ``PREVIEW`` (while
edits arrive in quick succession, :mod:`..runtime.preview`) is the viewport
size times the model's preview factor.

The spec of a level (mode and size, not the voxel size it resolves to) is what
a scene dict records in ``metadata.blender.resolution``: the live updater's
change signature uses it, so a relative model's signature does not depend on
the box, and the viewport and preview levels share one signature.
"""

import math

import numpy as np

#: Relative voxel sizes are integer powers of 2 ** (1 / STEPS_PER_OCTAVE).
STEPS_PER_OCTAVE = 4
#: Preview setting -> how much coarser than the viewport the preview meshes.
PREVIEW_FACTORS = {"OFF": 1, "HALF": 2, "THIRD": 3, "QUARTER": 4}
LEVELS = ("PREVIEW", "VIEWPORT", "RENDER")


def snap(h):
    """``h`` rounded (in log scale) to the nearest power of ``2 ** (1 / STEPS_PER_OCTAVE)``.

    >>> snap(0.1), snap(0.2) == 2 * snap(0.1)
    (0.10511205190671434, True)
    """
    return 2.0 ** (round(math.log2(h) * STEPS_PER_OCTAVE) / STEPS_PER_OCTAVE)


def relative_voxel_size(side, voxels):
    """Voxel size for about ``voxels`` voxels across a box whose longest side is ``side``."""
    side = float(side)
    if not (math.isfinite(side) and side > 0):
        side = 1.0  # an empty box meshes nothing: any size will do, keep it defined
    return snap(side / int(voxels))


def spec(ms, render=False, mode=None):
    """The resolution spec of model settings ``ms`` for the viewport or for renders.

    ``{"mode": "absolute", "voxel_size": h}`` or ``{"mode": "relative", "voxels": n}``;
    ``mode`` overrides ``ms.resolution_mode`` (see ``properties.resolution_mode``).
    """
    mode = mode or ms.resolution_mode
    if mode == "ABSOLUTE":
        return {"mode": "absolute", "voxel_size": float(ms.render_voxel_size if render else ms.voxel_size)}
    return {"mode": "relative", "voxels": int(ms.render_resolution if render else ms.resolution)}


def voxel_size(res_spec, box):
    """The voxel size a spec gives for meshing box ``box`` (``(lo, hi)`` or a ``Box``; ``None``: empty)."""
    if res_spec["mode"] == "absolute":
        return float(res_spec["voxel_size"])
    side = 0.0
    if box is not None:
        lo, hi = (box.lo, box.hi) if hasattr(box, "lo") else box
        size = np.asarray(hi, dtype=np.float64) - np.asarray(lo, dtype=np.float64)
        side = float(size.max()) if size.size and np.all(np.isfinite(size)) else 0.0
    return relative_voxel_size(side, res_spec["voxels"])


def preview_factor(ms):
    """How much coarser than the viewport the model's preview level meshes (1: no preview)."""
    return PREVIEW_FACTORS.get(ms.preview, 1)

"""Scene-file fields the leaf kinds share: kernels, radii and the skeletal common fields.

Every reader here checks its values with :mod:`..field.validate`, so an error names the
exact path of the bad key; every writer is the reader's inverse (a leaf's dict reads
back to the same leaf).
"""

import numpy as np

from ..choices import SURFACE_CHOICES
from ..errors import ModelError
from ..field import validate as V
from ..field.kernels import KERNELS, make_kernel
from .convolution import CONVOLUTION_KERNELS

#: The keys every skeletal leaf's dict may hold besides its geometry.
SKELETAL_KEYS = frozenset({"weight", "radius", "radii", "kernel", "kernel_params", "surface", "width",
                           "transform", "color", "material"})


def kernel_from(d, path):
    """The kernel named by ``kernel`` (default Blender's) with its ``kernel_params``."""
    name = V.get_string(d, "kernel", path, "blender", choices=set(KERNELS))
    params = V.get(d, "kernel_params", path, {})
    if not isinstance(params, dict):
        raise ModelError(V.join(path, "kernel_params"), f"must be an object, got {V.type_name(params)}")
    try:
        return make_kernel(name, **params)
    except (TypeError, ValueError) as e:
        raise ModelError(V.join(path, "kernel_params"), str(e)) from None


def kernel_dict(kernel):
    """``{"kernel": name}``, with ``kernel_params`` when the kernel has any."""
    out = {"kernel": kernel.name}
    if kernel.params():
        out["kernel_params"] = kernel.params()
    return out


def radii_from(d, path, n):
    """Per-vertex radii (n,) from ``radii`` (n numbers) or a uniform ``radius``."""
    if "radii" in d:
        if "radius" in d:
            raise ModelError(V.join(path, "radii"), "give either 'radius' or 'radii', not both")
        return V.get_array(d, "radii", path, (n,), positive=True)
    return np.full(n, V.get_number(d, "radius", path, 1.0, positive=True))


def radius_dict(radii):
    """``{"radius": r}`` when every radius is ``r``, else ``{"radii": [...]}``."""
    radii = np.asarray(radii)
    if np.all(radii == radii[0]):
        return {"radius": float(radii[0])}
    return {"radii": radii.tolist()}


def skeletal_fields_from(d, path):
    """The keyword arguments every skeletal leaf takes, read from its dict: weight, kernel,
    surface, width (convolution only) and the display fields."""
    kernel = kernel_from(d, path)
    surface = V.get_string(d, "surface", path, "distance", choices=set(SURFACE_CHOICES.names()))
    if surface == "convolution" and kernel.name not in CONVOLUTION_KERNELS:
        raise ModelError(
            V.join(path, "kernel"),
            f"convolution surfaces need a kernel with a closed-form integral "
            f"({', '.join(CONVOLUTION_KERNELS)}), got {kernel.name!r}",
        )
    width = V.get_number(d, "width", path, None, positive=True)
    if width is not None and surface != "convolution":
        raise ModelError(V.join(path, "width"), "applies to surface 'convolution' only")
    return dict(
        weight=V.get_number(d, "weight", path, 1.0),
        kernel=kernel,
        surface=surface,
        width=width,
        **V.get_primitive_fields(d, path),
    )


def skeletal_fields_dict(weight, kernel, surface, width, transform, color, material, name):
    """The inverse of :func:`skeletal_fields_from` (``transform`` ``None`` for the identity)."""
    d = {"weight": weight, **kernel_dict(kernel), "surface": surface}
    if width is not None:
        d["width"] = width
    if transform is not None:
        d["transform"] = np.asarray(transform).tolist()
    d["color"] = list(color)
    d["material"] = material
    if name:
        d["name"] = name
    return d

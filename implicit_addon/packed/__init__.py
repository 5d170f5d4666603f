"""Packed evaluation: leaves of one kind evaluated together, as arrays of elements.

A blob tree's leaves are skeletons made of *elements*: balls, segments,
triangles, boxes. Evaluated one leaf at a time, a blend of ``N`` leaves
costs ``N`` passes over the sample points (each culled by its support box,
each with its own spatial query). Here every leaf kind instead describes
its skeleton as arrays (:class:`.elements.Elements`: per-element geometry,
per-element support boxes, per-leaf weight, kernel and display fields), and
the leaves of one kind under one blend are concatenated into one
:class:`.pack.Pack`:

* one spatial query gives every (point, element) pair whose support box
  holds the point, one vectorized pass evaluates every pair
  (:meth:`.elements.Elements.pair_terms`), and the pairs are reduced to
  per-(point, leaf) fields (a sum of element terms, or ``w k(min s)`` for a
  distance surface) and then by the blend (sum or max);
* on the polygonizer's blocks, the (block, element) pairs come by grid
  arithmetic, each pair fills the block's lattice at once
  (:meth:`.elements.Elements.block_terms`), and each block reduces its pairs
  in one fixed order, so shared face samples are bitwise equal
  (:mod:`.blocks`).

A blend of ``N`` leaves thus costs what their overlaps cost, not ``N x``
points. A lone leaf evaluates itself as a pack of one (same code), so packed
and unpacked evaluation agree to rounding. The blends that pack their
children (:class:`.blend.PackedBlend`: ``sum`` and ``max``) keep the tree as
the user built it (scene files round-trip unchanged); packing is how they
evaluate it.
"""

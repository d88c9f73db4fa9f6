"""The texture (the paper's Sec. 3.3; Fig. 2, right): the sparse RGB UV map made dense.

- ``refine``: the mesh the texture paints (``default``: the final mesh subdivided once and laid onto
  the points, where its atlas has texels enough).
- ``bake``: the baked start (each texel coloured from the nearest input points).
- ``fit``: the texture stage (the paper's plain DIP, the bake with a bounded DIP correction, or
  the ``auto`` choice between them on held-out points).
- ``vertex_color``: the vertex-colour baselines (nearest point, MeshCNN-style vertex colours).
"""

"""UV maps and the 2D self-prior (the paper's Sec. 3.2; Fig. 2, middle): refine the mesh in its atlas.

- ``atlas``: the UV atlas (xatlas), rasterising it, subdividing a mesh with its atlas.
- ``uvmap``: the sparse XYZ map (each point written at its nearest surface point's uv), reading maps.
- ``dip``: the Deep Image Prior U-Net and its fit, read off by bilinear sampling at the points' uv.
- ``hybrid``: one 3D ↔ 2D iteration (the dense XYZ map moves the vertices, then the 3D cleanup).
"""

"""The 3D self-prior (the paper's Sec. 3.1; Fig. 2, left): a mesh network deforms a start mesh.

- ``meshnet``: MeshCNN edge neighbourhoods, ``MeshConv`` and the offset network ``PriorNet``.
- ``sampling``: points sampled differentiably from a mesh's surface.
- ``losses``: the Chamfer distance (KD-tree matched) and the edge-length loss.
- ``remesh``: the start mesh (convex hull or alpha wrap), watertight remeshing, decimation.
- ``fit``: the fit itself (``fit_prior3d``: stage by stage, remeshing in between).
"""

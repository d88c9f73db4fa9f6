"""Pictures of meshes, point clouds and UV maps.

- ``plotting``: static pictures of meshes and point clouds with one camera.
- ``plot_maps``: UV maps and atlases as pictures.
- ``viewer``: interactive pythreejs views, each with a static picture beside it.
"""

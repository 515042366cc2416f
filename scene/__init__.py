"""Scene graph, assets, skinning, cameras and the moderngl renderer."""

"""3D pictures of deformed meshes: offscreen PNG/GIF renders (pyvista) and an interactive
viewer (polyscope)."""

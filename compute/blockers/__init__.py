"""Sphere blockers: their log-SH visibility, the sky they take, the sphere fit of meshes, shading points."""

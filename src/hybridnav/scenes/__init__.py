"""What the world is: labelled meshes, the procedural generator, scan loaders, navigability."""

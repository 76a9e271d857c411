"""The frame renderer: cameras, primary visibility against the height field and meshes, frames."""

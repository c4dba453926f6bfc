"""The character driven by a model: live preview and the bake."""

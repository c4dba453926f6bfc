"""Blender data in and out: takes read from the scene, poses and keys written back, .blend files."""

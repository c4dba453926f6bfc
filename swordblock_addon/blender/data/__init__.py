"""Datasets: exporting a scene's features and generating the sparring session."""

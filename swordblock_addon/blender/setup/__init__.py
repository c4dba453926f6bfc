"""Getting a character ready: importing mocap, the scene's settings and the roles."""

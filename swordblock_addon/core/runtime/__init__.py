"""The runtime step: the controller that drives the character frame by frame."""

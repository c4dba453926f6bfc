"""The network, its trainer and the model file."""

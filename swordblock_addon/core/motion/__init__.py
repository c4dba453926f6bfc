"""The clip as arrays: the take, skeleton maths, the feature contract and the dataset file."""

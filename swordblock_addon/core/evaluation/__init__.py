"""How well a model blocks: the body volume, the figures and the evaluation."""

"""SwordBlock's core: numpy, onnx and onnxruntime only; never imports bpy or mathutils."""

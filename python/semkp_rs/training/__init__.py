"""Training and ONNX export of the keypoint network (needs the ``train`` extra: torch, onnx)."""

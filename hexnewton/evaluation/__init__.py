"""Using trained controllers: evaluation episodes, policy export (TorchScript, ONNX) and rendering. Imports the
core, hexnewton.sim and hexnewton.rl."""

"""The policies themselves: ENP's network, preprocessing, checkpoints, ONNX export, the baseline."""

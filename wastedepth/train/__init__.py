"""Training of the bundled waste detector (PyTorch, CPU): model, simulated data, loss, export.

Training-only code: it needs the ``[train]`` extra (torch, onnx). The runtime
(``wastedepth.detect``) never imports this package.
"""

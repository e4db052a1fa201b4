"""ONNX Runtime parity check for an exported policy (the issue's 1e-5 bound)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from dnav_ros.perception.config import PerceptionConfig
from dnav_ros.policy.export import INPUT_NAMES, example_inputs

ONNX_TOLERANCE = 1e-5


def check_onnx(torchscript: Path, onnx_path: Path, pcfg: PerceptionConfig, batch: int = 4) -> float:
    """Max |action_onnx - action_torchscript| on example inputs; raises if above tolerance."""
    import onnxruntime as ort  # test/export-time dependency only, never on the 20 Hz path

    inputs = example_inputs(pcfg, batch=batch)
    with torch.inference_mode():
        expected = torch.jit.load(str(torchscript)).eval()(*inputs).numpy()
    session = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    # The exporter drops the inputs of a switched-off branch (a global-only model has no
    # points or point_mask): feed the graph the inputs it declares.
    declared = {i.name for i in session.get_inputs()}
    feeds = {n: x.numpy() for n, x in zip(INPUT_NAMES, inputs, strict=True) if n in declared}
    got = session.run(None, feeds)[0]
    diff = float(np.abs(got - expected).max())
    if diff > ONNX_TOLERANCE:
        raise RuntimeError(f"ONNX and TorchScript actions differ by {diff:.2e} > {ONNX_TOLERANCE}")
    return diff

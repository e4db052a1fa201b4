"""The D-Nav policy network (Fig. 2), its export to TorchScript/ONNX and the checked loader."""

from dnav_ros.policy.config import NetworkConfig
from dnav_ros.policy.export import (
    LoadedPolicy,
    ModelMismatchError,
    export_policy,
    load_checkpoint,
    load_policy,
    resolve_model,
    save_checkpoint,
)
from dnav_ros.policy.network import DeterministicActor, DNavNetwork

__all__ = [
    "DNavNetwork",
    "DeterministicActor",
    "LoadedPolicy",
    "ModelMismatchError",
    "NetworkConfig",
    "export_policy",
    "load_checkpoint",
    "load_policy",
    "resolve_model",
    "save_checkpoint",
]

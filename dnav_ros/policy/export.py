"""Ship a policy: TorchScript (+ ONNX) with a sidecar that pins every parameter it was built with.

The loader refuses a model whose sidecar disagrees with the running perception configuration
and names each mismatched parameter: a LiDAR grid changed in a YAML file must not turn into a
silent shape mismatch (the most common failure reported by NavRL users).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from dnav_ros.config import from_dict, to_dict
from dnav_ros.perception.config import PerceptionConfig
from dnav_ros.perception.observation import Observation
from dnav_ros.policy.config import NetworkConfig
from dnav_ros.policy.network import DeterministicActor, DNavNetwork

SIDECAR_FORMAT = "dnav-policy/1"
CHECKPOINT_FORMAT = "dnav-checkpoint/1"
INPUT_NAMES = ("depth", "points", "point_mask", "state")
BUILTIN_PREFIX = "builtin:"


class ModelMismatchError(ValueError):
    """A model's sidecar disagrees with the configuration it is asked to run under."""


def sidecar_path(model_path: str | Path) -> Path:
    return Path(model_path).with_suffix(".json")


def example_inputs(pcfg: PerceptionConfig, batch: int = 1) -> tuple[Tensor, ...]:
    """Inputs with the exact shapes an :class:`Observation` of ``pcfg`` has."""
    t, k, s = pcfg.history, pcfg.top_k, pcfg.n_sample
    gen = torch.Generator().manual_seed(0)
    return (
        torch.rand(batch, t, pcfg.n_elevation, pcfg.n_azimuth, generator=gen)
        * pcfg.sensing_radius,
        torch.randn(batch, k, t, s, 3, generator=gen),
        torch.rand(batch, k, t, s, generator=gen) > 0.3,
        torch.randn(batch, pcfg.state_dim, generator=gen),
    )


def save_checkpoint(
    path: str | Path,
    network: DNavNetwork,
    pcfg: PerceptionConfig,
    ncfg: NetworkConfig,
    extra: dict[str, Any] | None = None,
) -> None:
    """Weights plus the two configurations: everything needed to rebuild and export."""
    with written_atomically(Path(path)) as tmp:
        torch.save(
            {
                "format": CHECKPOINT_FORMAT,
                "perception": to_dict(pcfg),
                "network": to_dict(ncfg),
                "model": network.state_dict(),
                "extra": extra or {},
            },
            tmp,
        )


@contextlib.contextmanager
def written_atomically(path: Path) -> Iterator[Path]:
    """A temporary path beside ``path`` that replaces it once written: a save interrupted by a
    second Ctrl-C or a kill leaves the previous file whole, never a truncated one that no
    resume could read."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def load_checkpoint(
    spec: str | Path,
) -> tuple[DNavNetwork, PerceptionConfig, NetworkConfig, dict]:
    """Network, perception and network configurations and ``extra`` of a dnav checkpoint, or of
    an exported model (``builtin:NAME``, or a ``.pt`` beside its sidecar): its TorchScript
    module holds the whole network, critic and log_std included, so training can start from a
    shipped policy (``extra`` is then ``{"exported": <the sidecar's metadata>}``)."""
    path = resolve_model(spec)
    if sidecar_path(path).exists():
        policy = load_policy(path, freeze=False)
        network = DNavNetwork(policy.perception, policy.network)
        weights = policy.module.state_dict()  # DeterministicActor's: "network." + ours
        network.load_state_dict({k.removeprefix("network."): v for k, v in weights.items()})
        return network, policy.perception, policy.network, {
            "exported": policy.sidecar.get("metadata", {})}
    data = _checkpoint_data(path)
    pcfg = from_dict(PerceptionConfig, data["perception"], where=f"{path}:perception")
    ncfg = from_dict(NetworkConfig, data["network"], where=f"{path}:network")
    network = DNavNetwork(pcfg, ncfg)
    network.load_state_dict(data["model"])
    return network, pcfg, ncfg, data.get("extra", {})


def checkpoint_extra(path: str | Path) -> dict:
    """The ``extra`` of a dnav checkpoint (step, training settings, ...) without rebuilding its
    network."""
    return _checkpoint_data(Path(path)).get("extra", {})


def _checkpoint_data(path: Path) -> dict:
    data = torch.load(path, map_location="cpu", weights_only=True)
    if data.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not a {CHECKPOINT_FORMAT} checkpoint")
    return data


def export_policy(
    network: DNavNetwork,
    pcfg: PerceptionConfig,
    ncfg: NetworkConfig,
    path: str | Path,
    *,
    onnx: bool = True,
    metadata: dict[str, Any] | None = None,
) -> dict[str, Path]:
    """Write ``path`` (TorchScript, deterministic action), its ``.json`` sidecar and ``.onnx``.

    The TorchScript module is scripted (not traced), so the ablation branches and any batch
    size work; inputs are the perception tensors in :data:`INPUT_NAMES` order.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    actor = DeterministicActor(network).eval()
    scripted = torch.jit.script(actor)
    scripted.save(str(path))
    written = {"torchscript": path}
    sidecar = {
        "format": SIDECAR_FORMAT,
        "perception": to_dict(pcfg),
        "network": to_dict(ncfg),
        "inputs": {
            name: list(x.shape[1:])
            for name, x in zip(INPUT_NAMES, example_inputs(pcfg), strict=True)
        },
        "output": "action: [B,3] in [-1,1], goal-aligned velocity / max_speed",
        "torch_version": torch.__version__,
        "metadata": _strict_json(metadata or {}),
    }
    if onnx:
        onnx_path = path.with_suffix(".onnx")
        # The TorchScript-based exporter (dynamo=False): torch.export's needs onnxscript, and
        # this one handles the network fully with no extra dependency.
        torch.onnx.export(
            actor,
            example_inputs(pcfg, batch=2),
            str(onnx_path),
            input_names=list(INPUT_NAMES),
            output_names=["action"],
            dynamic_axes={n: {0: "batch"} for n in (*INPUT_NAMES, "action")},
            opset_version=17,
            dynamo=False,
        )
        sidecar["onnx"] = onnx_path.name
        written["onnx"] = onnx_path
    sidecar_file = sidecar_path(path)
    sidecar_file.write_text(json.dumps(sidecar, indent=2, allow_nan=False) + "\n")
    written["sidecar"] = sidecar_file
    return written


def model_fingerprint(path: str | Path) -> str:
    """The first 16 hex digits of the model file's SHA-256: which weights a result was measured
    with, so that a result recorded for an older file of the same name is not shown as this
    one's."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def resolve_model(spec: str | Path) -> Path:
    """A path, or ``builtin:NAME`` for a model shipped in ``dnav_ros/models/NAME.pt``."""
    spec = str(spec)
    if spec.startswith(BUILTIN_PREFIX):
        name = spec[len(BUILTIN_PREFIX) :]
        path = Path(str(resources.files("dnav_ros") / "models" / f"{name}.pt"))
        if not path.exists():
            shipped = sorted(p.stem for p in path.parent.glob("*.pt"))
            raise FileNotFoundError(f"no built-in model {name!r}; shipped: {shipped}")
        return path
    path = Path(spec).expanduser()
    if not path.exists():
        raise FileNotFoundError(f"model file not found: {path}")
    return path


def config_mismatches(expected: PerceptionConfig, found: PerceptionConfig) -> list[str]:
    """Human-readable list of the perception parameters that differ."""
    want, have = to_dict(expected), to_dict(found)
    return [
        f"{key}: running configuration has {want[key]!r}, model was built with {have[key]!r}"
        for key in want
        if want[key] != have[key]
    ]


@dataclass
class LoadedPolicy:
    """A shipped model and the configuration it must run under."""

    module: torch.jit.ScriptModule
    perception: PerceptionConfig
    network: NetworkConfig
    sidecar: dict[str, Any]
    path: Path

    def act(self, obs: Observation) -> Tensor:
        """Deterministic normalised action [B,3] for an observation."""
        with torch.inference_mode():
            return self.module(obs.depth, obs.points, obs.point_mask, obs.state)


def load_policy(
    spec: str | Path, expected: PerceptionConfig | None = None, *, freeze: bool = True
) -> LoadedPolicy:
    """Load a TorchScript policy and check its sidecar against ``expected`` (if given).

    Raises :class:`ModelMismatchError` naming every differing parameter, and a clear error when
    the sidecar is missing or of another format.
    """
    path = resolve_model(spec)
    side = sidecar_path(path)
    if not side.exists():
        raise ModelMismatchError(f"{path}: sidecar {side.name} is missing; re-export the model")
    sidecar = json.loads(side.read_text())
    if sidecar.get("format") != SIDECAR_FORMAT:
        raise ModelMismatchError(
            f"{side}: sidecar format {sidecar.get('format')!r}, expected {SIDECAR_FORMAT!r}"
        )
    pcfg = from_dict(PerceptionConfig, sidecar["perception"], where=f"{side}:perception")
    ncfg = from_dict(NetworkConfig, sidecar["network"], where=f"{side}:network")
    if expected is not None:
        problems = config_mismatches(expected, pcfg)
        if problems:
            raise ModelMismatchError(
                f"model {path} does not match the perception configuration:\n  "
                + "\n  ".join(problems)
            )
    module = torch.jit.load(str(path), map_location="cpu").eval()
    if freeze:
        # Constant-folds weights into the graph: about 40 % less time per call on the 20 Hz path
        # (measured, batch of one).
        module = torch.jit.freeze(module)
    return LoadedPolicy(module, pcfg, ncfg, sidecar, path)


def _strict_json(value: Any) -> Any:
    """``value`` with every non-finite float as ``None``: training records a rate it has no
    episodes for as NaN, which strict JSON readers (and other languages' parsers) reject."""
    if isinstance(value, dict):
        return {key: _strict_json(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_strict_json(item) for item in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value

"""``dnav export``: checkpoint (or a fresh network) -> TorchScript + sidecar (+ ONNX)."""

from __future__ import annotations

import argparse
import json


def register(sub: argparse._SubParsersAction, bench_sub: argparse._SubParsersAction) -> None:
    del bench_sub  # no policy benchmark: `dnav bench perception` times the forward pass
    p = sub.add_parser("export", help="export a policy to TorchScript + sidecar (+ ONNX)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="training checkpoint (dnav-checkpoint/1)")
    src.add_argument(
        "--untrained", action="store_true", help="export a freshly initialised network"
    )
    p.add_argument("--config", help="YAML with 'perception' and 'network' sections (--untrained)")
    p.add_argument("--seed", type=int, default=0, help="initialisation seed (--untrained)")
    p.add_argument("--out", required=True, help="output .pt path")
    p.add_argument("--no-onnx", action="store_true", help="skip the ONNX export and check")
    p.set_defaults(func=_export)


def _export(args: argparse.Namespace) -> int:
    import torch

    from dnav_ros.config import load_yaml
    from dnav_ros.perception import PerceptionConfig
    from dnav_ros.policy import DNavNetwork, NetworkConfig, export_policy, load_checkpoint
    from dnav_ros.policy.onnx_check import check_onnx

    if args.checkpoint:
        network, pcfg, ncfg, extra = load_checkpoint(args.checkpoint)
        metadata = {"checkpoint": args.checkpoint, **extra}
    else:
        pcfg = load_yaml(PerceptionConfig, args.config, "perception") if args.config else (
            PerceptionConfig()
        )
        ncfg = load_yaml(NetworkConfig, args.config, "network") if args.config else (
            NetworkConfig()
        )
        torch.manual_seed(args.seed)
        network = DNavNetwork(pcfg, ncfg)
        metadata = {"untrained": True, "seed": args.seed}
    written = export_policy(network, pcfg, ncfg, args.out, onnx=not args.no_onnx, metadata=metadata)
    report = {k: str(v) for k, v in written.items()}
    if "onnx" in written:
        report["onnx_max_abs_diff"] = check_onnx(written["torchscript"], written["onnx"], pcfg)
    print(json.dumps(report))
    return 0

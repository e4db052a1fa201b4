"""The Fig. 2 network, its TorchScript/ONNX export and the sidecar-checked loader."""

import json

import pytest
import torch

from dnav_ros.config import to_dict
from dnav_ros.perception import PerceptionConfig
from dnav_ros.policy import (
    DeterministicActor,
    DNavNetwork,
    ModelMismatchError,
    NetworkConfig,
    export_policy,
    load_checkpoint,
    load_policy,
    save_checkpoint,
)
from dnav_ros.policy.export import example_inputs
from dnav_ros.policy.flow import LIMIT, depth_flow
from dnav_ros.policy.onnx_check import check_onnx

PCFG, NCFG = PerceptionConfig(), NetworkConfig()


def network(pcfg=PCFG, ncfg=NCFG, seed=0):
    torch.manual_seed(seed)
    net = DNavNetwork(pcfg, ncfg).eval()
    # Non-trivial actor weights, so that outputs depend on every input (the init gain is 0.01).
    torch.nn.init.normal_(net.actor.weight, std=0.5)
    return net


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("model") / "policy.pt"
    net = network()
    export_policy(net, PCFG, NCFG, out)
    return net, out


def test_output_shapes_and_range():
    net = network()
    action, value = net(*example_inputs(PCFG, batch=5))
    assert action.shape == (5, 3) and value.shape == (5, 1)
    assert torch.all(action.abs() <= 1)


def test_every_branch_contributes():
    net = network()
    depth, points, mask, state = example_inputs(PCFG, batch=2)
    base = DeterministicActor(net)(depth, points, mask, state)
    for changed in (
        (depth * 0.5, points, mask, state),
        (depth, points + 0.3, mask, state),
        (depth, points, mask, state + 1.0),
    ):
        assert not torch.allclose(DeterministicActor(net)(*changed), base)


def test_masked_points_do_not_matter():
    net = network()
    depth, points, mask, state = example_inputs(PCFG, batch=2)
    noise = torch.randn_like(points) * 10
    moved = torch.where(mask[..., None], points, noise)
    actor = DeterministicActor(net)
    assert torch.allclose(actor(depth, points, mask, state), actor(depth, moved, mask, state))


def test_torchscript_matches_eager(exported):
    net, path = exported
    policy = load_policy(path, PCFG)
    inputs = example_inputs(PCFG, batch=3)
    with torch.no_grad():
        eager = DeterministicActor(net)(*inputs)
    assert torch.allclose(policy.module(*inputs), eager, atol=1e-6)


def test_batched_matches_single(exported):
    _, path = exported
    module = load_policy(path).module
    inputs = example_inputs(PCFG, batch=4)
    batched = module(*inputs)
    for i in range(4):
        single = module(*(x[i : i + 1] for x in inputs))
        # float32: BLAS picks different kernels per batch size (observed up to ~5e-6).
        assert torch.allclose(single, batched[i : i + 1], atol=1e-5)


def test_onnx_matches_torchscript(exported):
    _, path = exported
    assert check_onnx(path, path.with_suffix(".onnx"), PCFG) <= 1e-5


def test_sidecar_records_every_parameter(exported):
    _, path = exported
    sidecar = json.loads(path.with_suffix(".json").read_text())
    assert sidecar["perception"] == to_dict(PCFG)
    assert sidecar["network"] == to_dict(NCFG)
    assert sidecar["inputs"]["depth"] == [3, 6, 36]
    assert sidecar["inputs"]["points"] == [3, 3, 16, 3]


def test_loader_names_the_mismatched_parameter(exported):
    _, path = exported
    with pytest.raises(ModelMismatchError) as err:
        load_policy(path, PerceptionConfig(n_azimuth=72, bin_azimuth_cells=12, top_k=6))
    message = str(err.value)
    assert "n_azimuth: running configuration has 72, model was built with 36" in message
    assert "top_k" in message and "bin_azimuth_cells" in message
    assert "sensing_radius" not in message


def test_loader_requires_a_sidecar(tmp_path, exported):
    _, path = exported
    lonely = tmp_path / "lonely.pt"
    lonely.write_bytes(path.read_bytes())
    with pytest.raises(ModelMismatchError, match="sidecar"):
        load_policy(lonely)
    with pytest.raises(FileNotFoundError, match="no built-in model"):
        load_policy("builtin:does_not_exist")


@pytest.mark.parametrize(
    ("pcfg", "ncfg"),
    [
        (PCFG, NetworkConfig(use_local=False)),  # global only
        (PCFG, NetworkConfig(use_global=False)),  # local only
        (PerceptionConfig(top_k=1), NCFG),
        (PerceptionConfig(top_k=6), NCFG),
        (PerceptionConfig(history=6), NCFG),
        (PerceptionConfig(history=1), NCFG),  # single frame (no-history baseline)
        (PCFG, NetworkConfig(use_local=False, flow=True)),  # flow-aided (FAF-style)
    ],
)
def test_ablations_build_export_and_run(tmp_path, pcfg, ncfg):
    net = network(pcfg, ncfg)
    path = tmp_path / "m.pt"
    export_policy(net, pcfg, ncfg, path, onnx=False)
    policy = load_policy(path, pcfg)
    assert policy.module(*example_inputs(pcfg, batch=2)).shape == (2, 3)


def test_a_model_without_a_branch_exports_a_checked_onnx(tmp_path):
    ncfg = NetworkConfig(use_local=False, flow=True)  # no points, no point_mask in its graph
    path = tmp_path / "m.pt"
    export_policy(network(PCFG, ncfg), PCFG, ncfg, path)
    assert check_onnx(path, path.with_suffix(".onnx"), PCFG) <= 1e-5


def test_checkpoint_round_trip(tmp_path):
    net = network(seed=4)
    save_checkpoint(tmp_path / "c.pt", net, PCFG, NCFG, {"steps": 12})
    again, pcfg, ncfg, extra = load_checkpoint(tmp_path / "c.pt")
    assert pcfg == PCFG and ncfg == NCFG and extra == {"steps": 12}
    for (name, a), (_, b) in zip(net.state_dict().items(), again.state_dict().items(), strict=True):
        assert torch.equal(a, b), name


def test_training_can_start_from_an_exported_model(tmp_path):
    """load_checkpoint of an exported model (what `dnav train --init builtin:dnav_base` does)
    rebuilds the whole network, critic and log_std included, with the sidecar's configs."""
    net = network(seed=6)
    torch.nn.init.normal_(net.critic.weight, std=0.5)
    export_policy(net, PCFG, NCFG, tmp_path / "m.pt", onnx=False, metadata={"steps": 3})
    again, pcfg, ncfg, extra = load_checkpoint(tmp_path / "m.pt")
    assert pcfg == PCFG and ncfg == NCFG and extra == {"exported": {"steps": 3}}
    for (name, a), (_, b) in zip(net.state_dict().items(), again.state_dict().items(), strict=True):
        assert torch.equal(a, b), name
    shipped = load_policy("builtin:dnav_base", freeze=False)
    rebuilt, *_ = load_checkpoint("builtin:dnav_base")
    inputs = example_inputs(shipped.perception, batch=4)
    with torch.no_grad():
        assert torch.equal(DeterministicActor(rebuilt.eval())(*inputs), shipped.module(*inputs))


def test_sidecar_is_strict_json(tmp_path):
    """A rate training had no episodes for (NaN) is written as null, so any JSON reader, not
    only Python's, can read the sidecar."""
    metadata = {"expert_success_rate": float("nan"), "runs": [{"loss": float("inf")}], "sr": 0.5}
    export_policy(network(seed=1), PCFG, NCFG, tmp_path / "m.pt", onnx=False, metadata=metadata)
    text = (tmp_path / "m.json").read_text()
    sidecar = json.loads(text, parse_constant=lambda name: pytest.fail(f"{name} in the sidecar"))
    assert sidecar["metadata"] == {"expert_success_rate": None, "runs": [{"loss": None}],
                                   "sr": 0.5}


def _shifted(pattern, shift: float, dim: int) -> torch.Tensor:
    """[1, 2, H, W]: frame 0 (newest) is frame 1 moved by ``shift`` cells along ``dim``."""
    return torch.stack((pattern(shift), pattern(0.0)))[None]


@pytest.mark.parametrize("shift", [-0.3, 0.15, 0.4])
def test_flow_recovers_a_shift_along_azimuth_and_elevation(shift):
    h, w = PCFG.n_elevation, PCFG.n_azimuth
    col = torch.arange(w, dtype=torch.float64)
    row = torch.arange(h, dtype=torch.float64)

    def along_azimuth(d):  # periodic, as the 360 deg grid is
        return (0.5 + 0.45 * torch.sin(2 * torch.pi * (col - d) / w)).expand(h, w)

    def along_elevation(d):
        return (0.5 + 0.04 * (row - d) ** 2)[:, None].expand(h, w)

    flow = depth_flow(_shifted(along_azimuth, shift, -1))
    assert flow.shape == (1, 2, h, w)
    # Where the sine has a gradient (not at its crests, where the regularisation takes over)
    # the shift comes back to within 2 %, across the wrap-around at 0 / 360 deg too.
    steep = torch.cos(2 * torch.pi * (col - shift / 2) / w).abs() > 0.5
    u = flow[0, 0][:, steep]
    torch.testing.assert_close(u, torch.full_like(u, shift), rtol=0.02, atol=0.0)
    assert flow[0, 1].abs().max() < 1e-12  # no gradient along elevation: no v
    # A shifted ramp along elevation: exact in every row, the edge rows (one-sided
    # differences, a window of two rows) included, but for the regularisation's pull towards
    # zero (1e-4 against a summed squared gradient of 0.06-0.09: under 0.2 %).
    flow = depth_flow(_shifted(lambda d: (0.2 + 0.1 * (row - d))[:, None].expand(h, w),
                               shift, -2))
    torch.testing.assert_close(flow[0, 1], torch.full((h, w), shift, dtype=torch.float64),
                               rtol=2e-3, atol=0.0)
    assert flow[0, 0].abs().max() < 1e-12
    # A shifted parabola: exact to second order in the rows whose window holds central
    # differences only.
    flow = depth_flow(_shifted(along_elevation, shift, -2))
    v = flow[0, 1, 2:h - 2]
    torch.testing.assert_close(v, torch.full_like(v, shift), rtol=0.02, atol=0.0)
    assert flow[0, 0].abs().max() < 1e-12


def test_flow_is_zero_for_a_static_scene_and_bounded_for_a_jump():
    grid = torch.rand(2, 3, PCFG.n_elevation, PCFG.n_azimuth)
    still = depth_flow(torch.cat((grid[:, :1], grid[:, :1], grid[:, :1]), 1))
    assert still.shape == (2, 4, PCFG.n_elevation, PCFG.n_azimuth)
    assert torch.equal(still, torch.zeros_like(still))
    jump = depth_flow(grid)  # unrelated frames: whatever it solves stays within the limit
    assert torch.isfinite(jump).all() and jump.abs().max() <= LIMIT


def test_flow_network_feeds_the_flow_to_the_cnn():
    ncfg = NetworkConfig(use_local=False, flow=True)
    net = network(PCFG, ncfg)
    seen = []
    net.global_branch.cnn[0].register_forward_pre_hook(lambda _m, args: seen.append(args[0]))
    depth, points, mask, state = example_inputs(PCFG, batch=2)
    DeterministicActor(net)(depth, points, mask, state)
    (x,) = seen
    t = PCFG.history
    assert x.shape[1] == t + 2 * (t - 1) == net.global_branch.cnn[0].in_channels
    inverse = (PCFG.sensing_radius - depth) / PCFG.sensing_radius
    torch.testing.assert_close(x[:, :t], inverse)
    torch.testing.assert_close(x[:, t:], depth_flow(inverse))
    assert x[:, t:].abs().max() > 0.01  # example inputs differ between frames: flow is there
    with pytest.raises(ValueError, match="history >= 2"):
        DNavNetwork(PerceptionConfig(history=1), ncfg)
    with pytest.raises(ValueError, match="global branch"):
        NetworkConfig(use_global=False, flow=True)

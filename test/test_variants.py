"""The trained rows of Tables I-III: their variants build, export and load with their switches,
and `dnav benchmark --train ROW` trains (resuming, sharing a first stage) and measures them."""

import fcntl
import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from dnav_ros.cli import main
from dnav_ros.config import ConfigError, to_dict
from dnav_ros.eval.benchmark import protocol, select_rows
from dnav_ros.perception.config import PerceptionConfig
from dnav_ros.policy.config import NetworkConfig
from dnav_ros.policy.export import (
    example_inputs,
    export_policy,
    load_checkpoint,
    load_policy,
    save_checkpoint,
)
from dnav_ros.train.config import randomisation
from dnav_ros.train.variants import VARIANTS, fresh_network, load_pipeline, run_stage, stage_owner

PIPELINE = Path(__file__).resolve().parents[1] / "config" / "pipeline.yaml"


def test_every_trained_row_has_a_variant_and_every_variant_a_row():
    used = {row.variant for row in protocol() if row.variant is not None}
    assert used == set(VARIANTS)
    # Rows of one variant are measured after training it once (Global only is in I and III).
    rows = select_rows(("I", "III"), ["Global"], variants_only=True)
    assert {row.variant for row in rows} == {"dnav_global_only"} and len(rows) == 5
    # The shipped model's rows are not variants: --train "D-Nav" trains only the comparator.
    assert {r.variant for r in select_rows(("I",), ["D-Nav"], variants_only=True)} == {
        "dnav_pipeline"}
    assert {r.model for r in select_rows(("I",), ["D-Nav"]) if r.variant is None} == {
        "builtin:dnav_base"}


def test_table_two_variants_share_one_student_and_switch_only_the_mission_stage():
    ring = [v for v in VARIANTS.values() if v.mission]
    assert len(ring) == 4 and {stage_owner(v) for v in ring} == {"dnav_pipeline"}
    assert {(v.way_goal, v.cross_reward) for v in ring} == {
        (False, False), (True, False), (False, True), (True, True)}
    # Every other shape trains its own first stage.
    others = [v for v in VARIANTS.values() if not v.mission]
    assert [stage_owner(v) for v in others] == [v.name for v in others]
    # Evaluated as trained: the way-goal state on exactly for the variants trained with it.
    for row in select_rows(("II",), None, variants_only=True):
        assert row.way_goal == VARIANTS[row.variant].way_goal, row.label


@pytest.mark.parametrize("name", [n for n, v in VARIANTS.items() if not v.mission])
def test_each_variant_builds_exports_and_loads_with_its_switches(tmp_path, name):
    variant = VARIANTS[name]
    tcfg = load_pipeline(PIPELINE)["imitate"]
    init = fresh_network(variant, tcfg, tmp_path)
    network, pcfg, ncfg, extra = load_checkpoint(init)
    assert extra == {"variant": name}
    assert ncfg == NetworkConfig(**variant.network)
    for key, value in variant.perception.items():
        assert getattr(pcfg, key) == value
    differ = {k for k, v in to_dict(pcfg).items() if v != getattr(PerceptionConfig(), k)}
    assert differ <= set(variant.perception)
    # The sidecar carries the switches (the navigator checks a deployment against them).
    export_policy(network, pcfg, ncfg, tmp_path / f"{name}.pt", onnx=False)
    policy = load_policy(tmp_path / f"{name}.pt")
    assert policy.perception == pcfg and policy.network == ncfg
    assert policy.module(*example_inputs(pcfg, batch=2)).shape == (2, 3)


def test_the_shipped_pipeline_parses_and_names_an_existing_teacher(tmp_path):
    stages = load_pipeline(PIPELINE)
    assert set(stages) == {"imitate", "mission"}
    assert stages["imitate"].stage == "imitate" and stages["mission"].stage == "mission"
    # The four Table I scenarios and projectile.
    assert set(stages["imitate"].scenario_names) == {
        "dense_static", "simple_dynamic", "medium_dynamic", "complex_dynamic", "projectile"}
    for teacher_or_ranges in (stages["imitate"].expert, stages["imitate"].randomise):
        with open(teacher_or_ranges) as fh:  # read from the pipeline file's folder
            assert yaml.safe_load(fh)
    bad = tmp_path / "pipeline.yaml"
    bad.write_text("imitate: {stage: imitate}\nfinetune: {stage: base}\n")
    with pytest.raises(ConfigError, match="finetune"):
        load_pipeline(bad)
    bad.write_text("imitate: {stage: imitate, envz: 4}\n")
    with pytest.raises(ConfigError, match="envz"):
        load_pipeline(bad)


def _pipeline(path, imitate_steps, seed=7):
    small = {"envs": 4, "rollouts": 2, "mini_batches": 2, "compile": False, "threads": 1,
             "log_seconds": 0.0}
    path.write_text(yaml.safe_dump({
        "imitate": {"stage": "imitate", "scenario": "empty", "timesteps": imitate_steps,
                    "seed": seed, "dagger_buffer": 64, "dagger_batch": 8,
                    "dagger_beta_labels": 8, **small},
        "mission": {"stage": "mission", "timesteps": 4, "learning_epochs": 1,
                    "critic_warmup_steps": 2, **small},
    }))
    return path


def test_benchmark_train_trains_resumes_shares_and_measures_a_row(tmp_path, capsys):
    work, models, out = tmp_path / "runs", tmp_path / "models", tmp_path / "results.md"
    pipeline = tmp_path / "pipeline.yaml"
    args = ["benchmark", "--work", str(work), "--models", str(models), "--out", str(out),
            "--episodes", "1", "--seeds", "0", "--pipeline", str(pipeline), "--train"]
    # Table II's "+ R_cross": stage 1 (DAgger, shared) then its own mission stage (PPO).
    _pipeline(pipeline, imitate_steps=2)
    assert main([*args, "+ R_cross"]) == 0
    first = work / "dnav_pipeline" / "imitate" / "checkpoint.pt"
    assert load_checkpoint(first)[3]["step"] == 2
    mission = load_checkpoint(work / "dnav_ring_cross" / "mission" / "checkpoint.pt")[3]
    assert mission["step"] == 4 and mission["train"]["cross_reward"]
    assert not mission["train"]["way_goal"]
    policy = load_policy(models / "dnav_ring_cross.pt")
    stages = policy.sidecar["metadata"]["stages"]
    assert [(s["step"], s["train"]["stage"]) for s in stages] == [(2, "imitate"), (4, "mission")]
    [result] = [json.loads(x) for x in out.with_suffix(".jsonl").read_text().splitlines()]
    assert result["model"] == "variant:dnav_ring_cross" and result["status"] == "measured"
    text = out.read_text()
    assert "| + R_cross | ring_crossing | 1 x 1 |" in text
    assert "| Full (way-goal and R_cross) | ring_crossing | — | *not trained yet* |" in text
    # A longer first stage in the recipe: the same command resumes it (2 -> 3 steps) for the
    # next variant that shares it ...
    _pipeline(pipeline, imitate_steps=3)
    assert main([*args, "Full"]) == 0
    assert load_checkpoint(first)[3]["step"] == 3 and (models / "dnav_ring_full.pt").exists()
    # ... which leaves "+ R_cross" on the older student: refused, naming what to delete.
    capsys.readouterr()
    assert main([*args, "+ R_cross"]) == 2
    assert "dnav_ring_cross/mission was trained from an earlier state" in capsys.readouterr().err
    # Done stages are skipped, not retrained; a recipe that changed what a stage learns is
    # refused rather than silently reused.
    assert main([*args, "Full"]) == 0
    assert "complete (3 steps)" in capsys.readouterr().out
    _pipeline(pipeline, imitate_steps=3, seed=8)
    assert main([*args, "Full"]) == 2
    assert "other settings than the pipeline's (seed)" in capsys.readouterr().err
    # A row no variant matches is an error, not a no-op.
    assert main([*args, "no such row"]) == 2


def test_a_stage_in_use_is_refused_and_a_killed_one_resumes(tmp_path):
    pipeline = _pipeline(tmp_path / "pipeline.yaml", imitate_steps=100_000)
    run = tmp_path / "runs" / "dnav_top1" / "imitate"
    run.mkdir(parents=True)
    with open(run / ".lock", "w") as held:  # another process training the same stage
        fcntl.flock(held, fcntl.LOCK_EX)
        with pytest.raises(ConfigError, match="another process"):
            run_stage(load_pipeline(pipeline)["imitate"], run, lambda: run / "none.pt", print)
    command = [sys.executable, "-m", "dnav_ros.cli", "benchmark", "--train", "Top-1",
               "--pipeline", str(pipeline), "--work", str(tmp_path / "runs"),
               "--models", str(tmp_path / "models"), "--out", str(tmp_path / "results.md")]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for line in proc.stdout:  # SIGTERM once it trains (`kill`, as for a nohup job)
        if line.startswith("[dnav train] step"):
            proc.terminate()
            break
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "run the same command again to resume" in err
    assert 0 < load_checkpoint(run / "checkpoint.pt")[3]["step"] < 100_000
    assert not (tmp_path / "models" / "dnav_top1.pt").exists()


def test_a_run_from_before_a_new_setting_counts_as_trained_with_its_default(tmp_path):
    """A TrainConfig field added after a stage was trained reads as its default there (the
    behaviour the run had); a value that differs is refused."""
    from dataclasses import replace

    from dnav_ros.train.variants import _check_recipe

    tcfg = load_pipeline(PIPELINE)["imitate"]
    run = tmp_path / "imitate"
    run.mkdir()
    init = fresh_network(VARIANTS["dnav_pipeline"], tcfg, tmp_path)
    network, pcfg, ncfg, _ = load_checkpoint(init)
    older = {k: v for k, v in to_dict(tcfg).items() if k != "exploration_std"}
    save_checkpoint(run / "checkpoint.pt", network, pcfg, ncfg,
                    {"step": 5, "train": older, "randomise": randomisation(tcfg)})
    (run / "dagger_optimizer.pt").touch()
    _check_recipe(tcfg, run)
    _check_recipe(replace(tcfg, timesteps=99, threads=2), run)  # pacing only
    with pytest.raises(ConfigError, match="exploration_std"):
        _check_recipe(replace(tcfg, exploration_std=0.2), run)
    # The ranges are compared by what they say, whatever the file's path.
    edited = tmp_path / "randomise.yaml"
    edited.write_text("vehicle:\n  command_delay: [0, 5]\n")
    with pytest.raises(ConfigError, match="contents of randomise"):
        _check_recipe(replace(tcfg, randomise=str(edited)), run)
    same = tmp_path / "same.yaml"
    same.write_text(Path(tcfg.randomise).read_text())
    _check_recipe(replace(tcfg, randomise=str(same)), run)
    (run / "dagger_optimizer.pt").unlink()
    with pytest.raises(ConfigError, match=r"no dagger_optimizer\.pt"):
        _check_recipe(tcfg, run)

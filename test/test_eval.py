"""dnav eval / benchmark: the protocol runs the episodes it says, on worlds never trained on."""

import json

import pytest
import torch

from dnav_ros.eval.baselines import PotentialField
from dnav_ros.eval.benchmark import (
    NOT_MEASURED,
    NOT_TRAINED,
    NOTES,
    Row,
    protocol,
    row_scenario,
    run_benchmark,
    run_row,
    scenario_fingerprint,
    write_markdown,
)
from dnav_ros.eval.evaluate import evaluate, scenario_for_eval
from dnav_ros.perception import PerceptionConfig
from dnav_ros.policy.export import model_fingerprint, resolve_model
from dnav_ros.train.config import EVAL_SEED_BASE, TrainConfig


def test_evaluation_worlds_are_not_training_worlds():
    assert TrainConfig().seed < EVAL_SEED_BASE


def test_potential_field_flies_the_empty_arena():
    sim = scenario_for_eval("empty")
    result = evaluate(PotentialField(PerceptionConfig()), sim, episodes=2, seed=0)
    assert result["success"] == 1.0 and result["collision"] == 0.0
    assert 1.0 < result["mean_speed"] <= sim.vehicle.max_speed


def test_each_env_counts_its_first_episode_only():
    # A controller that stops dead times out at the horizon; every rate is over 3 episodes.
    sim = scenario_for_eval("empty")
    import dataclasses

    sim = dataclasses.replace(sim, horizon=20)

    def hover(obs):
        return torch.zeros(obs.state.shape[0], 3)

    result = evaluate(hover, sim, episodes=3, seed=0)
    assert result["timeout"] == 1.0 and result["success"] == 0.0


def test_untrained_rows_are_reported_not_filled(tmp_path):
    row = Row("III", "Top-6", "medium_dynamic", variant="dnav_top6")
    result = run_row(row, episodes=1, seeds=[0], models=tmp_path / "no_models_yet")
    assert result["status"] == NOT_TRAINED and result["model"] == "variant:dnav_top6"
    out = tmp_path / "results.md"
    write_markdown([result], out)
    text = out.read_text()
    assert f"*{NOT_TRAINED}*" in text and "Top-6" in text
    json.dumps(result)
    # Hand-written notes after the marker survive a rewrite; the tables are regenerated.
    out.write_text(text.replace("Top-6", "Top-six") + "\nHow these were produced: by hand.\n")
    write_markdown([result], out)
    again = out.read_text()
    assert again.endswith("\nHow these were produced: by hand.\n")
    assert "Top-six" not in again and again.count(NOTES) == 1


def test_each_measured_table_gets_a_success_rate_figure(tmp_path):
    def measured(table, label, scenario, sr):
        stat = {"mean": sr, "std": 0.05}
        return {"table": table, "label": label, "scenario": scenario, "status": "measured",
                "episodes": 100, "seeds": [0, 1, 2], "success": stat, "collision": stat,
                "mean_speed": stat, "crossed": stat}

    results = [measured("I", "D-Nav", "dense_static", 0.6),
               measured("I", "APF", "dense_static", 0.1),
               measured("I", "D-Nav", "medium_dynamic", 0.5),
               {"table": "III", "label": "Top-6", "scenario": "medium_dynamic",
                "status": NOT_TRAINED}]
    out = tmp_path / "results.md"
    write_markdown(results, out)
    text = out.read_text()
    figure = tmp_path / "results_table_I.png"
    assert figure.read_bytes().startswith(b"\x89PNG") and figure.stat().st_size > 5000
    assert "(results_table_I.png)" in text
    # A table with nothing measured has no figure to show.
    assert not (tmp_path / "results_table_III.png").exists() and "table_III.png" not in text


def test_shipped_base_model_reaches_the_goal_in_an_easy_preset():
    """`dnav eval` on the shipped model, a handful of episodes in the (roofless) empty arena."""
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-m", "dnav_ros.cli", "eval", "--model", "builtin:dnav_base",
         "--scenario", "empty", "--episodes", "4", "--seed", "0", "--json"],
        capture_output=True, text=True, check=True, timeout=600,
    ).stdout.strip().splitlines()
    result = json.loads(out[-1])
    assert result["episodes"] == 4 and result["scenario"] == "empty"
    assert result["success_rate"] >= 0.75  # 30 of 30 held-out episodes when it shipped
    assert set(result) >= {"success_rate", "collision_rate", "timeout_rate", "mean_speed",
                           "cross_rate", "seed"}


def test_benchmark_lists_every_row_and_drops_figures_of_a_replaced_model(tmp_path):
    """The tables are rebuilt from the recorded measurements: every row of the protocol
    appears; a figure counts only for the model file that flies the row now (or, for a
    variant trained elsewhere, the latest recorded)."""
    rows = {row.label: row for row in protocol() if row.table == "II"}

    def measured(label, scenario, model, sr, sha=None, definition=None):
        stat = {"mean": sr, "std": 0.0}
        return {"table": "II", "label": label, "scenario": scenario, "model": model,
                "model_sha256": sha, "status": "measured", "episodes": 100, "seeds": [0],
                "scenario_sha256": definition or scenario_fingerprint(row_scenario(rows[label])),
                "success": stat, "collision": stat, "crossed": stat, "mean_speed": stat}

    mission = model_fingerprint(resolve_model("builtin:dnav_mission"))

    out = tmp_path / "results.md"
    models = tmp_path / "models"
    models.mkdir()
    (models / "dnav_ring_full.pt").touch()  # trained, not measured yet
    out.with_suffix(".jsonl").write_text("\n".join(json.dumps(r) for r in (
        measured("+ Way-goal", "ring_crossing", "builtin:dnav_base", 0.68),  # the old model
        # Trained elsewhere (its model is not in this clone's models folder): kept.
        measured("+ R_cross", "ring_crossing", "variant:dnav_ring_cross", 0.44, "fedcba9876543210"),
        measured("D-Nav mission model (shipped)", "ring_crossing", "builtin:dnav_mission", 0.5,
                 mission),
        measured("D-Nav mission model (shipped)", "ring_crossing", "builtin:dnav_mission", 0.7,
                 mission),
        # A later measurement of an earlier file of the same name: not this model's figure.
        measured("D-Nav mission model (shipped)", "ring_crossing", "builtin:dnav_mission", 0.9,
                 "0123456789abcdef"),
        # The same model in an earlier definition of the scenario: not today's figure.
        measured("D-Nav mission model (shipped)", "ring_crossing", "builtin:dnav_mission", 0.8,
                 mission, definition="00000000feedbeef"),
    )) + "\n")
    results = run_benchmark([], episodes=1, seeds=[0], out=out, models=models)
    assert len(results) == len(protocol())
    status = {r["label"]: r for r in results if r["table"] == "II"}
    assert status["+ Way-goal"]["status"] == NOT_TRAINED
    assert status["Full (way-goal and R_cross)"]["status"] == NOT_MEASURED
    assert status["D-Nav mission model (shipped)"]["success"]["mean"] == 0.7  # the latest
    assert status["+ R_cross"]["success"]["mean"] == 0.44
    text = out.read_text()
    assert "| + Way-goal | ring_crossing | — | *not trained yet* |" in text
    assert "0.68" not in text and "0.90" not in text and f"*{NOT_MEASURED}*" in text
    assert "0.80" not in text


def straight_at_the_goal(obs):
    """Full speed along the goal-aligned x axis, whatever is in the way."""
    return torch.tensor([[1.0, 0.0, 0.0]]).expand(obs.state.shape[0], 3)


def test_the_shield_changes_nothing_where_nothing_is_near():
    """In the empty arena the shielded controller flies exactly the pure one's episodes."""
    from dnav_ros.eval.evaluate import Shielded

    sim = scenario_for_eval("empty")
    pure = evaluate(straight_at_the_goal, sim, episodes=3, seed=0)
    shielded = evaluate(Shielded(straight_at_the_goal), sim, episodes=3, seed=0)
    assert shielded.pop("shield_rate") == 0.0
    assert shielded == pure and pure["mean_speed"] > 2.0


def test_the_shield_stops_a_controller_that_flies_into_everything():
    """Straight at the goal through dense clutter: the pure controller collides in most
    episodes; behind the shield (set for the scenario's vehicle) it collides in at most half
    as many, and the shield says how often it acted."""
    import dataclasses

    from dnav_ros.eval.evaluate import Shielded, vehicle_shield

    sim = dataclasses.replace(scenario_for_eval("dense_static"), horizon=200)
    pure = evaluate(straight_at_the_goal, sim, episodes=12, seed=0)
    shielded = evaluate(Shielded(straight_at_the_goal), sim, episodes=12, seed=0)
    assert pure["collision"] >= 0.5, pure
    assert shielded["collision"] <= pure["collision"] / 2, (pure, shielded)
    assert 0.0 < shielded["shield_rate"] < 1.0
    shield = vehicle_shield(scenario_for_eval("forest"), 3.0)  # the forest's slow vehicle
    assert (shield.tau, shield.max_accel, shield.hold) == (0.5, 4.0, 0.2)


def test_a_hovering_model_disagrees_with_a_teacher_that_flies_to_the_goal(tmp_path):
    """dnav eval --teacher: a model that hovers in an empty arena is as far from the teacher as
    the teacher's forward command (the label's square, the other axes small), and the teacher
    never reverses there."""
    from dnav_ros.eval.teacher import teacher_agreement
    from dnav_ros.sim.config import load_scenario

    scenario = tmp_path / "open.yaml"
    scenario.write_text("name: open\nworld:\n  n_static: 0\n")
    pcfg = PerceptionConfig()

    def hover(depth, points, mask, state):
        return torch.zeros(depth.shape[0], 3)

    out = teacher_agreement(hover, pcfg, load_scenario(str(scenario)), "", envs=8, ticks=40,
                            seed=100)
    forward, left, up = out["disagreement_forward_left_up"]
    assert out["disagreement"] == pytest.approx(forward + left + up, abs=1e-3)
    assert forward > 0.3 and forward > 5 * (left + up)
    assert out["reversal_rate"] == 0.0 and out["labels"] == 320

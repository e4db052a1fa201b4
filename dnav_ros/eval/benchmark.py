"""``dnav benchmark``: the paper's Tables I-III in this simulator, mean +- std over seeds.

Every number is measured by :func:`dnav_ros.eval.evaluate.evaluate`; a row whose model was not
trained is printed as such, never filled in.
"""

from __future__ import annotations

import dataclasses
import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path

from dnav_ros.eval.baselines import make_baseline
from dnav_ros.eval.evaluate import (
    Controller,
    Privileged,
    evaluate,
    model_controller,
    scenario_for_eval,
)
from dnav_ros.eval.plots import table_figure
from dnav_ros.perception.config import PerceptionConfig
from dnav_ros.policy.export import load_policy, resolve_model

SCENARIOS = ("dense_static", "simple_dynamic", "medium_dynamic", "complex_dynamic")
NOT_TRAINED = "not trained yet"
NOTES = "<!-- hand-written notes below: dnav benchmark keeps them -->"
# The privileged planner: sees the simulator's ground truth (within r_s, or all of it).
EXPERT = "Expert (privileged, not deployable)"
EXPERT_OMNISCIENT = "Expert, omniscient (privileged, not deployable)"


@dataclasses.dataclass(frozen=True)
class Row:
    table: str
    label: str
    scenario: str
    model: str | None = None  # model spec, or None for a baseline
    baseline: str | None = None
    way_goal: bool | None = None  # override the scenario's way-goal targets
    odom_noise: float | None = None
    range_noise: float | None = None


def protocol() -> list[Row]:
    rows: list[Row] = []
    for scenario in SCENARIOS:
        rows.append(Row("I", "D-Nav", scenario, model="builtin:dnav_base"))
        rows.append(Row("I", "APF (reactive, same cloud)", scenario, baseline="apf"))
        rows.append(Row("I", EXPERT, scenario, baseline="expert"))
        rows.append(Row("I", EXPERT_OMNISCIENT, scenario, baseline="expert_omniscient"))
        rows.append(Row("I", "Global-only temporal depth (FHD-style)", scenario,
                        model="builtin:dnav_global_only"))
        rows.append(Row("I", "Single frame (no history)", scenario,
                        model="builtin:dnav_single_frame"))
    rows += [
        Row("II", "Base (goal only)", "ring_crossing", model="builtin:dnav_base", way_goal=False),
        Row("II", "+ Way-goal", "ring_crossing", model="builtin:dnav_base", way_goal=True),
        Row("II", "+ R_cross", "ring_crossing", model="builtin:dnav_cross_only"),
        Row("II", "Full (mission stage)", "ring_crossing", model="builtin:dnav_mission"),
        Row("II", EXPERT, "ring_crossing", baseline="expert"),
        Row("II", EXPERT_OMNISCIENT, "ring_crossing", baseline="expert_omniscient"),
        Row("III", "Global only", "medium_dynamic", model="builtin:dnav_global_only"),
        Row("III", "Local only", "medium_dynamic", model="builtin:dnav_local_only"),
        Row("III", "Top-1", "medium_dynamic", model="builtin:dnav_top1"),
        Row("III", "Top-3 (D-Nav)", "medium_dynamic", model="builtin:dnav_base"),
        Row("III", "Top-6", "medium_dynamic", model="builtin:dnav_top6"),
        Row("III", "History 6", "medium_dynamic", model="builtin:dnav_history6"),
        Row("III", "Odometry noise 0.3 m", "medium_dynamic", model="builtin:dnav_base",
            odom_noise=0.3),
        Row("III", "Range noise 0.3 m", "medium_dynamic", model="builtin:dnav_base",
            range_noise=0.3),
    ]
    return rows


def controller_for(row: Row) -> tuple[Controller | Privileged, PerceptionConfig] | None:
    """The row's controller, or None when its model has not been trained/shipped."""
    if row.baseline is not None:
        # The APF reads only the current depth grid, the expert no observation at all: one
        # frame, one bin (3x less perception).
        pcfg = PerceptionConfig(history=1, top_k=1)
        return make_baseline(row.baseline, pcfg), pcfg
    assert row.model is not None
    try:
        resolve_model(row.model)
    except FileNotFoundError:
        return None
    policy = load_policy(row.model)
    return model_controller(policy.module), policy.perception


def run_row(row: Row, episodes: int, seeds: list[int],
            log: Callable[[str], None] = print) -> dict:
    made = controller_for(row)
    result = {"table": row.table, "label": row.label, "scenario": row.scenario,
              "model": row.model or f"baseline:{row.baseline}"}
    if made is None:
        return {**result, "status": NOT_TRAINED}
    controller, pcfg = made
    sim = scenario_for_eval(row.scenario, row.odom_noise, row.range_noise)
    if row.way_goal is not None:
        sim = dataclasses.replace(sim, way_goal=row.way_goal)
    if sim.vehicle.max_speed != pcfg.max_speed:
        raise ValueError(f"{row.label}: model max_speed {pcfg.max_speed} != scenario's")
    per_seed = []
    for seed in seeds:
        t0 = time.monotonic()
        per_seed.append(evaluate(controller, sim, episodes, seed, pcfg))
        log(f"  {row.table:>3} {row.label:<40} {row.scenario:<16} seed {seed}: "
            f"SR {per_seed[-1]['success']:.2f} CR {per_seed[-1]['collision']:.2f} "
            f"v {per_seed[-1]['mean_speed']:.2f} ({time.monotonic() - t0:.0f} s)")
    stats = {}
    for key in per_seed[0]:
        values = [s[key] for s in per_seed]
        stats[key] = {"mean": statistics.fmean(values),
                      "std": statistics.stdev(values) if len(values) > 1 else 0.0}
    return {**result, "status": "measured", "episodes": episodes, "seeds": seeds, **stats}


def fmt(result: dict, key: str) -> str:
    if result["status"] != "measured":
        return "—"
    return f"{result[key]['mean']:.2f} ± {result[key]['std']:.2f}"


def write_markdown(results: list[dict], path: Path) -> None:
    """The tables as Markdown at ``path``, a success-rate figure per table beside it
    (``<stem>_table_<I|II|III>.png``), the hand-written notes after :data:`NOTES` kept."""
    header = {
        "I": ("Table I — all scenarios", ("success", "collision", "mean_speed"),
              ("SR", "CR", "Vel (m/s)")),
        "II": ("Table II — ring crossing", ("crossed", "collision", "success"),
               ("Cross rate", "CR", "SR")),
        "III": ("Table III — perception ablations", ("success", "collision", "mean_speed"),
                ("SR", "CR", "Vel (m/s)")),
    }
    lines = [
        "# Benchmark results",
        "",
        "Generated by `dnav benchmark`: mean ± std over evaluation seeds (column *runs*: "
        "episodes x seeds) on held-out worlds of this project's simulator (evaluation seeds "
        "never overlap training seeds). "
        f"Rows marked *{NOT_TRAINED}* have no trained model yet: nothing is filled in for them.",
        "",
    ]
    for table, (title, keys, names) in header.items():
        rows = [r for r in results if r["table"] == table]
        if not rows:
            continue
        lines += [f"## {title}", ""]
        figure = path.with_name(f"{path.stem}_table_{table}.png")
        if table_figure(results, table, title, figure):
            lines += [f"![{title}: success rate per method]({figure.name})", ""]
        lines += ["| Method | Scenario | runs | " + " | ".join(names) + " |",
                  "|---|---|---|" + "---|" * len(names)]
        for r in rows:
            if r["status"] == "measured":
                runs = f"{r['episodes']} x {len(r['seeds'])}"
                cells = [fmt(r, k) for k in keys]
            else:
                runs, cells = "—", [f"*{NOT_TRAINED}*"] + ["—"] * (len(keys) - 1)
            lines.append(
                f"| {r['label']} | {r['scenario']} | {runs} | " + " | ".join(cells) + " |"
            )
        lines.append("")
    # What follows the marker is written by hand (how the rows were produced, what they show):
    # kept as it is.
    notes = path.read_text().partition(NOTES)[2] if path.exists() else ""
    lines += [NOTES + notes] if notes else [NOTES, ""]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))


def run_benchmark(
    episodes: int,
    seeds: list[int],
    out: Path,
    tables: tuple[str, ...],
    only: list[str] | None = None,
) -> list[dict]:
    """Run the protocol's rows (of ``tables``; ``only``: rows whose label contains one of
    these strings), append each result to ``out``'s .jsonl as it is measured, and rewrite
    ``out`` from every row recorded there (the latest measurement of each row wins), so that
    the protocol can be run in pieces, in parallel processes."""
    jsonl = out.with_suffix(".jsonl")
    jsonl.parent.mkdir(parents=True, exist_ok=True)
    for row in protocol():
        if row.table not in tables or (only and not any(s in row.label for s in only)):
            continue
        result = run_row(row, episodes, seeds)
        with open(jsonl, "a") as fh:
            fh.write(json.dumps(result) + "\n")
    latest: dict[tuple[str, str, str], dict] = {}
    for line in jsonl.read_text().splitlines():
        result = json.loads(line)
        latest[(result["table"], result["label"], result["scenario"])] = result
    order = {(r.table, r.label, r.scenario): i for i, r in enumerate(protocol())}
    results = sorted(latest.values(), key=lambda r: order.get(
        (r["table"], r["label"], r["scenario"]), len(order)))
    write_markdown(results, out)
    return results

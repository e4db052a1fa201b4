"""``dnav benchmark``: the paper's Tables I-III in this simulator, mean +- std over seeds.

Every number is measured by :func:`dnav_ros.eval.evaluate.evaluate`; a row whose model was not
trained is printed as such, never filled in. The shipped models are package models
(``builtin:``); the ablations' variants (``dnav_ros.train.variants``) are trained by
``dnav benchmark --train ROW`` into a models folder outside the package.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path

from dnav_ros.config import to_dict
from dnav_ros.eval.baselines import make_baseline
from dnav_ros.eval.evaluate import (
    Controller,
    Privileged,
    Shielded,
    evaluate,
    model_controller,
    scenario_for_eval,
)
from dnav_ros.eval.plots import table_figure
from dnav_ros.navigator.shield import ShieldConfig
from dnav_ros.perception.config import PerceptionConfig
from dnav_ros.policy.export import load_policy, model_fingerprint, resolve_model
from dnav_ros.sim.config import SimConfig
from dnav_ros.train.variants import DEFAULT_MODELS, variant_model

SCENARIOS = ("dense_static", "simple_dynamic", "medium_dynamic", "complex_dynamic")
EXTRA_SCENARIOS = ("projectile", "forest")
NOT_TRAINED = "not trained yet"
NOT_MEASURED = "not measured yet"
NOTES = "<!-- hand-written notes below: dnav benchmark keeps them -->"
# The privileged planner: sees the simulator's ground truth (within r_s, or all of it).
EXPERT = "Expert (privileged, not deployable)"
EXPERT_OMNISCIENT = "Expert, omniscient (privileged, not deployable)"
# The same model with the navigator's safety shield behind it (as the node flies by default).
SHIELDED = "D-Nav + shield"


@dataclasses.dataclass(frozen=True)
class Row:
    table: str
    label: str
    scenario: str
    model: str | None = None  # a model spec (builtin:NAME or a path)
    baseline: str | None = None
    variant: str | None = None  # a trained variant (dnav_ros.train.variants.VARIANTS)
    way_goal: bool | None = None  # override the scenario's way-goal targets
    odom_noise: float | None = None  # LIO-like error of this RMS (m)
    range_noise: float | None = None
    odom_white_noise: float | None = None  # white position noise (a stress test)
    shield: bool = False  # the navigator's safety shield behind the controller

    @property
    def spec(self) -> str:
        """What flies the row, as recorded with its result."""
        if self.variant is not None:
            spec = f"variant:{self.variant}"
        else:
            spec = self.model or f"baseline:{self.baseline}"
        return f"{spec} + shield {shield_fingerprint()}" if self.shield else spec


def shield_fingerprint() -> str:
    """The first 8 hex digits of the SHA-256 of the shield's default settings: a shield row
    measured with other settings is not shown as today's."""
    text = json.dumps(to_dict(ShieldConfig()), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:8]


def protocol() -> list[Row]:
    """Every row of Tables I-III. The ablations and the comparator they are measured against
    (``dnav_pipeline``: the unchanged network) are variants trained by one pipeline; the
    shipped models have their own rows."""
    rows: list[Row] = []
    for scenario in SCENARIOS:
        rows += [
            Row("I", "D-Nav", scenario, model="builtin:dnav_base"),
            Row("I", SHIELDED, scenario, model="builtin:dnav_base", shield=True),
            Row("I", "APF (reactive, same cloud)", scenario, baseline="apf"),
            Row("I", EXPERT, scenario, baseline="expert"),
            Row("I", EXPERT_OMNISCIENT, scenario, baseline="expert_omniscient"),
            Row("I", "D-Nav, ablation pipeline", scenario, variant="dnav_pipeline"),
            Row("I", "Global-only temporal depth (FHD-style)", scenario,
                variant="dnav_global_only"),
            Row("I", "Single frame (no history)", scenario, variant="dnav_single_frame"),
            Row("I", "Flow-aided depth (FAF-style)", scenario, variant="dnav_flow"),
        ]
    # Beyond the paper's four: the tossed ball (its Fig. 7 D edge case) and a forest /
    # warehouse aisle, flown by the shipped model and the baselines.
    for scenario in EXTRA_SCENARIOS:
        rows += [
            Row("I", "D-Nav", scenario, model="builtin:dnav_base"),
            Row("I", SHIELDED, scenario, model="builtin:dnav_base", shield=True),
            Row("I", "APF (reactive, same cloud)", scenario, baseline="apf"),
            Row("I", EXPERT, scenario, baseline="expert"),
        ]
    rows += [
        # Table II's four rows are stage-2 fine-tunes of one student; evaluated with the
        # way-goal state as they were trained.
        Row("II", "Base (goal only)", "ring_crossing", variant="dnav_ring_base", way_goal=False),
        Row("II", "+ Way-goal", "ring_crossing", variant="dnav_ring_way_goal", way_goal=True),
        Row("II", "+ R_cross", "ring_crossing", variant="dnav_ring_cross", way_goal=False),
        Row("II", "Full (way-goal and R_cross)", "ring_crossing", variant="dnav_ring_full",
            way_goal=True),
        Row("II", "D-Nav mission model (shipped)", "ring_crossing",
            model="builtin:dnav_mission"),
        Row("II", "D-Nav mission model + shield", "ring_crossing",
            model="builtin:dnav_mission", shield=True),
        Row("II", EXPERT, "ring_crossing", baseline="expert"),
        Row("II", EXPERT_OMNISCIENT, "ring_crossing", baseline="expert_omniscient"),
        Row("III", "Global only", "medium_dynamic", variant="dnav_global_only"),
        Row("III", "Local only", "medium_dynamic", variant="dnav_local_only"),
        Row("III", "Top-1", "medium_dynamic", variant="dnav_top1"),
        Row("III", "Top-3 (D-Nav, ablation pipeline)", "medium_dynamic",
            variant="dnav_pipeline"),
        Row("III", "Top-6", "medium_dynamic", variant="dnav_top6"),
        Row("III", "History 6", "medium_dynamic", variant="dnav_history6"),
        # The paper's "With noise (mu_sense = 0.3 m)": range noise and LIO-like odometry
        # error together; then each alone, and white odometry noise as a stress test.
        Row("III", "With noise 0.3 m (shipped D-Nav)", "medium_dynamic",
            model="builtin:dnav_base", odom_noise=0.3, range_noise=0.3),
        Row("III", "Odometry error 0.3 m, LIO-like (shipped D-Nav)", "medium_dynamic",
            model="builtin:dnav_base", odom_noise=0.3),
        Row("III", "Range noise 0.3 m (shipped D-Nav)", "medium_dynamic",
            model="builtin:dnav_base", range_noise=0.3),
        Row("III", "White odometry noise 0.3 m, stress (shipped D-Nav)", "medium_dynamic",
            model="builtin:dnav_base", odom_white_noise=0.3),
    ]
    return rows


def select_rows(tables: tuple[str, ...], only: list[str] | None = None,
                variants_only: bool = False) -> list[Row]:
    """The protocol's rows of ``tables`` whose label contains one of ``only`` (all: None);
    ``variants_only``: of those, the rows a trained variant flies."""
    return [row for row in protocol()
            if row.table in tables and (not only or any(s in row.label for s in only))
            and (row.variant is not None or not variants_only)]


def model_file(row: Row, models: Path = DEFAULT_MODELS) -> Path | None:
    """The model file that flies ``row`` (None for a baseline); a variant's may not exist yet."""
    if row.variant is not None:
        return variant_model(models, row.variant)
    return None if row.model is None else resolve_model(row.model)


def controller_for(
    row: Row, models: Path = DEFAULT_MODELS,
) -> tuple[Controller | Privileged, PerceptionConfig] | None:
    """The row's controller, or None when its model has not been trained (a variant not yet
    exported into ``models``)."""
    if row.baseline is not None:
        # The APF reads only the current depth grid, the expert no observation at all: one
        # frame, one bin (3x less perception).
        pcfg = PerceptionConfig(history=1, top_k=1)
        return make_baseline(row.baseline, pcfg), pcfg
    path = model_file(row, models)
    assert path is not None
    if not path.exists():
        return None
    policy = load_policy(path)
    controller = model_controller(policy.module)
    return (Shielded(controller) if row.shield else controller), policy.perception


def row_scenario(row: Row) -> SimConfig:
    """The simulator configuration the row is flown in."""
    sim = scenario_for_eval(row.scenario, row.odom_noise, row.range_noise, row.odom_white_noise)
    if row.way_goal is not None:
        sim = dataclasses.replace(sim, way_goal=row.way_goal)
    return sim


def scenario_fingerprint(sim: SimConfig) -> str:
    """The first 16 hex digits of the SHA-256 of every value of the scenario: which definition
    a result was measured in, so that one measured before a scenario changed is not shown."""
    text = json.dumps(to_dict(sim), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def run_row(row: Row, episodes: int, seeds: list[int],
            log: Callable[[str], None] = print, models: Path = DEFAULT_MODELS) -> dict:
    made = controller_for(row, models)
    result = {"table": row.table, "label": row.label, "scenario": row.scenario,
              "model": row.spec}
    if made is None:
        return {**result, "status": NOT_TRAINED}
    path = model_file(row, models)
    if path is not None:
        result["model_sha256"] = model_fingerprint(path)
    controller, pcfg = made
    sim = row_scenario(row)
    result["scenario_sha256"] = scenario_fingerprint(sim)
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
    if result["status"] != "measured" or key not in result:
        return "—"
    return f"{result[key]['mean']:.2f} ± {result[key]['std']:.2f}"


def write_markdown(results: list[dict], path: Path) -> None:
    """The tables as Markdown at ``path``, a success-rate figure per table beside it
    (``<stem>_table_<I|II|III>.png``), the hand-written notes after :data:`NOTES` kept."""
    header = {
        "I": ("Table I — all scenarios", ("success", "collision", "mean_speed", "shield_rate"),
              ("SR", "CR", "Vel (m/s)", "Shield")),
        "II": ("Table II — ring crossing", ("crossed", "collision", "success", "shield_rate"),
               ("Cross rate", "CR", "SR", "Shield")),
        "III": ("Table III — perception ablations", ("success", "collision", "mean_speed"),
                ("SR", "CR", "Vel (m/s)")),
    }
    lines = [
        "# Benchmark results",
        "",
        "Generated by `dnav benchmark`: mean ± std over evaluation seeds (column *runs*: "
        "episodes x seeds) on held-out worlds of this project's simulator (evaluation seeds "
        "never overlap training seeds). "
        "*Shield*: the fraction of ticks whose command the safety shield changed (rows "
        "flown behind it). "
        f"Rows marked *{NOT_TRAINED}* have no trained model yet, *{NOT_MEASURED}* one not "
        "measured since it was trained: nothing is filled in for them.",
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
                runs, cells = "—", [f"*{r['status']}*"] + ["—"] * (len(keys) - 1)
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
    rows: list[Row],
    episodes: int,
    seeds: list[int],
    out: Path,
    models: Path = DEFAULT_MODELS,
) -> list[dict]:
    """Measure ``rows``, append each measurement to ``out``'s .jsonl, and rewrite ``out`` with
    every row of the protocol from what is recorded there (the latest measurement of each row
    wins), so that the protocol can be run in pieces, in parallel processes. A measurement
    counts only while its row is flown by the same model file (its spec and fingerprint) in the
    same scenario definition (:func:`scenario_fingerprint`): a retrained or replaced model's
    rows, and every row of a changed scenario, read *not measured yet* until they are measured
    again. A variant whose model is not in ``models`` (a clone without the results artefacts) keeps
    its latest recorded figures, or reads *not trained yet*."""
    jsonl = out.with_suffix(".jsonl")
    jsonl.parent.mkdir(parents=True, exist_ok=True)
    for row in rows:
        result = run_row(row, episodes, seeds, models=models)
        if result["status"] == "measured":
            with open(jsonl, "a") as fh:
                fh.write(json.dumps(result) + "\n")
    recorded: dict[tuple[str, ...], dict] = {}  # by row and model, and by file too
    for line in jsonl.read_text().splitlines() if jsonl.exists() else []:
        result = json.loads(line)
        if result["status"] == "measured":
            key = (result["table"], result["label"], result["scenario"], result["model"],
                   result.get("scenario_sha256"))
            recorded[key] = recorded[(*key, result.get("model_sha256"))] = result
    results = []
    for row in protocol():
        key = (row.table, row.label, row.scenario, row.spec,
               scenario_fingerprint(row_scenario(row)))
        path = model_file(row, models)
        missing = path is not None and not path.exists()
        if missing:
            found = recorded.get(key)
        else:
            found = recorded.get((*key, None if path is None else model_fingerprint(path)))
        if found is None:
            found = {"table": row.table, "label": row.label, "scenario": row.scenario,
                     "model": row.spec, "status": NOT_TRAINED if missing else NOT_MEASURED}
        results.append(found)
    write_markdown(results, out)
    return results

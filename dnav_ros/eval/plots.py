"""One figure per benchmark table: each measured method's success rate per scenario, as bars
with the standard deviation over the evaluation seeds as error bars (written next to the
Markdown by ``dnav benchmark``)."""

from __future__ import annotations

from pathlib import Path


def table_figure(results: list[dict], table: str, title: str, path: Path) -> bool:
    """Plot ``table``'s measured rows into ``path`` (PNG); False, and nothing written, when the
    table has no measured row. The value shown is the success rate (Table II: its SR column,
    arrival after the crossing)."""
    rows = [r for r in results if r["table"] == table and r["status"] == "measured"]
    if not rows:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    methods = list(dict.fromkeys(r["label"] for r in rows))
    by = {(r["label"], r["scenario"]): r["success"] for r in rows}
    width = 0.8 / len(methods)
    fig, ax = plt.subplots(figsize=(3.5 + max(2.0, 0.35 * len(methods)) * len(scenarios), 4.2))
    for i, method in enumerate(methods):
        xs, means, stds = [], [], []
        for j, scenario in enumerate(scenarios):
            if (method, scenario) in by:
                xs.append(j - 0.4 + (i + 0.5) * width)
                means.append(by[method, scenario]["mean"])
                stds.append(by[method, scenario]["std"])
        ax.bar(xs, means, width, yerr=stds, capsize=3, label=method)
    ax.set_xticks(range(len(scenarios)), [name.replace("_", "\n") for name in scenarios])
    ax.set_ylim(0.0, 1.05)
    ax.set_ylabel("success rate (mean ± std over seeds)")
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True

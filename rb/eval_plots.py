"""The plots of ``rb eval``'s report: PNG files drawn from the results tables.

matplotlib (Agg backend) is imported inside :func:`write_plots`, so that the tables and the report's text need only
numpy; no MuJoCo, no JAX.
"""

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rb.eval_records import DIRECT, grippers, method_runs, of_gripper
from rb.eval_tables import PAPER, class_success, direct_summary, method_table
from rbcore.errors import ConfigError


def write_plots(records: Sequence[dict[str, Any]], out_dir: str | Path) -> list[Path]:
    """Writes the evaluation plots as PNG files in ``out_dir``, one panel per gripper present.

    Files: ``success.png`` (overall % per method, ± std over seeds, paper values as markers),
    ``planning_time.png`` and ``trajectory_length.png`` (box plots over all reoriented records),
    ``class_success.png`` (success % per target class and method), ``failure_stages.png`` (failure-stage counts per
    method and of the direct filter).

    Returns:
      The paths written, in the order above.

    Raises:
      ConfigError: ``records`` is empty.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not records:
        raise ConfigError("no eval records to plot")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    gs = grippers(records)
    tables = {g: method_table(records, g) for g in gs}
    paths = []

    def panels(name: str, title: str, width: float = 5.0):
        fig, axes = plt.subplots(1, len(gs), figsize=(width * len(gs), 4), squeeze=False)
        fig.suptitle(title)
        paths.append(out_dir / name)
        return fig, axes[0]

    def save(fig) -> None:
        fig.tight_layout()
        fig.savefig(paths[-1], dpi=80)
        plt.close(fig)

    fig, axes = panels("success.png", "Overall success (kept tasks)")
    for ax, g in zip(axes, gs, strict=True):
        rows = tables[g]
        x = np.arange(len(rows))
        err = [r.overall_std or 0.0 for r in rows]
        ax.bar(x, [r.overall for r in rows], yerr=err, capsize=4, label="ours (mean ± std over seeds)")
        marked = [(i, PAPER[g, r.method].overall) for i, r in enumerate(rows) if (g, r.method) in PAPER]
        if marked:
            ax.plot(*zip(*marked, strict=True), "k_", markersize=24, markeredgewidth=2, label="paper")
        ax.set_xticks(x, [r.method for r in rows], rotation=20)
        ax.set(title=g, xlabel="method", ylabel="overall success %", ylim=(0, 118), yticks=range(0, 101, 20))
        ax.legend(loc="upper center", ncol=2, fontsize="small")
    save(fig)

    for name, key, label in (
        ("planning_time.png", "planning_s", "reorientation planning time (s)"),
        ("trajectory_length.png", "trajectory_rad", "reorientation trajectory length (rad)"),
    ):
        fig, axes = panels(name, f"{label[0].upper()}{label[1:]}, all reoriented tasks")
        for ax, g in zip(axes, gs, strict=True):
            by_method = method_runs(of_gripper(records, g))
            data = [
                [r[key] for r in runs.values() if r["reoriented"] and r[key] is not None] for runs in by_method.values()
            ]
            if not data:  # only the direct filter ran
                ax.text(0.5, 0.5, "no method records", ha="center", va="center", transform=ax.transAxes)
            else:
                ax.boxplot(data, tick_labels=list(by_method))
            ax.tick_params(axis="x", labelrotation=20)
            ax.set(title=g, xlabel="method", ylabel=label)
        save(fig)

    fig, axes = panels("class_success.png", "Success per target class", width=7.0)
    for ax, g in zip(axes, gs, strict=True):
        cs = class_success(records, g)
        classes = sorted({c.target_class for c in cs})
        methods = sorted({c.method for c in cs})
        w = 0.8 / max(len(methods), 1)
        for j, m in enumerate(methods):
            pct = {c.target_class: c.percent for c in cs if c.method == m}
            ax.bar(np.arange(len(classes)) + j * w, [pct.get(c, 0.0) for c in classes], w, label=m)
        ax.set_xticks(np.arange(len(classes)) + 0.4 - w / 2, classes, rotation=30, ha="right")
        ax.set(title=g, xlabel="target class", ylabel="success %", ylim=(0, 118), yticks=range(0, 101, 20))
        ax.legend(loc="upper center", ncol=max(len(methods), 1), fontsize="small")
    save(fig)

    fig, axes = panels("failure_stages.png", "Failure stages", width=7.0)
    for ax, g in zip(axes, gs, strict=True):
        counts = {f"{DIRECT} (unplanned)": dict(direct_summary(records, g).stages)}
        counts |= {r.method: dict(r.failure_stages) for r in tables[g]}
        stages = sorted({s for c in counts.values() for s in c})
        w = 0.8 / len(counts)
        for j, (m, c) in enumerate(counts.items()):
            ax.barh(np.arange(len(stages)) + j * w, [c.get(s, 0) for s in stages], w, label=m)
        ax.set_yticks(np.arange(len(stages)) + 0.4 - w / 2, stages)
        ax.set(title=g, xlabel="records", ylabel="failure stage")
        ax.legend(fontsize="small")
    save(fig)
    return paths

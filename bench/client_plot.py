"""client.png: where the client loop's time goes per input kind, and its real-time factor."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def plot(path: Path, report: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys: list[str] = report["split_keys"]
    rows: list[tuple[str, dict[str, Any]]] = []
    for kind, r in report["inputs"].items():
        if "per_step" in r:
            rows.append((f"{kind} (per step)", r["per_step"]))
        rows.append((kind, r))
    fig, (ax, axf) = plt.subplots(1, 2, figsize=(12, 0.6 * len(rows) + 2), sharey=True)
    y = list(range(len(rows)))
    left = [0.0] * len(rows)
    for key in keys:
        widths = [r["split_ms_per_step"][key] for _, r in rows]
        ax.barh(y, widths, left=left, label=key)
        left = [a + b for a, b in zip(left, widths, strict=True)]
    budget = report["timestep_s"] * 1e3 / report["target_realtime_factor"]
    ax.axvline(budget, color="k", ls="--", lw=1, label=f"{budget:.2f} ms (factor 3)")
    ax.set_yticks(y, [name for name, _ in rows])
    ax.set_xlabel("wall time per 2 ms step [ms]")
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(axis="x", alpha=0.3)
    factors = [r["realtime_factor"] for _, r in rows]
    axf.barh(y, factors, color=["tab:green" if f >= 3 else "tab:red" for f in factors])
    axf.axvline(report["target_realtime_factor"], color="k", ls="--", lw=1)
    for i, f in enumerate(factors):
        axf.text(f, i, f" {f:.1f}", va="center", fontsize=8)
    axf.set_xlabel("real-time factor (simulated / wall)")
    load = report["load_average"][0]
    fig.suptitle(f"pliant bench client: the performer's loop (load {load:.1f})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

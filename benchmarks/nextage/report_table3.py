"""Tables and figure of ``teleop_table3.py`` from its JSONL records (Table III, Table IV, Fig. 8, disturbance)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from teleop_table3 import wilson

PAPER = {("trained", "grabbed"): "88.9 % (8/9)", ("trained", "grabbed+folded"): "88.9 % (8/9)",
         ("untrained", "grabbed"): "77.8 % (7/9)", ("untrained", "grabbed+folded"): "66.7 % (6/9)",
         ("total", "grabbed"): "83.3 % (15/18)", ("total", "grabbed+folded"): "77.8 % (14/18)"}  # fmt: skip


def rate(flags: list[bool]) -> str:
    k, n = int(sum(flags)), len(flags)
    if n == 0:
        return "-"
    lo, hi = wilson(k, n)
    return f"{100 * k / n:.1f} % ({k}/{n}) [{100 * lo:.0f}-{100 * hi:.0f}]"


def variant_of(r: dict) -> str:
    """The model a record's trial ran (records from before variants were named: mode and demonstrations)."""
    return r.get("variant") or (f"{r['mode']} mode, {r['demos']} demonstrations" if r["who"] != "operator" else "operator")


def tag_of(r: dict) -> str:
    """File-name tag of a record's variant (``teleop_table3.variant``'s)."""
    sets = r["key"].split("/")[3:-3] if r["who"] != "operator" else []
    return f"{r['mode']}_{r['demos']}" + "".join("_" + p.replace("=", "-") for p in sets)


def behaviours(recs: list[dict]) -> dict[str, list[bool]]:
    return {
        "grabbed": [r["grabbed"] for r in recs],
        "grabbed+folded": [r["grabbed"] and r["folded"] for r in recs],
        "full task (home, fold kept)": [r["success"] for r in recs],
    }


def table3(records: list[dict], who: str, mode: str, paper: bool = True) -> list[str]:
    rows = [r for r in records if r["who"] == who and variant_of(r) == mode and not r["disturbed"]]
    cells = {"trained": [r for r in rows if r["cell"] == "trained"], "untrained": [r for r in rows if r["cell"] == "untrained"], "total": rows}
    out = ["| cloth | behaviour | this run, 95 % Wilson interval |" + (" paper |" if paper else ""), "|---|---|---|" + ("---|" if paper else "")]
    for cell, recs in cells.items():
        for name, flags in behaviours(recs).items():
            out.append(f"| {cell} | {name} | {rate(flags)} |" + (f" {PAPER.get((cell, name), '-')} |" if paper else ""))
    return out


def table4(records: list[dict], mode: str) -> list[str]:
    rows = sorted((r for r in records if r["who"] == "teleop" and variant_of(r) == mode and not r["disturbed"]), key=lambda r: (r["cloth"], r["seed"]))
    out = ["| type | seed | grabbed | folded | A.C. rate | steps |", "|---|---|---|---|---|---|"]
    for r in rows:
        ac = f"{100 * r['area_changed']:.1f} %" if r["grabbed"] and r["folded"] else f"failed ({100 * r['area_changed']:.1f} %)"
        out.append(f"| {r['cloth']} | {r['seed']} | {'yes' if r['grabbed'] else 'no'} | {'yes' if r['folded'] else 'no'} | {ac} | {r['steps']} |")
    ok = [r["area_changed"] for r in rows if r["grabbed"] and r["folded"]]
    if ok:
        out.append(f"\nArea changed rate of the folded trials: mean {100 * np.mean(ok):.1f} %, range {100 * min(ok):.1f}-{100 * max(ok):.1f} % (paper: 54.2-66.0 %).")
    return out


def disturbance(records: list[dict], mode: str) -> list[str]:
    moved = [r for r in records if r["who"] == "teleop" and variant_of(r) == mode and r["disturbed"]]
    if not moved:
        return []
    keys = {(r["cloth"], r["seed"]) for r in moved}
    still = [r for r in records if r["who"] == "teleop" and variant_of(r) == mode and not r["disturbed"] and (r["cloth"], r["seed"]) in keys]
    out = ["| trials | grabbed | grabbed+folded | full task |", "|---|---|---|---|"]
    for name, recs in (("cloth moved mid-episode", moved), ("same seeds, undisturbed", still)):
        b = behaviours(recs)
        out.append(f"| {name} | {rate(b['grabbed'])} | {rate(b['grabbed+folded'])} | {rate(b['full task (home, fold kept)'])} |")
    return out


def figure(records: list[dict], mode: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    grid = np.linspace(0, 1, 101)
    for cell, colour in (("trained", "tab:blue"), ("untrained", "tab:orange")):
        rows = [r for r in records if r["who"] == "teleop" and variant_of(r) == mode and not r["disturbed"] and r["cell"] == cell]
        if not rows:
            continue
        ac = np.array([r["area_changed"] if r["grabbed"] and r["folded"] else -1.0 for r in rows])
        axes[0].plot(100 * grid, [100 * np.mean(ac >= g) for g in grid], color=colour, label=f"{cell} cloths (n={len(rows)})")
        for i, r in enumerate(sorted(rows, key=lambda r: (r["cloth"], r["seed"]))):
            ok = r["grabbed"] and r["folded"]
            axes[1].scatter(i if cell == "trained" else i + 0.5 + len(rows), 100 * r["area_changed"], color=colour, marker="o" if ok else "x")
    axes[0].set_xlabel("area changed rate threshold (%)")
    axes[0].set_ylabel("trials folded with at least that change (%)")
    axes[0].set_title("Fig. 8: success rate vs area changed")
    axes[0].legend()
    axes[1].axhspan(54.2, 66.0, color="grey", alpha=0.2, label="paper's range")
    axes[1].set_xlabel("trial (by cloth type; x: not grabbed+folded)")
    axes[1].set_ylabel("area changed rate (%)")
    axes[1].set_title("Table IV: area changed per trial")
    axes[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(records: list[dict], out: Path, data_dir: Path) -> None:
    modes = sorted({variant_of(r) for r in records if r["who"] == "teleop"})
    lines = ["# Teleop-replay on Cloth Fold: Tables III-IV, Fig. 8 and the disturbance test", ""]
    lines.append(f"Generated by `benchmarks/nextage/teleop_table3.py` from `{out.name}.jsonl`; rates with 95 % Wilson intervals.")
    for mode in modes:
        tag = tag_of(next(r for r in records if r["who"] == "teleop" and variant_of(r) == mode))
        fit = data_dir / f"teleop_{tag}.fit.json"
        fitted = json.loads(fit.read_text()) if fit.exists() else {}
        lines += ["", f"## Online generation, {mode} (P = 0)", ""]
        if fitted.get("dcae_from"):  # teleop_select.py: a TDNN refitted on another model's DCAE
            lines.append(f"TDNN fitted in {fitted['fit_seconds']:.0f} s (final loss {fitted['tdnn_loss']:.4f}) on the DCAE of `{fitted['dcae_from']}` "
                         "(`teleop_select.py`, chosen on the selection seeds; see the end).")  # fmt: skip
        elif fitted:
            lines.append(f"Model fitted in {fitted['fit_seconds']:.0f} s (final DCAE loss {fitted['dcae_loss']:.4f}, TDNN loss {fitted['tdnn_loss']:.4f}).")
        steps = [r["steps"] for r in records if r["who"] == "teleop" and variant_of(r) == mode and r["success"]]
        if steps:
            lines.append(f"Successful trials took {np.mean(steps):.0f} steps on average ({min(steps)}-{max(steps)}).")
        lines += ["", "### Table III: success rate by performed behaviour", "", *table3(records, "teleop", mode)]
        lines += ["", "### Table IV: area changed rate per trial", "", *table4(records, mode)]
        dist = disturbance(records, mode)
        if dist:
            lines += ["", "### Reiteration: the cloth moved while the robot reaches for it", "", *dist]
        figure(records, mode, out.parent / f"{out.name}_{tag}.png")
        lines += ["", f"![Fig. 8 and Table IV]({out.name}_{tag}.png)"]
        quality = data_dir / f"quality_{tag}.md"
        if quality.exists():
            lines += ["", "### The reward's held-out quality (imitation + potential-based progress)", "", quality.read_text().replace("### ", "#### ")]
    if any(r["who"] == "operator" for r in records):
        lines += ["", "## The scripted operator on the same test seeds (ceiling)", "", *table3(records, "operator", "operator", paper=False)]
    lines += selection(out.parent / "teleop_selection.jsonl")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")


def selection(path: Path) -> list[str]:
    """The model-selection table from ``teleop_selection.jsonl`` (seeds 50000+, apart from the test seeds):
    grabbed + folded per variant, trained and untrained cloths, in the order the variants were measured."""
    if not path.exists():
        return []
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    order: dict[str, dict[str, list[bool]]] = {}
    for r in rows:
        cell = order.setdefault(r["variant"], {"trained": [], "untrained": []})
        cell["trained" if r["cloth"] in "ABC" else "untrained"].append(bool(r["grabbed"] and r["folded"]))
    out = ["", "## Model selection (seeds 50000+, `teleop_selection.jsonl`)", "",
           "Online generation alone (P = 0), 6 trials per cloth type; grabbed + folded of each cell.", "",
           "| variant | trained (A-C) | untrained (D-F) | total |", "|---|---|---|---|"]  # fmt: skip
    for name, cell in order.items():
        t, u = cell["trained"], cell["untrained"]
        out.append(f"| {name} | {sum(t)}/{len(t)} | {sum(u)}/{len(u)} | {sum(t) + sum(u)}/{len(t) + len(u)} |")
    notes = path.with_name("teleop_selection_notes.md")  # what the table says, written by hand, kept across regenerations
    if notes.exists():
        out += ["", notes.read_text().rstrip()]
    return out

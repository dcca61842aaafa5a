"""Results files: ``results.json``, a markdown table in the layout of the paper's Robomimic
table (one row per method, success rate mean ± std), and plots.

:func:`write_results` writes one evaluation (``lps eval``: ± over evaluation seeds).
:func:`write_experiment` writes an experiment's table (``lps experiment``): ± over training
seeds, steps to success, per method against BC of the same row label a paired bootstrap 95%
interval of the success difference and McNemar's exact p over all paired episodes, the policy
checkpoints chosen on dev episodes (with their learning curves) and the value diagnostics.
Every file names the split its episodes come from.
"""

from __future__ import annotations

import json
import textwrap
from pathlib import Path
from typing import Any

import numpy as np

from lpsdata.errors import LpsError
from lpstrain.policy.select import read_selection
from lpstrain.significance import bootstrap_mean, mcnemar_exact, mean_std, paired_bootstrap, steps_to_success
from lpstrain.training import value_run_name

LABELS = {"bc": "BC (Diffusion Policy)", "lps": "LPS", "vanilla": "LPS, vanilla value", "bootstrap": "LPS, bootstrap value",
          "consensus": "Consensus of the plans (no value)", "oracle": "Oracle choice (simulator lookahead)"}
VALUE_DIAGNOSTICS = ("value/cos_sim", "value/penalty", "value/return_expert", "value/return_policy")
"""Keys of the value stage's metrics.jsonl whose final values the report shows (when logged)."""
BOOTSTRAP_RESAMPLES = 10000
BOOTSTRAP_SEED = 0


def fmt_rate(mean: float, std: float) -> str:
    return f"{100 * mean:.1f} ± {100 * std:.1f}"


def fmt_steps(s: dict[str, Any] | None) -> str:
    if not s or s.get("mean") is None:
        return "–"
    return f"{s['mean']:.0f} / {s['median']:.0f}"


def results_table(rows: list[dict[str, Any]], task: str, spread: str = "seeds") -> str:
    """rows: ``{"label", "mean", "std", "episodes", "seeds"}`` (+ ``steps_to_success``) -> markdown."""
    lines = [f"| Method | {task} success (%), mean ± std over {spread} | steps to success, mean / median | episodes x {spread} |",
             "|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['label']} | {fmt_rate(r['mean'], r['std'])} | {fmt_steps(r.get('steps_to_success'))} "
                     f"| {r['episodes']} x {r['seeds']} |")
    return "\n".join(lines) + "\n"


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _bars(ax, rows: list[dict[str, Any]]) -> None:
    xs = range(len(rows))
    ax.bar(xs, [100 * r["mean"] for r in rows], yerr=[100 * r["std"] for r in rows], capsize=4,
           color=["#888888" if r.get("method") == "bc" else "#3a7bd5" for r in rows])
    ax.set_xticks(list(xs), [r["label"] for r in rows], rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 105)


def _title(ax, title: str, fontsize: float) -> None:
    """``title`` above ``ax``, wrapped to the axes' width (a title wider than its figure is cut
    off at the edges)."""
    width_pt = ax.get_position().width * ax.figure.get_figwidth() * 72
    ax.set_title(textwrap.fill(title, width=max(20, int(width_pt / (0.6 * fontsize)))), fontsize=fontsize)


def plot_rows(rows: list[dict[str, Any]], path: Path, title: str) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(max(4, 1.4 * len(rows)), 3.5), dpi=120)
    _bars(ax, rows)
    _title(ax, title, 9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def split_title(results: dict[str, Any]) -> str:
    split = results.get("split")
    return f"{split} episodes, horizon {results.get('max_steps')}" if split else "episodes of an unrecorded split"


def rows_from_results(results: dict[str, Any], prefix: str = "") -> list[dict[str, Any]]:
    rows = []
    for method, r in results["methods"].items():
        rows.append({"label": prefix + LABELS.get(method, method), "method": method, "mean": r["mean"], "std": r["std"],
                     "episodes": results["episodes_per_seed"], "seeds": len(results["seeds"]),
                     "steps_to_success": r.get("steps_to_success")})
    return rows


def write_results(results: dict[str, Any], out_dir: Path) -> dict[str, Any]:
    """``results.json``, ``results.md`` and ``success.png`` of one evaluation. Where BC is among
    the methods, every other method gets its paired comparison against BC over all the
    evaluation's episodes (``vs_bc``, in the json and as a table with a plain verdict in the md).
    Returns what was written to ``results.json``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    doc = {**results, "methods": {m: dict(r) for m, r in results["methods"].items()}}
    rows = rows_from_results(doc)
    unpaired = []
    if "bc" in doc["methods"]:
        bc = episode_outcomes(doc, "bc", doc.get("train_seed", 0))
        for row in rows:
            if row["method"] == "bc":
                continue
            eps = episode_outcomes(doc, row["method"], doc.get("train_seed", 0))
            if set(eps) != set(bc):  # e.g. results kept from runs with other episode counts
                unpaired.append(f"{row['label']} and BC were not evaluated on the same episodes: no paired comparison.")
                continue
            row["vs_bc"] = paired_against(eps, bc, row["label"])
            doc["methods"][row["method"]]["vs_bc"] = row["vs_bc"]
    (out_dir / "results.json").write_text(json.dumps(doc, indent=2))
    title = f"{doc['task']} ({doc['robot']}), {doc['experiment']}, {split_title(doc)}"
    md = [f"## {title}", "", results_table(rows, doc["task"], "evaluation seeds"), *paired_markdown(rows, doc.get("split")),
          *unpaired]
    (out_dir / "results.md").write_text("\n".join(md))
    plot_rows(rows, out_dir / "success.png", title)
    return doc


# ---------------------------------------------------------------------------- experiment
def episode_outcomes(results: dict[str, Any], method: str, train_seed: int) -> dict[tuple[int, int, int], tuple[bool, int]]:
    """``{(train seed, episode seed, episode index): (success, length)}`` of one method's evaluation."""
    out = {}
    for r in results["methods"][method]["per_seed"].values():
        for i, (s, n, es) in enumerate(zip(r["successes"], r["lengths"], r["seeds"])):
            out[train_seed, int(es), i] = (bool(s), int(n))
    return out


def final_metrics(run_dir: Path, keys: tuple[str, ...] = VALUE_DIAGNOSTICS) -> dict[str, float]:
    """The last logged value of each of ``keys`` in a run's metrics.jsonl (keys never logged are
    left out). A ``group/name`` key is also read as ``name`` where a run logged it unprefixed."""
    f = Path(run_dir) / "metrics.jsonl"
    out: dict[str, float] = {}
    if f.is_file():
        for line in f.read_text().splitlines():
            if line.strip():
                row = json.loads(line)
                for k in keys:
                    for name in (k, k.split("/", 1)[-1]):
                        if name in row:
                            out[k] = float(row[name])
                            break
    return out


def paired_against(rows_eps: dict[tuple, tuple[bool, int]], bc_eps: dict[tuple, tuple[bool, int]], what: str) -> dict[str, Any]:
    """Paired bootstrap interval and McNemar's p of a method against BC on their common episodes
    (which must be all of each one's)."""
    if set(rows_eps) != set(bc_eps):
        raise LpsError(f"{what}: the method and BC were not evaluated on the same episodes "
                       f"({len(set(rows_eps) ^ set(bc_eps))} episodes differ); paired statistics need the same ones")
    keys = sorted(rows_eps)
    a = [rows_eps[k][0] for k in keys]
    b = [bc_eps[k][0] for k in keys]
    boot = paired_bootstrap(a, b, resamples=BOOTSTRAP_RESAMPLES, seed=BOOTSTRAP_SEED)
    mc = mcnemar_exact(a, b)
    # steps to success on the episodes both solve: the same episodes on both sides, so a method
    # that succeeds less often cannot look faster by keeping only its easy successes
    both = [rows_eps[k][1] - bc_eps[k][1] for k in keys if rows_eps[k][0] and bc_eps[k][0]]
    steps = None
    if both:
        sb = bootstrap_mean(both, resamples=BOOTSTRAP_RESAMPLES, seed=BOOTSTRAP_SEED)
        steps = {"episodes": len(both), "diff": sb["diff"], "ci_low": sb["low"], "ci_high": sb["high"],
                 "median_diff": float(np.median(both))}
    return {"pairs": len(keys), "diff": boot["diff"], "ci_low": boot["low"], "ci_high": boot["high"],
            "ci_level": boot["level"], "bootstrap": {"resamples": boot["resamples"], "seed": boot["seed"]},
            "mcnemar_p": mc["p"], "method_only": mc["a_only"], "bc_only": mc["b_only"], "both": mc["both"],
            "neither": mc["neither"], "steps_both_solved": steps}


def paired_verdict(c: dict[str, Any], label: str) -> str:
    """One plain sentence on what a :func:`paired_against` comparison can show."""
    lo, hi = 100 * c["ci_low"], 100 * c["ci_high"]
    ci = f"the 95% paired interval of the difference, [{lo:+.1f}, {hi:+.1f}] points,"
    tail = f"(McNemar p = {c['mcnemar_p']:.3g}; {c['method_only']} episodes only {label} solved, {c['bc_only']} only BC)"
    if c.get("only_train_seeds"):
        tail += f", on training seeds {', '.join(map(str, c['only_train_seeds']))} only (BC's others are not matched yet)"
    if lo > 0 or hi < 0:
        return f"{label} is {'above' if lo > 0 else 'below'} BC on these {c['pairs']} paired episodes: {ci} excludes 0 {tail}."
    return f"These {c['pairs']} paired episodes cannot tell {label} from BC: {ci} includes 0 {tail}."


def paired_markdown(rows: list[dict[str, Any]], split: str | None) -> list[str]:
    """The "against BC" table and verdicts of the rows that carry ``vs_bc`` (none: no lines)."""
    cmp = [r for r in rows if "vs_bc" in r]
    if not cmp:
        return []
    out = [f"### Against BC, paired over all {split or 'evaluation'} episodes", "",
           "| Method | success − BC (points) | 95% paired bootstrap interval | McNemar exact p | method-only / BC-only | pairs "
           "| steps to success − BC, episodes both solve: mean [95% interval], median (episodes) |",
           "|---|---|---|---|---|---|---|"]
    for r in cmp:
        c = r["vs_bc"]
        st = c.get("steps_both_solved")  # absent from results written before it was reported
        steps = "-" if not st else (f"{st['diff']:+.1f} [{st['ci_low']:+.1f}, {st['ci_high']:+.1f}], "
                                    f"{st['median_diff']:+.0f} ({st['episodes']})")
        out.append(f"| {r['label']} | {100 * c['diff']:+.1f} | [{100 * c['ci_low']:+.1f}, {100 * c['ci_high']:+.1f}] "
                   f"| {c['mcnemar_p']:.3g} | {c['method_only']} / {c['bc_only']} | {c['pairs']} | {steps} |")
    out += ["", *(f"- {paired_verdict(r['vs_bc'], r['label'])}" for r in cmp), "",
            f"Bootstrap: {BOOTSTRAP_RESAMPLES} resamples of the paired episodes, seed {BOOTSTRAP_SEED}.", ""]
    return out


def between_methods_markdown(rows: list[dict[str, Any]]) -> list[str]:
    """The table of :func:`pair_methods`' comparisons (none: no lines)."""
    pairs = [(r, c) for r in rows for c in r.get("vs_rows", [])]
    if not pairs:
        return []
    out = ["### Between methods of one row group, paired over the episodes both were evaluated on", "",
           "| Method | against | difference (points) | 95% paired bootstrap interval | McNemar exact p "
           "| method-only / other-only | pairs |", "|---|---|---|---|---|---|---|"]
    for r, c in pairs:
        out.append(f"| {r['label']} | {c['other']} | {100 * c['diff']:+.1f} | [{100 * c['ci_low']:+.1f}, "
                   f"{100 * c['ci_high']:+.1f}] | {c['mcnemar_p']:.3g} | {c['method_only']} / {c['bc_only']} | {c['pairs']} |")
    return out + [""]


def experiment_rows(evals: list[tuple[Any, dict[str, Any]]], common_seeds: bool = False) -> list[dict[str, Any]]:
    """One row per (variant, method) from ``[(SeedRun, evaluate() result)]``. With
    ``common_seeds`` (a table of the runs finished so far, where a row may have fewer training
    seeds than its BC), a method is paired with BC on the training seeds both have finished;
    otherwise both must have the same episodes."""
    order: list[tuple[int, str]] = []
    by_row: dict[tuple[int, str], list[tuple[Any, dict[str, Any]]]] = {}
    for run, res in evals:
        for m in run.variant.methods:
            if (run.index, m) not in by_row:
                order.append((run.index, m))
            by_row.setdefault((run.index, m), []).append((run, res))
    rows, episodes = [], {}
    for idx, method in order:
        group = by_row[idx, method]
        v = group[0][0].variant
        eps: dict[tuple, tuple[bool, int]] = {}
        rates, per_seed, splits, horizons, n_eps = [], {}, set(), set(), set()
        policy, value = {}, {}
        for run, res in group:
            o = episode_outcomes(res, method, run.train_seed)
            eps.update(o)
            rate = float(np.mean([s for s, _ in o.values()]))
            rates.append(rate)
            per_seed[str(run.train_seed)] = rate
            splits.add(res.get("split"))
            horizons.add(res.get("max_steps"))
            n_eps.add(len(o))
            sel = read_selection(run.cfg.run_dir("policy"))
            if sel is not None:
                at = next((p for p in sel["points"] if p["step"] == sel["selected_step"]), None)
                policy[str(run.train_seed)] = {"selected_step": sel["selected_step"], "last_step": sel["last_step"],
                                               "dev_success": at["success_rate"] if at else None,
                                               "curve": str(run.cfg.run_dir("policy") / "selection" / "curve.png")}
            if method != "bc":
                value[str(run.train_seed)] = final_metrics(run.cfg.run_dir(value_run_name(method)))
        if len(splits) != 1 or len(horizons) != 1 or len(n_eps) != 1:
            raise LpsError(f"row {v.label!r} {method}: its training seeds were evaluated on different splits, "
                           f"horizons or episode counts ({splits}, {horizons}, {n_eps})")
        mean, std = mean_std(rates)
        row = {"label": f"{v.label}: {v.names.get(method, LABELS.get(method, method))}", "method": method,
               "variant": v.label, "experiment": group[0][0].cfg.name, "split": splits.pop(), "max_steps": horizons.pop(),
               "mean": mean, "std": std, "per_train_seed": per_seed, "train_seeds": [r.train_seed for r, _ in group],
               "planned_train_seeds": list(group[0][0].planned_seeds or [r.train_seed for r, _ in group]),
               "episodes": n_eps.pop(), "seeds": len(group),
               "steps_to_success": steps_to_success([s for s, _ in eps.values()], [n for _, n in eps.values()]),
               "policy": policy}
        if method != "bc":
            finals = [d for d in value.values() if d]
            vc = group[0][0].cfg.value
            row["value"] = {"per_train_seed": value,
                            "mean": {k: float(np.mean([d[k] for d in finals if k in d]))
                                     for k in VALUE_DIAGNOSTICS if any(k in d for d in finals)},
                            "settings": {"steps": vc.steps, "batch_size": vc.batch_size, "plan_bank": vc.plan_bank,
                                         "units": vc.units, "layers": vc.layers}}
        rows.append(row)
        episodes[len(rows) - 1] = eps
    for i, row in enumerate(rows):
        if row["method"] == "bc":
            continue
        ref = next((j for j, r in enumerate(rows) if r["method"] == "bc" and r["variant"] == row["variant"]), None)
        if ref is not None:
            mine, bc = episodes[i], episodes[ref]
            if common_seeds:
                both = set(row["train_seeds"]) & set(rows[ref]["train_seeds"])
                if not both:
                    continue
                mine = {k: v for k, v in mine.items() if k[0] in both}
                bc = {k: v for k, v in bc.items() if k[0] in both}
            row["vs_bc"] = paired_against(mine, bc, row["label"])
            row["vs_bc"]["bc_row"] = rows[ref]["label"]
            if common_seeds and both != set(rows[ref]["train_seeds"]):
                row["vs_bc"]["only_train_seeds"] = sorted(both)
    pair_methods(rows, episodes)
    return rows


def pair_methods(rows: list[dict[str, Any]], episodes: dict[int, dict[tuple, tuple[bool, int]]]) -> None:
    """Each method row against every earlier method row of its variant label (e.g. LPS* against
    LPS-sim*, or eef and no-action pretraining against flow), paired on the training seeds and
    episodes both have: ``row["vs_rows"]``, a list of :func:`paired_against` results with
    ``other`` naming the earlier row (``method_only`` counts this row's lone successes,
    ``bc_only`` the earlier row's)."""
    for j, row in enumerate(rows):
        if row["method"] == "bc":
            continue
        for i in range(j):
            other = rows[i]
            if other["method"] == "bc" or other["variant"] != row["variant"]:
                continue
            common = set(episodes[i]) & set(episodes[j])
            if not common:
                continue
            c = paired_against({k: episodes[j][k] for k in common}, {k: episodes[i][k] for k in common}, row["label"])
            row.setdefault("vs_rows", []).append({**c, "other": other["label"]})


def experiment_markdown(rows: list[dict[str, Any]], name: str, task: str) -> str:
    split, horizon = rows[0]["split"], rows[0]["max_steps"]
    out = [f"## {name}: {task}, {split} episodes (horizon {horizon})", "",
           f"Success on the **{split}** split; ± is the standard deviation over training seeds; each row's "
           f"episodes are the same for every method (paired).", "",
           results_table(rows, task, "training seeds")]
    out += paired_markdown(rows, split)
    out += between_methods_markdown(rows)
    pol = [r for r in rows if r["policy"] and r["method"] == "bc"]
    if pol:
        out += ["### Policy checkpoints, chosen on dev episodes", "",
                "| Row | training seed | selected step (of last) | dev success (%) | learning curve |", "|---|---|---|---|---|"]
        for r in pol:
            for k, p in r["policy"].items():
                dev = "–" if p["dev_success"] is None else f"{100 * p['dev_success']:.0f}"
                out.append(f"| {r['label']} | {k} | {p['selected_step']} ({p['last_step']}) | {dev} | {p['curve']} |")
        out.append("")
    val = [r for r in rows if r.get("value", {}).get("mean")]
    if val:
        keys = [k for k in VALUE_DIAGNOSTICS if any(k in r["value"]["mean"] for r in val)]
        out += ["### Value diagnostics, final logged values (mean over training seeds)", "",
                "| Row | " + " | ".join(keys) + " |", "|---|" + "---|" * len(keys)]
        for r in val:
            out.append(f"| {r['label']} | " + " | ".join(
                f"{r['value']['mean'][k]:.4g}" if k in r["value"]["mean"] else "–" for k in keys) + " |")
        out.append("")
    return "\n".join(out)


def plot_experiment(rows: list[dict[str, Any]], path: Path, title: str) -> None:
    """Success bars (± over training seeds) and, per method, its difference from BC with the
    paired 95% interval."""
    plt = _plt()
    cmp = [r for r in rows if "vs_bc" in r]
    fig, axes = plt.subplots(1, 2 if cmp else 1, figsize=(max(4, 1.4 * len(rows)) + (3.5 if cmp else 0), 3.8), dpi=120,
                             squeeze=False)
    _bars(axes[0, 0], rows)
    _title(axes[0, 0], title, 8)
    if cmp:
        ax = axes[0, 1]
        d = [100 * r["vs_bc"]["diff"] for r in cmp]
        lo = [100 * (r["vs_bc"]["diff"] - r["vs_bc"]["ci_low"]) for r in cmp]
        hi = [100 * (r["vs_bc"]["ci_high"] - r["vs_bc"]["diff"]) for r in cmp]
        ax.errorbar(range(len(cmp)), d, yerr=[lo, hi], fmt="o", capsize=4, color="#3a7bd5")
        ax.axhline(0, color="#888888", lw=0.8)
        ax.set_xticks(range(len(cmp)), [f"{r['label']}\np={r['vs_bc']['mcnemar_p']:.2g}" for r in cmp], rotation=20,
                      ha="right", fontsize=7)
        ax.set_xlim(-0.6, len(cmp) - 0.4)
        ax.set_ylabel("success − BC (points), paired 95% CI")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_policy_curves(rows: list[dict[str, Any]], path: Path) -> bool:
    """Every BC row's dev learning curves (one line per training seed) in one figure."""
    curves = []
    for r in rows:
        if r["method"] != "bc":
            continue
        for k, p in r["policy"].items():
            sel = read_selection(Path(p["curve"]).parent.parent)
            if sel is not None:
                curves.append((f"{r['variant']}, seed {k}", sel))
    if not curves:
        return False
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 3.5), dpi=120)
    for label, sel in curves:
        steps = [p["step"] for p in sel["points"]]
        line, = ax.plot(steps, [100 * p["success_rate"] for p in sel["points"]], "o-", ms=3, label=label)
        ax.axvline(sel["selected_step"], color=line.get_color(), ls=":", lw=0.8)
    ax.set_xlabel("policy step")
    ax.set_ylabel(f"dev success (%), {curves[0][1]['episodes']} episodes")
    ax.set_ylim(-2, 102)
    ax.legend(fontsize=6)
    ax.set_title("BC on dev episodes (dotted: selected checkpoint)", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return True


def write_experiment(evals: list[tuple[Any, dict[str, Any]]], out: Path, manifest: str, name: str, task: str,
                     not_finished: list[str] | None = None) -> list[dict[str, Any]]:
    """``results.json``, ``results.md``, ``success.png`` (and ``policy_curves.png``) of an experiment.
    A table of the runs finished so far names the others in ``not_finished`` (kept in the json,
    listed under the table)."""
    rows = experiment_rows(evals, common_seeds=not_finished is not None)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {"manifest": manifest, "name": name, "task": task, "split": rows[0]["split"], "max_steps": rows[0]["max_steps"],
           "statistics": {"spread": "population std over training seeds",
                          "vs_bc": f"paired bootstrap ({BOOTSTRAP_RESAMPLES} resamples, seed {BOOTSTRAP_SEED}) "
                                   "and McNemar's exact test over all paired episodes"},
           "rows": rows}
    md = experiment_markdown(rows, name, task)
    if not_finished is not None:
        doc["not_finished"] = not_finished
        if not_finished:
            md += "\n\nNot finished yet (left out of this table):\n" + "".join(f"- {m}\n" for m in not_finished)
    (out / "results.json").write_text(json.dumps(doc, indent=2))
    (out / "results.md").write_text(md)
    plot_experiment(rows, out / "success.png", f"{name}, {rows[0]['split']} episodes")
    plot_policy_curves(rows, out / "policy_curves.png")
    return rows

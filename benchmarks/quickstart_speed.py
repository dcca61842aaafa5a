"""The quickstart end to end, as a newcomer runs it, at an earlier revision and at this one, in
the same run on the same machine.

For each side, a fresh local clone of this repository is checked out at its revision (the
baseline ``--baseline-rev``; this side ``HEAD``, uncommitted changes are not part of it) and
``bash .ci/quickstart`` runs in it, exactly as README.md tells a fresh machine to: it creates
the clone's own ``.venv``, installs the project and runs ``lps quickstart``. The sides run one
after the other (``--rounds`` > 1 alternates their order), never at once: on 2 cores, two would
slow each other.

Reported per side: the whole command's wall-clock seconds, the set-up's (until ``lps
quickstart`` prints its first line) and the chain's (the rest), and each progress bar's final
elapsed time (collection per dataset, flow, each training stage, each evaluation job) parsed
from the command's output, with its count (episodes, steps, frames). Per-unit times (seconds
per evaluation episode, per policy step, per collected episode) make the two sides comparable
where their budgets differ (the quickstart's evaluation grew from 10 to 3 x 10 episodes per
method). The results tables each side printed are kept.

    python benchmarks/quickstart_speed.py --baseline-rev 42ade66 [--out benchmarks/results/quickstart_speed.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# a tqdm bar: "<name>: 100%|####| 12/12 [01:13<00:00, 4.70s/ep, success=11/11]"
BAR = re.compile(r"^(?P<name>[^:\n]{1,60}):\s+\d+%\|[^|]*\|\s*(?P<n>\d+)/(?P<total>\d+)\s*\[(?P<elapsed>[\d:]+)<")


def _seconds(clock: str) -> int:
    s = 0
    for part in clock.split(":"):
        s = 60 * s + int(part)
    return s


def parse_bars(text: str) -> dict[str, dict]:
    """Each progress bar's last state in ``text`` (carriage returns split its redraws):
    ``{name: {"count": n, "total": t, "seconds": elapsed}}``."""
    bars: dict[str, dict] = {}
    for line in re.split(r"[\r\n]", text):
        m = BAR.match(line.strip())
        if m:
            bars[m["name"].strip()] = {"count": int(m["n"]), "total": int(m["total"]), "seconds": _seconds(m["elapsed"])}
    return bars


def parse_tables(text: str) -> list[str]:
    """The markdown results tables the quickstart printed (header line to the table's end)."""
    lines = text.replace("\r", "\n").split("\n")
    out, i = [], 0
    while i < len(lines):
        if lines[i].startswith("## "):
            block = [lines[i]]
            i += 1
            while i < len(lines) and (not lines[i].strip() or lines[i].startswith(("|", "###", "-", "Bootstrap"))):
                block.append(lines[i])
                i += 1
            out.append("\n".join(block).strip())
        else:
            i += 1
    return out


def summarize(bars: dict[str, dict]) -> dict:
    """Per-unit times from the bars: collection s/episode, policy s/step, evaluation s/episode
    per method (its jobs pooled)."""
    def pooled(pred) -> dict | None:
        sel = [b for name, b in bars.items() if pred(name)]
        if not sel:
            return None
        n, s = sum(b["count"] for b in sel), sum(b["seconds"] for b in sel)
        return {"count": n, "seconds": s, "seconds_per_unit": s / max(n, 1)}

    out = {
        "collection": pooled(lambda k: k.startswith(("Lift_", "collect"))),
        "policy": pooled(lambda k: k == "policy"),
        "world_model_and_value": pooled(lambda k: k in ("pretrain", "finetune") or k.startswith("value")),
    }
    for method in ("bc", "lps"):
        out[f"eval_{method}"] = pooled(lambda k, m=method: k.startswith(f"{m} seed") or k == m)
    return {k: v for k, v in out.items() if v is not None}


def run_side(rev: str, workdir: Path, extra_env: dict[str, str]) -> dict:
    """Clone, check out ``rev`` and run ``bash .ci/quickstart`` there; the timings it printed."""
    clone = workdir / rev[:12]
    subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
    subprocess.run(["git", "-C", str(clone), "checkout", "-q", rev], check=True)
    env = dict(os.environ, **extra_env)
    env.pop("VIRTUAL_ENV", None)
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if ".venv" not in p)
    start = time.perf_counter()
    chain_start = None
    chunks: list[str] = []
    proc = subprocess.Popen(["bash", ".ci/quickstart"], cwd=clone, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, bufsize=1)
    assert proc.stdout is not None
    for line in proc.stdout:
        if chain_start is None and line.startswith("lps quickstart"):
            chain_start = time.perf_counter()
        chunks.append(line)
    rc = proc.wait()
    total = time.perf_counter() - start
    text = "".join(chunks)
    (workdir / f"{rev[:12]}.log").write_text(text)
    if rc != 0:
        raise SystemExit(f"bash .ci/quickstart at {rev[:12]} exited with {rc}; its output is in {workdir / (rev[:12] + '.log')}")
    bars = parse_bars(text)
    setup = (chain_start - start) if chain_start is not None else None
    return {"rev": rev, "total_s": round(total, 1), "setup_s": None if setup is None else round(setup, 1),
            "chain_s": None if setup is None else round(total - setup, 1), "bars": bars, "per_unit": summarize(bars),
            "tables": parse_tables(text)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline-rev", required=True, help="the earlier revision (git rev)")
    ap.add_argument("--rounds", type=int, default=1, help="runs per side; rounds alternate the order")
    ap.add_argument("--workdir", default=None, help="where the clones and logs go (default: a temporary directory)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "quickstart_speed.json"))
    args = ap.parse_args()

    def rev_of(r: str) -> str:
        return subprocess.run(["git", "-C", str(ROOT), "rev-parse", r], check=True, capture_output=True,
                              text=True).stdout.strip()

    base, head = rev_of(args.baseline_rev), rev_of("HEAD")
    dirty = bool(subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                                capture_output=True, text=True).stdout.strip())
    if dirty:
        print("note: uncommitted changes are not measured (the current side is HEAD, as a fresh clone has it)",
              file=sys.stderr)
    workdir = Path(args.workdir or tempfile.mkdtemp(prefix="lps-quickstart-speed-"))
    workdir.mkdir(parents=True, exist_ok=True)
    env = {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    runs: dict[str, list[dict]] = {"baseline": [], "current": []}
    for r in range(args.rounds):
        order = [("baseline", base), ("current", head)]
        for side, rev in (order if r % 2 == 0 else order[::-1]):
            print(f"round {r}: {side} ({rev[:12]}) ...", flush=True)
            res = run_side(rev, workdir / f"round{r}", env)
            print(f"  {res['total_s']:.0f} s (set-up {res['setup_s']} s, chain {res['chain_s']} s)", flush=True)
            runs[side].append(res)

    def mean(side: str, key: str) -> float | None:
        vals = [x[key] for x in runs[side] if x[key] is not None]
        return sum(vals) / len(vals) if vals else None

    ratios = {}
    for key in ("total_s", "chain_s"):
        b, c = mean("baseline", key), mean("current", key)
        if b and c:
            ratios[key] = round(c / b, 3)
    for unit in ("collection", "policy", "world_model_and_value", "eval_bc", "eval_lps"):
        b = [x["per_unit"][unit]["seconds_per_unit"] for x in runs["baseline"] if unit in x["per_unit"]]
        c = [x["per_unit"][unit]["seconds_per_unit"] for x in runs["current"] if unit in x["per_unit"]]
        if b and c and sum(b) > 0:
            ratios[f"{unit}_per_unit"] = round((sum(c) / len(c)) / (sum(b) / len(b)), 3)
    out = {"benchmark": "quickstart_speed", "command": " ".join(["python", "benchmarks/quickstart_speed.py"] + sys.argv[1:]),
           "baseline_rev": base, "current_rev": head, "current_uncommitted_changes_not_measured": dirty,
           "machine": platform.machine(), "cpu_count": os.cpu_count(), "load_average_start": list(os.getloadavg()),
           "ratios_current_over_baseline": ratios, "runs": runs}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2))
    print(json.dumps(ratios, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

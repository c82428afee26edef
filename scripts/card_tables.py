"""Print the model card's per-scene tables from mrnav-eval and mrnav-bound outputs.

Usage (the model card, "Per scene")::

    mrnav-eval --policy models/mrnav_policy.onnx --names joint_ppo --suite random100 \
        --scenes all --no-figures --out /tmp/card/ship
    mrnav-eval --planner --suite random100 --scenes all --no-figures --out /tmp/card/planner
    mrnav-bound --suite random100 --scenes all --results /tmp/card/ship/results.json \
        --out /tmp/card/bound
    python scripts/card_tables.py /tmp/card/ship/results.json /tmp/card/planner/results.json \
        /tmp/card/bound/bound.json

The first results file's first method and model is the one described; the second file's is the
reference planner. Ratios are per scene, on the scenes where both succeed (planner) or where
the model succeeds (bound).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def episodes(path: Path) -> dict[str, dict]:
    """Episodes of the first model of the first method, by scene name."""
    data = json.loads(path.read_text())
    return {e["scene"]: e for e in data["methods"][0]["models"][0]["episodes"]}


def row(name: str, values: list[float]) -> str:
    """One markdown row: mean, min, quartiles, max, count."""
    a = np.asarray(values, dtype=float)
    q25, q50, q75 = np.percentile(a, [25, 50, 75])
    cells = [a.mean(), a.min(), q25, q50, q75, a.max()]
    return f"| {name} | " + " | ".join(f"{v:.3f}" for v in cells) + f" | {a.size} |"


def main(argv: list[str] | None = None) -> None:
    """Print the random100 distribution table and the named-scene table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", type=Path, help="mrnav-eval results.json of the model")
    parser.add_argument("planner", type=Path, help="mrnav-eval --planner results.json")
    parser.add_argument("bound", type=Path, help="mrnav-bound bound.json")
    args = parser.parse_args(argv)
    model, planner = episodes(args.model), episodes(args.planner)
    bound = {s["name"]: s["efficiency"] for s in json.loads(args.bound.read_text())["scenes"]}

    def ok(table: dict[str, dict], scene: str) -> bool:
        return table[scene]["status"] == "SUCCESS"

    won = [k for k, e in model.items() if e["set"] == "random100" and ok(model, k)]
    both = [k for k in won if k in planner and ok(planner, k)]
    print("| random100, per successful episode | mean | min | 25 % | median | 75 % | max | n |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    print(row("efficiency", [model[k]["efficiency"] for k in won]))
    print(row("efficiency / planner's", [model[k]["efficiency"] / planner[k]["efficiency"]
                                         for k in both]))
    print(row("efficiency / bound", [model[k]["efficiency"] / bound[k] for k in won]))
    print(row("connectivity", [model[k]["connectivity"] for k in won]))
    print(row("steps", [model[k]["steps"] for k in won]))
    print()
    print("| scene | outcome (steps) | efficiency | planner | bound | / planner | / bound "
          "| connectivity |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for k, e in model.items():
        if e["set"] != "named":
            continue
        p, b = planner[k], bound[k]
        if ok(model, k):
            cells = [f"{e['efficiency']:.3f}", f"{p['efficiency']:.3f}", f"{b:.3f}",
                     f"{e['efficiency'] / p['efficiency']:.2f}", f"{e['efficiency'] / b:.2f}",
                     f"{e['connectivity']:.3f}"]
        else:
            cells = ["n/a", f"{p['efficiency']:.3f}", f"{b:.3f}", "n/a", "n/a", "n/a"]
        print(f"| {k} | {e['status']} ({e['steps']}) | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""Tune a running daemon from a simulation sweep: run `poise sweep --csv`, pick the
optimum as `poise sweep` defines it, apply it with `poise controller switch`, and check
with `poise status --json` that the daemon now runs it.

    python3 examples/python-sweep/sweep.py --instance default
    python3 examples/python-sweep/sweep.py --vary ts=0.5:0.9:5 --repeats 2 -- --noise-deg 0.5

Arguments after `--` go to `poise sweep` as they are. Needs only the Python standard
library and the `poise` binary (--poise, default: `poise` on PATH). The iceoryx2
settings of a test daemon (POISE_IPC_PREFIX, POISE_IPC_ROOT) pass through the environment.
"""

import argparse
import csv
import json
import math
import os
import subprocess
import sys
import tempfile


def poise(exe: str, instance: str, *args: str) -> dict:
    """Run `poise --json --instance I ARGS…`; its JSON answer, or exit with its stderr."""
    cmd = [exe, "--json", "--instance", instance, *args]
    out = subprocess.run(cmd, capture_output=True, text=True)
    try:
        answer = json.loads(out.stdout)
    except json.JSONDecodeError:
        sys.exit(f"sweep.py: {' '.join(cmd)} failed ({out.returncode}): {out.stderr.strip()}")
    if out.returncode != 0:
        sys.exit(f"sweep.py: {' '.join(cmd)} failed: {answer}")
    return answer


def optimum(rows: list) -> tuple:
    """`poise sweep`'s optimum: per value, the mean over the runs that did not fall (over
    all of them if every run fell); among the values with the fewest falls (and at least one
    run standing), the one minimising ū/min ū + σ_φ/min σ_φ. Returns (value, ū, σ_φ, falls)."""
    values = {}
    for r in rows:
        values.setdefault(float(r["value"]), []).append(r)
    points = []
    for value, runs in sorted(values.items()):
        fell = [r for r in runs if r["fell"] == "true"]
        kept = [r for r in runs if r["fell"] != "true"] or runs
        mean = lambda key: sum(float(r[key]) for r in kept) / len(kept)  # noqa: E731
        points.append((value, mean("u_mean_abs_v"), mean("phi_std_deg"), len(fell), len(runs)))
    least = min(p[3] for p in points)
    best = [p for p in points if p[3] == least and p[3] < p[4]]
    if not best:
        sys.exit("sweep.py: every run of every value fell")
    u_min = min(p[1] for p in best)
    s_min = min(p[2] for p in best)
    value, u, s, fell, _ = min(best, key=lambda p: p[1] / u_min + p[2] / s_min)
    return value, u, s, fell


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poise", default="poise", help="the poise binary")
    ap.add_argument("--instance", default="default")
    ap.add_argument("--controller", default="bessel")
    ap.add_argument("--vary", default="ts=0.4:1.2:9", help="NAME=FROM:TO:COUNT")
    ap.add_argument("--repeats", type=int, default=4)
    ap.add_argument("--csv", help="keep the sweep's CSV here (default: a temporary file)")
    ap.add_argument("sweep_args", nargs="*", help="after --: more `poise sweep` arguments")
    args = ap.parse_args()
    param = args.vary.split("=", 1)[0]

    with tempfile.TemporaryDirectory() as tmp:
        path = args.csv or os.path.join(tmp, "sweep.csv")
        answer = poise(
            args.poise, args.instance, "sweep", "--vary", args.vary,
            "--repeats", str(args.repeats), "--controller", args.controller,
            "--csv", path, *args.sweep_args,
        )
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    value, u, s, fell = optimum(rows)
    print(f"sweep: {len(rows)} runs; optimum {param} = {value:g} "
          f"(ū = {u:.3f} V, σ_φ = {s:.2f}°, {fell} falls)")
    if answer.get("optimum") is not None and not math.isclose(answer["optimum"], value):
        sys.exit(f"sweep.py: poise sweep says the optimum is {answer['optimum']}, we found {value}")

    switched = poise(args.poise, args.instance, "controller", "switch", args.controller,
                     "--param", f"{param}={value:g}")
    status = poise(args.poise, args.instance, "status")
    print(f"daemon: controller {status['controller']}, gain set {status['gain_id']}, "
          f"K = {status['k']}, armed {status['armed']}")
    if status["controller"] != args.controller or status["gain_id"] != switched["gain_id"]:
        sys.exit(f"sweep.py: the daemon does not run the new gains: {status}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

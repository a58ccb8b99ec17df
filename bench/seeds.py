#!/usr/bin/env python3
"""A/B check of a fit change across synthetic thesis campaigns: time, status counts, accuracy.

For each seed, the thesis-preset campaign (`benchproc synth`, written once into WORK), a cold
ingest, then the timed `benchproc fit`; prints the fit's wall and CPU time, the takes by status,
and the median / 90th-percentile relative error of b, c, f and k_e against the campaign's
truth.json, and the coverage (the share of estimates within 1.96 standard errors of the truth).
Each `--env NAME=VALUE` is set for the fit (a scratch build's experiment switch);
`--profile` sets BENCHPROC_PROFILE=1 and prints the total simulated steps as well.

usage: python3 bench/seeds.py [--bin PATH] [--seeds 1 2 3] [--work DIR] [--env NAME=VALUE ...]
                              [--profile]
       (run from the repository root; without --bin it builds and uses target/release/benchproc)

This is the check behind the speed notes of issue 7 ("fit 4.48 / 4.48 / 4.64 s, ok 177 / 173 /
174, f 0.091 % / 0.66 %"): run it on the base and on the changed binary, the same hour.
"""
import argparse
import os
import re
import shutil
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from compare import (  # noqa: E402
    BIN, PARAMETERS, ROOT, coverage, error_stats, measure, our_fits, read_csv, run, truth_by_take)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bin", default=None, help="benchproc binary (default: build target/release/benchproc)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--work", default=os.path.join(ROOT, "target", "bench-work"))
    ap.add_argument("--env", action="append", default=[], metavar="NAME=VALUE", help="set for the fit")
    ap.add_argument("--profile", action="store_true", help="BENCHPROC_PROFILE=1: total simulated steps")
    a = ap.parse_args()

    binary = os.path.abspath(a.bin) if a.bin else BIN
    if not a.bin:
        run(["cargo", "build", "--release", "--locked", "--manifest-path", os.path.join(ROOT, "Cargo.toml")])
    if not os.access(binary, os.X_OK):
        raise SystemExit(f"no benchproc binary at {binary}")
    env = dict(os.environ)
    for kv in a.env:
        name, sep, value = kv.partition("=")
        if not sep or not name:
            raise SystemExit(f"--env {kv!r}: expected NAME=VALUE")
        env[name] = value
    if a.profile:
        env["BENCHPROC_PROFILE"] = "1"
    os.makedirs(a.work, exist_ok=True)

    head = f"{'seed':>4} {'fit wall s':>10} {'CPU s':>7} {'steps':>9}  {'statuses':28}"
    print(head + "".join(f" {col[:3] + ' med / p90':>17}" for col in PARAMETERS) + "  coverage b / c / f / k_e")
    for seed in a.seeds:
        camp = os.path.join(a.work, f"campaign-thesis-{seed}")
        if not os.path.isdir(camp):
            run([binary, "synth", "--out", camp, "--seed", str(seed), "--preset", "thesis", "--quiet"])
        store = os.path.join(a.work, f"seeds-store-{seed}")
        fits = os.path.join(a.work, f"seeds-fits-{seed}.csv")
        shutil.rmtree(store, ignore_errors=True)
        run([binary, "ingest", camp, "--store", store, "--quiet"])
        t = measure([binary, "fit", "--store", store, "--out", fits, "--quiet"], "fit", env=env)
        shutil.rmtree(store, ignore_errors=True)
        steps = re.search(r"^total\s+(\S+)", t["stderr"], re.M)
        statuses = {}
        for r in read_csv(fits):
            statuses[r.get("status", "?")] = statuses.get(r.get("status", "?"), 0) + 1
        status_text = " ".join(f"{k} {v}" for k, v in sorted(statuses.items()))
        by_id, ours = truth_by_take(os.path.join(camp, "truth.json")), our_fits(fits)
        cells = []
        for col in PARAMETERS:
            _, med, p90 = error_stats(by_id, ours, col)
            cells.append(f" {100 * med:7.3f} / {100 * p90:5.2f}%")
        covered = " / ".join(f"{100 * coverage(by_id, ours, col):.0f}" for col in PARAMETERS)
        print(f"{seed:4d} {t['wall_s']:10.2f} {t['cpu_s']:7.2f} {steps.group(1) if steps else '-':>9}  "
              f"{status_text:28}" + "".join(cells) + f"  {covered} %", flush=True)


if __name__ == "__main__":
    main()

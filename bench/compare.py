#!/usr/bin/env python3
"""Campaign-scale benchmark: benchproc against the pandas + SciPy peer, side by side.

Generates the thesis-preset campaign with `benchproc synth` (about 270 takes), then times,
on the same files and alternating, the peer (`../shared/bench/peer_pandas.py DIR out.csv`)
and `benchproc ingest` + `benchproc fit` with a cold store each time; `benchproc report`
separately; and a `benchproc nightly` rerun with nothing new. For each it prints wall time,
CPU time (user + system of the whole process tree) and peak memory (largest sampled sum of
the resident set sizes of the process tree), and the ratios; then the accuracy of both
against the campaign's truth.json.

usage: python3 bench/compare.py [--preset thesis|small] [--seed N] [--rounds N] [--work DIR]
                               [--bin PATH] [--campaign DIR] [--no-build]
       (run from the repository root; installs pandas and SciPy with pip if missing)

--bin uses another benchproc binary than target/release/benchproc (e.g. one built with its own
CARGO_TARGET_DIR; implies --no-build); --campaign reuses an existing synthetic campaign (it must
have been written by `benchproc synth`, with its truth.json). Until `benchproc nightly` exists,
the rerun with nothing new is measured as `benchproc ingest` + `benchproc fit` over an
up-to-date store, and labelled so.
"""
import argparse
import csv
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PEER = os.path.join(ROOT, "..", "shared", "bench", "peer_pandas.py")
BIN = os.path.join(ROOT, "target", "release", "benchproc")


def ensure_peer_deps():
    # Found, not imported: a child's peak resident set (wait4's ru_maxrss, see `measure`) starts
    # from this interpreter's at the fork, and pandas would make that 70-100 MiB.
    import importlib.util

    if any(importlib.util.find_spec(m) is None for m in ("pandas", "scipy")):
        print("installing pandas and scipy with pip ...", file=sys.stderr)
        subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "pandas", "scipy"], check=True)


def children_of(pid):
    """Child pids of pid, from /proc/PID/task/*/children (without scanning all of /proc)."""
    kids = []
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return kids
    for tid in tasks:
        try:
            with open(f"/proc/{pid}/task/{tid}/children") as f:
                kids.extend(int(k) for k in f.read().split())
        except (OSError, ValueError):
            pass
    return kids


def tree_rss_kib(root_pid):
    """Sum of VmRSS over root_pid and all its descendants, from /proc. The descendants are
    followed through each process's children list, so that a scan costs a few file reads
    instead of one per process of the machine (a full scan took ~1 ms every 20 ms, CPU taken
    from the tools being timed)."""
    total, stack = 0, [root_pid]
    while stack:
        pid = stack.pop()
        stack.extend(children_of(pid))
        try:
            with open(f"/proc/{pid}/status") as f:
                for line in f:
                    if line.startswith("VmRSS:"):
                        total += int(line.split()[1])
        except OSError:
            pass
    return total


def vm_hwm_kib(pid):
    """VmHWM of pid from /proc: the peak resident set of the program it runs (its own, from its
    exec on), 0 where it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def measure(cmd, label, env=None):
    """Run cmd; return dict(wall_s, cpu_s, peak_mib, code, stderr)."""
    before = os.times()
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    peak = [0]
    done = threading.Event()
    err_chunks = []

    def poll():
        while not done.is_set():
            peak[0] = max(peak[0], tree_rss_kib(proc.pid), vm_hwm_kib(proc.pid))
            time.sleep(0.05)  # the workers hold their peak for seconds; each scan costs CPU

    def drain():
        err_chunks.append(proc.stderr.read())

    th = threading.Thread(target=poll, daemon=True)
    th.start()
    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    # wait4 gives the child's own peak resident set (ru_maxrss, KiB on Linux), which sampling
    # can miss for a short-lived peak; the sampled tree sum covers multiprocessing workers. Linux
    # counts into ru_maxrss the resident set of the interpreter the child was forked from (until
    # it runs its program): with pandas imported here every benchproc run read as 69-100 MiB, a
    # nightly rerun that holds 27 MiB among them. So pandas is not imported in this process, and the
    # child's VmHWM (its program's own peak) is sampled too.
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    done.set()
    th.join()
    reader.join()
    err = b"".join(err_chunks)
    peak[0] = max(peak[0], usage.ru_maxrss)
    after = os.times()
    cpu = (after.children_user - before.children_user) + (after.children_system - before.children_system)
    if proc.returncode not in (0, 1):
        sys.stderr.write(err.decode(errors="replace")[-4000:])
        raise SystemExit(f"{label} failed with exit code {proc.returncode}")
    return dict(wall_s=wall, cpu_s=cpu, peak_mib=peak[0] / 1024.0, code=proc.returncode,
                stderr=err.decode(errors="replace"))


def run(cmd):
    subprocess.run(cmd, check=True)


def sum_runs(*runs):
    return dict(
        wall_s=sum(r["wall_s"] for r in runs),
        cpu_s=sum(r["cpu_s"] for r in runs),
        peak_mib=max(r["peak_mib"] for r in runs),
        code=max(r["code"] for r in runs),
    )


def dir_size(path):
    total = 0
    for r, _, fs in os.walk(path):
        for f in fs:
            total += os.path.getsize(os.path.join(r, f))
    return total


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def num(x):
    try:
        v = float(x)
        return v if math.isfinite(v) else None
    except (TypeError, ValueError):
        return None


PARAMETERS = ("b_kg", "c_ns_per_m", "f_n", "k_e_n_per_m")


def truth_by_take(truth_path):
    """The campaign's true parameters by take id (truth.json of `benchproc synth`)."""
    with open(truth_path) as f:
        truth = json.load(f)
    takes = truth["takes"] if isinstance(truth, dict) and "takes" in truth else truth
    return {t.get("take_id") or t["run_id"]: t for t in takes}


def true_value(t, col):
    """The true value of a fits.csv column for a take of truth.json. A VF take's `b_kg` is the
    time average of its inertance over the cycles after the first (`vmi.b_mean_kg`), which the
    fitted VF `b_kg` stands for; the take's own `b_kg` is the inertance at rest (sliders at the
    inner stop)."""
    src = t.get("fit_truth") or t.get("truth") or t
    if col == "b_kg":
        mean = num((src.get("vmi") or {}).get("b_mean_kg"))
        if mean is not None:
            return mean
    return num(src.get(col))


def our_fits(fits_csv):
    """benchproc's fits.csv rows by take id (`run_id`, `run_id_takeN` for repeats)."""
    ours = {}
    for r in read_csv(fits_csv):
        key = r["run_id"] if r.get("take", "1") in ("", "1") else f'{r["run_id"]}_take{r["take"]}'
        ours[key] = r
    return ours


def standard_error_column(col):
    """fits.csv's standard-error column of a parameter column (`b_kg` -> `b_se`)."""
    return {"b_kg": "b_se", "c_ns_per_m": "c_se", "f_n": "f_se", "k_e_n_per_m": "k_e_se"}[col]


def coverage(by_id, table, col):
    """Share of the takes with a finite standard error whose estimate of `col` lies within 1.96
    standard errors of the truth (NaN where there are none)."""
    inside = total = 0
    for tid, t in by_id.items():
        true = true_value(t, col)
        if true is None or true == 0 or tid not in table:
            continue
        est, se = num(table[tid].get(col)), num(table[tid].get(standard_error_column(col)))
        if est is None or se is None or se <= 0:
            continue
        total += 1
        inside += abs(est - true) <= 1.96 * se
    return inside / total if total else float("nan")


def error_stats(by_id, table, col):
    """(takes reported, median, 90th percentile) of the relative error of `col` against truth."""
    errs = []
    for tid, t in by_id.items():
        true = true_value(t, col)
        if true is None or true == 0 or tid not in table:
            continue
        est = num(table[tid].get(col))
        if est is not None:
            errs.append(abs(est - true) / abs(true))
    if not errs:
        return 0, float("nan"), float("nan")
    errs.sort()
    return len(errs), statistics.median(errs), errs[min(len(errs) - 1, int(0.9 * len(errs)))]


def accuracy(truth_path, peer_csv, ours_csv):
    """Median and 90th-percentile relative error per parameter, over takes both tools report."""
    by_id = truth_by_take(truth_path)
    peer = {r["run_id"]: r for r in read_csv(peer_csv) if r.get("status") == "ok"}
    ours = our_fits(ours_csv)
    rows = []
    for col in PARAMETERS:
        for tool, table in (("peer", peer), ("benchproc", ours)):
            rows.append((col, tool, *error_stats(by_id, table, col)))
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="thesis")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--rounds", type=int, default=2, help="alternating rounds of peer / benchproc")
    ap.add_argument("--work", default=os.path.join(ROOT, "target", "bench-work"))
    ap.add_argument("--no-build", action="store_true")
    ap.add_argument("--bin", default=None, help="benchproc binary to time (implies --no-build)")
    ap.add_argument("--campaign", default=None, help="existing campaign folder to reuse")
    a = ap.parse_args()

    global BIN
    if a.bin:
        BIN = os.path.abspath(a.bin)
        a.no_build = True
    ensure_peer_deps()
    if not a.no_build:
        run(["cargo", "build", "--release", "--locked", "--manifest-path", os.path.join(ROOT, "Cargo.toml")])
    if not os.access(BIN, os.X_OK):
        raise SystemExit(f"no benchproc binary at {BIN}: build it (cargo build --release) or pass --bin")
    os.makedirs(a.work, exist_ok=True)
    camp = os.path.abspath(a.campaign) if a.campaign else os.path.join(a.work, f"campaign-{a.preset}-{a.seed}")
    if not os.path.isdir(camp):
        t = measure([BIN, "synth", "--out", camp, "--seed", str(a.seed), "--preset", a.preset, "--quiet"], "synth")
        print(f"synth {a.preset}: {t['wall_s']:.1f} s wall, {t['cpu_s']:.1f} s CPU", flush=True)
    size_mb = dir_size(camp) / 1e6
    n_mts = sum(1 for r, _, fs in os.walk(camp) for f in fs if f.lower().endswith((".txt", ".dat")))
    print(f"campaign: {camp} ({size_mb:.0f} MB, {n_mts} MTS files)", flush=True)

    store = os.path.join(a.work, "store")
    report = os.path.join(a.work, "report")
    peer_csv = os.path.join(a.work, "peer.csv")
    ours_csv = os.path.join(a.work, "fits.csv")
    # the `nightly` placeholder also answers --help, but takes no folder and no --store
    probe = subprocess.run([BIN, "nightly", "--help"], capture_output=True, text=True)
    has_nightly = probe.returncode == 0 and "--store" in probe.stdout
    rerun_key = "benchproc nightly rerun" if has_nightly else "benchproc ingest+fit rerun"
    results = {"peer": [], "benchproc ingest+fit": [], "  of which ingest": [], "benchproc report": [],
               rerun_key: [], "  of which ingest rerun": []}
    for rnd in range(a.rounds):
        results["peer"].append(measure([sys.executable, PEER, camp, peer_csv], "peer"))
        shutil.rmtree(store, ignore_errors=True)
        ing = measure([BIN, "ingest", camp, "--store", store, "--quiet"], "ingest")
        fit = measure([BIN, "fit", "--store", store, "--out", ours_csv, "--quiet"], "fit")
        results["benchproc ingest+fit"].append(sum_runs(ing, fit))
        results["  of which ingest"].append(ing)
        shutil.rmtree(report, ignore_errors=True)
        results["benchproc report"].append(measure([BIN, "report", "--store", store, "--out", report, "--quiet"], "report"))
        if has_nightly:
            measure([BIN, "nightly", camp, "--store", store, "--out", report, "--quiet"], "nightly")
            results[rerun_key].append(
                measure([BIN, "nightly", camp, "--store", store, "--out", report, "--quiet"], "nightly rerun"))
        else:
            # no `nightly` yet: the same check by hand, nothing new in the folder
            ing2 = measure([BIN, "ingest", camp, "--store", store, "--quiet"], "ingest rerun")
            fit2 = measure([BIN, "fit", "--store", store, "--out", ours_csv, "--quiet"], "fit rerun")
            results[rerun_key].append(sum_runs(ing2, fit2))
            results["  of which ingest rerun"].append(ing2)
        # The ratio within the round as well: the machine's speed drifts between rounds (a shared
        # host), and the two tools of one round ran minutes apart.
        peer_run, ours_run = results["peer"][-1], results["benchproc ingest+fit"][-1]
        print(f"round {rnd + 1}: peer {peer_run['wall_s']:.2f} s, benchproc {ours_run['wall_s']:.2f} s "
              f"(ratio wall {peer_run['wall_s'] / ours_run['wall_s']:.1f}x, "
              f"CPU {peer_run['cpu_s'] / max(ours_run['cpu_s'], 1e-9):.1f}x)", flush=True)

    print()
    print(f"{'task':28} {'wall s':>9} {'CPU s':>9} {'peak MiB':>9}   (best of {a.rounds})")
    best = {}
    for k, runs in results.items():
        if not runs:
            continue
        r = min(runs, key=lambda x: x["wall_s"])
        best[k] = r
        print(f"{k:28} {r['wall_s']:9.2f} {r['cpu_s']:9.2f} {r['peak_mib']:9.0f}")
    p, o = best["peer"], best["benchproc ingest+fit"]
    print(f"\nratio peer / benchproc (ingest+fit): wall {p['wall_s'] / o['wall_s']:.1f}x, "
          f"CPU {p['cpu_s'] / max(o['cpu_s'], 1e-9):.1f}x, peak memory {p['peak_mib'] / max(o['peak_mib'], 1e-9):.1f}x")
    print(f"throughput benchproc ingest+fit: {size_mb / o['wall_s']:.0f} MB/s of text")
    store_mb = dir_size(store) / 1e6
    print(f"benchproc store: {store_mb:.0f} MB ({store_mb / max(size_mb, 1e-9):.2f} of the text)")

    truth = os.path.join(camp, "truth.json")
    if os.path.isfile(truth):
        print(f"\naccuracy against truth.json (relative error):")
        print(f"{'parameter':14} {'tool':10} {'n':>5} {'median':>9} {'p90':>9}")
        for col, tool, n, med, p90 in accuracy(truth, peer_csv, ours_csv):
            print(f"{col:14} {tool:10} {n:5d} {med:9.4f} {p90:9.4f}")


if __name__ == "__main__":
    main()

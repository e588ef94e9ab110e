#!/usr/bin/env python3
"""Sweep classical smoothing configurations over test cells (reference tool only).

A cell is three files in --cells DIR:  NAME.noisy.ply, NAME.clean.ply and
NAME.json, the JSON holding at least {"mesh": "<path to the .off mesh>"} (a
relative path is taken relative to the JSON's folder).

Every configuration of the grid below is run on every cell's noisy cloud with
classical_smooth; each output is scored with

    hybridpf eval --filtered OUT --clean NAME.clean.ply --mesh MESH --json

(the noisy input is scored the same way, as a baseline) and then deleted. The
hybridpf binary may not exist yet (a build may be running): smoothing starts at
once, and evaluation waits, polling, until the binary is there and has not
changed for a while.

Grid:  jet k in {30, 60} x passes in {1, 2};  bilateral k=30 sharpness=25
passes in {1, 3};  mls radius-mult in {3, 5, 8}.

    python3 tools/classical/sweep.py --cells DIR --out results.json [--jobs 1]

results.json: {"cells": {NAME: {"noisy": {cd, p2m}, "configs": {CONFIG: {method,
params, cd, p2m, seconds, wall_seconds, points, loadavg_1min}}, "best_by_cd":
{config, cd}, "best_by_p2m": {config, p2m}}}, ...}. cd and p2m are hybridpf
eval's cd_x1e4 and p2m_x1e4; seconds is the smoothing time classical_smooth
reports (file I/O excluded), wall_seconds the whole process. Timings are only
meaningful on an otherwise idle machine: loadavg_1min is recorded next to each.

Standard library only. Exit status 0 when every run and evaluation succeeded.
"""

import argparse
import concurrent.futures
import datetime
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
DEFAULT_TOOL = os.path.join(ROOT, "target", "classical", "classical_smooth")
DEFAULT_HYBRIDPF = os.path.join(ROOT, "target", "release", "hybridpf")


def grid():
    """(config name, method, options) for every configuration of the sweep."""
    out = []
    for k in (30, 60):
        for passes in (1, 2):
            out.append(("jet_k%d_p%d" % (k, passes), "jet", {"k": k, "passes": passes}))
    for passes in (1, 3):
        out.append(("bilateral_k30_s25_p%d" % passes, "bilateral", {"k": 30, "sharpness": 25, "passes": passes}))
    for mult in (3, 5, 8):
        out.append(("mls_r%g" % mult, "mls", {"radius-mult": mult}))
    return out


def find_cells(folder):
    cells = []
    for entry in sorted(os.listdir(folder)):
        if not entry.endswith(".noisy.ply"):
            continue
        name = entry[: -len(".noisy.ply")]
        noisy = os.path.join(folder, entry)
        clean = os.path.join(folder, name + ".clean.ply")
        meta = os.path.join(folder, name + ".json")
        missing = [p for p in (clean, meta) if not os.path.isfile(p)]
        if missing:
            raise SystemExit("cell %s: missing %s" % (name, ", ".join(missing)))
        with open(meta) as fh:
            info = json.load(fh)
        if not isinstance(info, dict) or not isinstance(info.get("mesh"), str):
            raise SystemExit("cell %s: %s has no string field 'mesh'" % (name, meta))
        mesh = info["mesh"]
        if not os.path.isabs(mesh):
            mesh = os.path.join(os.path.dirname(os.path.abspath(meta)), mesh)
        if not os.path.isfile(mesh):
            raise SystemExit("cell %s: mesh %s does not exist" % (name, mesh))
        cells.append({"name": name, "noisy": noisy, "clean": clean, "mesh": mesh})
    if not cells:
        raise SystemExit("no NAME.noisy.ply files in %s" % folder)
    return cells


def ply_vertex_count(path):
    """The vertex count from a PLY header (to check that outputs keep it)."""
    with open(path, "rb") as fh:
        for _ in range(10000):
            line = fh.readline()
            if not line:
                break
            words = line.split()
            if len(words) == 3 and words[0] == b"element" and words[1] == b"vertex":
                return int(words[2])
            if words[:1] == [b"end_header"]:
                break
    raise ValueError("%s: no vertex element in the PLY header" % path)


class Evaluator:
    """Runs hybridpf eval, waiting first (once, for everyone) for the binary."""

    def __init__(self, binary, nice, poll, settle, timeout):
        self.binary, self.nice, self.poll, self.settle, self.timeout = binary, nice, poll, settle, timeout
        self.ready = False
        self.lock = threading.Lock()

    def wait(self):
        with self.lock:
            if self.ready:
                return
            start, said = time.time(), False
            while True:
                try:
                    st = os.stat(self.binary)
                    stable = time.time() - st.st_mtime >= self.settle and os.access(self.binary, os.X_OK)
                except FileNotFoundError:
                    stable = False
                if stable:
                    break
                if time.time() - start > self.timeout:
                    raise RuntimeError("%s did not appear within %d s" % (self.binary, self.timeout))
                if not said:
                    log("waiting for %s (polling every %d s, up to %d s)" % (self.binary, self.poll, self.timeout))
                    said = True
                time.sleep(self.poll)
            self.ready = True

    def __call__(self, filtered, clean, mesh):
        self.wait()
        cmd = ["nice", "-n", str(self.nice), self.binary, "eval", "--filtered", filtered, "--clean", clean,
               "--mesh", mesh, "--json"]
        p = subprocess.run(cmd, capture_output=True, text=True)
        if p.returncode != 0:
            raise RuntimeError("hybridpf eval exited %d: %s" % (p.returncode, p.stderr.strip()[-2000:]))
        lines = [l for l in p.stdout.splitlines() if l.strip().startswith("{")]
        if not lines:
            raise RuntimeError("hybridpf eval printed no JSON: %r" % p.stdout[-2000:])
        value = json.loads(lines[-1])
        return value


def num(x):
    return float("nan") if x is None else x


def log(msg):
    print("[%s] %s" % (datetime.datetime.now().strftime("%H:%M:%S"), msg), file=sys.stderr, flush=True)


def smooth(tool, nice, threads, method, params, noisy, out):
    cmd = ["nice", "-n", str(nice), tool, method, noisy, out]
    for key, val in params.items():
        cmd += ["--" + key, str(val)]
    cmd += ["--threads", str(threads)]
    t0 = time.time()
    p = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.time() - t0
    if p.returncode != 0:
        raise RuntimeError("classical_smooth exited %d: %s" % (p.returncode, p.stderr.strip()[-2000:]))
    m = re.search(r"elapsed_s=([0-9.eE+-]+)", p.stderr)
    if not m:
        raise RuntimeError("classical_smooth printed no elapsed_s: %s" % p.stderr.strip()[-2000:])
    return float(m.group(1)), wall


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cells", required=True, help="folder with NAME.noisy.ply, NAME.clean.ply, NAME.json")
    ap.add_argument("--out", required=True, help="results JSON to write")
    ap.add_argument("--jobs", type=int, default=1, help="configurations run at once (default 1: sequential)")
    ap.add_argument("--threads", type=int, default=0,
                    help="threads per classical_smooth run (default 0: all cores when --jobs 1, else cores/jobs)")
    ap.add_argument("--tool", default=DEFAULT_TOOL, help="classical_smooth binary (default %(default)s)")
    ap.add_argument("--hybridpf", default=DEFAULT_HYBRIDPF, help="hybridpf binary (default %(default)s)")
    ap.add_argument("--nice", type=int, default=19, help="niceness of the child processes (default 19)")
    ap.add_argument("--poll", type=int, default=30, help="seconds between checks for the hybridpf binary")
    ap.add_argument("--settle", type=int, default=20, help="the binary must be unchanged this many seconds")
    ap.add_argument("--wait-timeout", type=int, default=3 * 3600, help="give up waiting for hybridpf after this")
    ap.add_argument("--only", help="comma-separated config names to run (default: the whole grid)")
    args = ap.parse_args()

    if args.jobs < 1:
        raise SystemExit("--jobs must be >= 1")
    if not (os.path.isfile(args.tool) and os.access(args.tool, os.X_OK)):
        raise SystemExit("%s not found: build it with\n  cmake -S tools/classical -B target/classical && "
                         "cmake --build target/classical" % args.tool)
    threads = args.threads or (0 if args.jobs == 1 else max(1, (os.cpu_count() or 1) // args.jobs))
    configs = grid()
    if args.only:
        wanted = set(args.only.split(","))
        unknown = wanted - {c[0] for c in configs}
        if unknown:
            raise SystemExit("unknown config(s) %s; known: %s" % (", ".join(sorted(unknown)),
                                                                 ", ".join(c[0] for c in configs)))
        configs = [c for c in configs if c[0] in wanted]
    cells = find_cells(args.cells)
    evaluate = Evaluator(args.hybridpf, args.nice, args.poll, args.settle, args.wait_timeout)

    results = {
        "tool": os.path.abspath(args.tool),
        "hybridpf": os.path.abspath(args.hybridpf),
        "started": datetime.datetime.now().isoformat(timespec="seconds"),
        "jobs": args.jobs,
        "threads_per_run": threads or os.cpu_count(),
        "cpu_count": os.cpu_count(),
        "grid": {name: {"method": method, "params": params} for name, method, params in configs},
        "cells": {},
    }
    for c in cells:
        results["cells"][c["name"]] = {"noisy_file": os.path.abspath(c["noisy"]), "clean": os.path.abspath(c["clean"]),
                                       "mesh": os.path.abspath(c["mesh"]), "points": ply_vertex_count(c["noisy"]),
                                       "noisy": None, "configs": {}}
    lock = threading.Lock()
    failures = []

    def save():
        tmp = args.out + ".tmp"
        with open(tmp, "w") as fh:
            json.dump(results, fh, indent=1, sort_keys=False)
            fh.write("\n")
        os.replace(tmp, args.out)

    tmpdir = tempfile.mkdtemp(prefix="classical_sweep_")
    try:
        def run_one(cell, name, method, params):
            entry = results["cells"][cell["name"]]
            out = os.path.join(tmpdir, "%s.%s.ply" % (cell["name"], name))
            rec = {"method": method, "params": params}
            try:
                load = os.getloadavg()[0]
                secs, wall = smooth(args.tool, args.nice, threads, method, params, cell["noisy"], out)
                rec.update(seconds=secs, wall_seconds=round(wall, 4), loadavg_1min=load)
                n = ply_vertex_count(out)
                rec["points"] = n
                if n != entry["points"]:
                    raise RuntimeError("output has %d points, input %d" % (n, entry["points"]))
                log("%s %s: smoothed in %.3f s" % (cell["name"], name, secs))
                value = evaluate(out, cell["clean"], cell["mesh"])
                if value.get("filtered_points") not in (None, n):
                    raise RuntimeError("hybridpf eval read %s points, expected %d" % (value.get("filtered_points"), n))
                rec.update(cd=value["cd_x1e4"], p2m=value["p2m_x1e4"])
                log("%s %s: cd %.4f p2m %.4f" % (cell["name"], name, rec["cd"], num(rec["p2m"])))
            except Exception as exc:  # recorded, the sweep goes on
                rec["error"] = str(exc)
                log("%s %s: FAILED: %s" % (cell["name"], name, exc))
                with lock:
                    failures.append((cell["name"], name))
            finally:
                if os.path.exists(out):
                    os.remove(out)
            with lock:
                entry["configs"][name] = rec
                save()

        def run_noisy(cell):
            entry = results["cells"][cell["name"]]
            try:
                value = evaluate(cell["noisy"], cell["clean"], cell["mesh"])
                rec = {"cd": value["cd_x1e4"], "p2m": value["p2m_x1e4"]}
            except Exception as exc:
                rec = {"error": str(exc)}
                with lock:
                    failures.append((cell["name"], "noisy"))
            with lock:
                entry["noisy"] = rec
                save()

        save()
        jobs = [(c, name, method, params) for c in cells for name, method, params in configs]
        # Each job smooths (which needs no hybridpf), then evaluates, waiting
        # for the hybridpf binary if it is not there yet; with --jobs 1 the
        # sweep is strictly sequential.
        with concurrent.futures.ThreadPoolExecutor(max_workers=args.jobs) as pool:
            futures = [pool.submit(run_one, *j) for j in jobs]
            futures += [pool.submit(run_noisy, c) for c in cells]
            for f in futures:
                f.result()
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)

    for entry in results["cells"].values():
        ok = {k: v for k, v in entry["configs"].items() if "error" not in v}
        by_cd = [(v["cd"], k) for k, v in ok.items() if v.get("cd") is not None]
        by_p2m = [(v["p2m"], k) for k, v in ok.items() if v.get("p2m") is not None]
        entry["best_by_cd"] = {"config": min(by_cd)[1], "cd": min(by_cd)[0]} if by_cd else None
        entry["best_by_p2m"] = {"config": min(by_p2m)[1], "p2m": min(by_p2m)[0]} if by_p2m else None
    results["finished"] = datetime.datetime.now().isoformat(timespec="seconds")
    results["failures"] = ["%s/%s" % f for f in failures]
    save()

    for name, entry in results["cells"].items():
        print("%s (%d points)" % (name, entry["points"]))
        base = entry.get("noisy") or {}
        if "cd" in base:
            print("  %-24s cd %9.4f  p2m %9.4f" % ("noisy input", base["cd"], num(base["p2m"])))
        for cname, rec in entry["configs"].items():
            if "error" in rec:
                print("  %-24s ERROR %s" % (cname, rec["error"]))
            else:
                print("  %-24s cd %9.4f  p2m %9.4f  %7.3f s" % (cname, rec["cd"], num(rec["p2m"]),
                                                                rec["seconds"]))
        print("  best by CD: %s   best by P2M: %s" % ((entry["best_by_cd"] or {}).get("config"),
                                                   (entry["best_by_p2m"] or {}).get("config")))
    print("wrote %s" % args.out)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())

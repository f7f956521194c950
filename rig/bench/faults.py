"""`rig bench kill-resume`: kill -9 a simulated collection at random moments, resume it, and check that no
completed trial changed, no orphan is left and the final count is right.

Each round starts `rig collect --mock --sim-speed max --resume` as its own process group, waits a random delay
(uniform over [0.3 s, --max-delay]) and sends SIGKILL; the completed trials are fingerprinted (SHA-256 of
every file) after each kill. A last `--resume` runs to the end. The figures: kills that landed (a round
that finished before its moment is not a kill), trials completed before each kill and still byte-identical at
the end, orphans (`.partial` folders or `.tmp` files) and the final usable count against the planned one.
`kill_resume` is also what tests/test_faults.py runs, with three moments.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mock.catalog import load_catalog
from protocols.registry import ObjectInfo, save_registry
from protocols.trial_files import PARTIAL_SUFFIX
from rig.commands.acquire_common import check_data_dir
from rig.errors import UserError


def fingerprint(trial_dir: Path) -> dict[str, str]:
    return {str(p.relative_to(trial_dir)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(trial_dir.rglob("*")) if p.is_file()}


def completed(obj_dir: Path) -> dict[str, dict[str, str]]:
    """Fingerprints of every completed trial folder (a final name with its meta.json)."""
    if not obj_dir.is_dir():
        return {}
    return {p.name: fingerprint(p) for p in sorted(obj_dir.glob("trial_*"))
            if p.is_dir() and not p.name.endswith(PARTIAL_SUFFIX) and (p / "meta.json").exists()}


def orphans(obj_dir: Path) -> list[str]:
    """What an interrupted run may leave and a finished one must not: `.partial` folders, `.tmp` files."""
    found = [p for p in obj_dir.rglob("*") if p.name.endswith(PARTIAL_SUFFIX) or p.name.endswith(".tmp")]
    return sorted(str(p.relative_to(obj_dir)) for p in found)


def collect_command(data: Path, obj: str, trials: int, config: Path | None, catalog: Path | None) -> list[str]:
    cmd = [sys.executable, "-m", "rig.cli", "collect", "--mock", "--sim-speed", "max", "--quiet", "--object", obj,
           "--data", str(data), "--trials", str(trials), "--resume"]
    if config is not None:
        cmd += ["--config", str(config)]
    if catalog is not None:
        cmd += ["--objects", str(catalog)]
    return cmd


def kill_resume(data: Path, obj: str, trials: int, moments: int, rng: random.Random, max_delay_s: float,
                config: Path | None = None, catalog: Path | None = None, timeout_s: float = 600.0) -> dict:
    """Run the kill/resume rounds; returns the figures and, per kill, the fingerprints taken right after it."""
    cmd = collect_command(data, obj, trials, config, catalog)
    obj_dir = Path(data) / obj
    rounds, t0 = [], time.monotonic()
    for _ in range(moments):
        delay = rng.uniform(0.3, max_delay_s)
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                start_new_session=True)
        try:
            _, err = proc.communicate(timeout=delay)
            killed = False
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            _, err = proc.communicate(timeout=30)
            killed = True
        rounds.append({"delay_s": round(delay, 3), "killed": killed, "exit": proc.returncode,
                       "stderr": "" if killed else err.strip(), "completed": completed(obj_dir)})
    final = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, timeout=timeout_s)
    after = completed(obj_dir)
    changed = sorted({name for r in rounds for name, fp in r["completed"].items() if after.get(name) != fp})
    session = json.loads((obj_dir / "session.json").read_text())
    usable = [name for name in after
              if not json.loads((obj_dir / name / "meta.json").read_text()).get("flags")]
    return {"rounds": rounds, "kills": sum(r["killed"] for r in rounds), "final_exit": final.returncode,
            "final_stderr": final.stderr, "completed": after, "changed": changed, "orphans": orphans(obj_dir),
            "planned": len(session["plan"]), "status": session.get("status"), "usable": len(usable),
            "wall_s": round(time.monotonic() - t0, 1)}


def _handler(args: argparse.Namespace) -> int:
    if args.moments < 1 or args.trials < 1:
        raise UserError("--moments and --trials must be at least 1")
    data = check_data_dir(args.scratch) if args.scratch else Path(tempfile.mkdtemp(prefix="rig-kill-resume-"))
    if (data / args.object).exists():
        raise UserError(f"{data / args.object} exists: give an empty --scratch folder")
    catalog = load_catalog()
    if args.object not in catalog:
        raise UserError(f"unknown object '{args.object}' in mock/objects.toml")
    spec = catalog[args.object]
    crit = spec.critical_opening_mm()
    save_registry(data, {args.object: ObjectInfo(name=args.object, category=spec.category, width_mm=spec.width_mm,
                                                 mass_g=spec.mass_g, critical_width_mm=round(crit, 4),
                                                 calibration={"method": "analytic (bench)", "tolerance": 0.5})})
    seed = args.seed if args.seed is not None else random.SystemRandom().randrange(1 << 30)
    res = kill_resume(data, args.object, args.trials, args.moments, random.Random(seed), args.max_delay)
    print(f"kill-resume: {args.object}, {args.trials} trials, {args.moments} moments (seed {seed}), "
          f"{res['wall_s']} s in {data}")
    for i, r in enumerate(res["rounds"]):
        ended = "SIGKILL at" if r["killed"] else f"ended by itself (exit {r['exit']}) before"
        print(f"  round {i + 1}: {ended} {r['delay_s']:.2f} s, {len(r['completed'])} trials completed"
              + (f": {r['stderr'].splitlines()[-1]}" if r["stderr"] else ""))
    before = {name for r in res["rounds"] for name in r["completed"]}
    print(f"  kills landed: {res['kills']} of {args.moments}; completed before a kill: {len(before)}, changed "
          f"since: {len(res['changed'])}; orphans: {len(res['orphans'])}; final resume exit {res['final_exit']}, "
          f"status {res['status']}, {len(res['completed'])}/{res['planned']} trials on disk, {res['usable']} "
          f"usable of {args.trials}")
    ok = (not res["changed"] and not res["orphans"] and res["final_exit"] == 0 and res["status"] == "complete"
          and len(res["completed"]) == res["planned"] and res["usable"] == args.trials)
    print("  verdict: " + ("ok" if ok else "FAILED"))
    return 0 if ok else 1


def add_bench_arguments(p) -> None:
    """The options of `rig bench kill-resume` (rig/commands/bench.py builds its parser when it runs)."""
    p.add_argument("--object", default="tea_box")
    p.add_argument("--trials", type=int, default=30)
    p.add_argument("--moments", type=int, default=10)
    p.add_argument("--max-delay", type=float, default=60.0, help="latest kill moment after a round starts (s)")
    p.add_argument("--seed", type=int, default=None, help="seed of the kill moments (default: random, printed)")
    p.add_argument("--scratch", default=None, help="an empty folder for the data (default: a temp folder)")
    p.set_defaults(handler=_handler)

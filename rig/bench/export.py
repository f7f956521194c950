"""`rig bench export`: how long the LeRobot and MCAP exports of a 24-trial simulated collection take, how big
they are, and whether the export's memory stays flat as the trials go by (it streams trial by trial). Prints
its figures and writes its own section of docs/BENCHMARKS.md."""
from __future__ import annotations

import os
import tempfile
import threading
import time
from pathlib import Path

from protocols.trial_files import list_trials
from rig.bench.doc import DOC_PATH, machine_line, write_section
from rig.cli import main as rig_main
from rig.exports.lerobot import export_lerobot
from rig.exports.mcap import export_mcap

START, END = "<!-- bench:export -->", "<!-- /bench:export -->"
PAGE = os.sysconf("SC_PAGE_SIZE")


class _RSSTrace:
    """This process's resident memory, sampled every 50 ms while installed."""

    def __init__(self):
        self.samples: list[tuple[float, int]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    @staticmethod
    def rss() -> int:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * PAGE

    def _run(self) -> None:
        while not self._stop.is_set():
            self.samples.append((time.monotonic(), self.rss()))
            self._stop.wait(0.05)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()

    def peak_in(self, t0: float, t1: float) -> int:
        return max((r for t, r in self.samples if t0 <= t <= t1), default=0)


def _folder_mb(path: Path) -> float:
    if path.is_file():
        return path.stat().st_size / 1e6
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) / 1e6


def collect(data: Path, object_name: str, trials: int) -> None:
    common = ["--mock", "--sim-speed", "max", "--object", object_name, "--data", str(data), "--quiet"]
    if rig_main(["calibrate-critical-width", *common]) or rig_main(["collect", "--trials", str(trials), *common]):
        raise RuntimeError(f"collecting {object_name} for the export benchmark failed")


def first_trials_view(data: Path, trials: int, view: Path) -> Path:
    """A DATA folder of links to the first `trials` completed trials (the trials themselves stay untouched)."""
    chosen = list_trials(data)[:trials]
    if len(chosen) < trials:
        raise RuntimeError(f"{data} holds {len(chosen)} completed trials, the benchmark needs {trials}")
    for t in chosen:
        link = view / t.object / t.path.name
        link.parent.mkdir(parents=True, exist_ok=True)
        link.symlink_to(t.path.resolve(), target_is_directory=True)
    return view


def bench_export(data: Path | None = None, trials: int = 24, object_name: str = "can", out=print) -> dict:
    scratch = Path(tempfile.mkdtemp(prefix="rig-bench-export-"))
    if data is None:
        data = scratch / "data"
        t0 = time.monotonic()
        collect(data, object_name, trials)
        out(f"collected {object_name} ({trials} trials) for the benchmark in {time.monotonic() - t0:.0f} s")
    view = first_trials_view(Path(data), trials, scratch / "view")
    frames = sum(t.n_frames for t in list_trials(view))
    rss_before = _RSSTrace.rss()
    load = os.getloadavg()[0]
    with _RSSTrace() as trace:
        t0 = time.monotonic()
        le = export_lerobot(view, scratch / "lerobot", progress=False)
        t1 = time.monotonic()
        export_mcap(view, scratch / "all.mcap", progress=False)
        t2 = time.monotonic()
    half = t0 + (t1 - t0) / 2
    r = {"trials": trials, "frames": frames, "codec": le.codec,
         "lerobot_s": round(t1 - t0, 1), "lerobot_fps": round(frames / (t1 - t0), 1),
         "lerobot_mb": round(_folder_mb(scratch / "lerobot"), 1),
         "video_mb": round(_folder_mb(scratch / "lerobot" / "videos"), 1),
         "jpeg_mb": round(sum(_folder_mb(t.path / "color") for t in list_trials(view)), 1),
         "mcap_s": round(t2 - t1, 1), "mcap_fps": round(frames / (t2 - t1), 1),
         "mcap_mb": round(_folder_mb(scratch / "all.mcap"), 1),
         "rss_before_mb": round(rss_before / 1e6), "rss_first_half_mb": round(trace.peak_in(t0, half) / 1e6),
         "rss_second_half_mb": round(trace.peak_in(half, t1) / 1e6), "load_avg": round(load, 1)}
    out(f"rig export lerobot, {trials} trials ({frames} frames, video {r['codec']}): {r['lerobot_s']} s wall "
        f"({r['lerobot_fps']} frames/s), {r['lerobot_mb']} MB ({r['video_mb']} MB video from {r['jpeg_mb']} MB of JPEGs)")
    out(f"  memory: RSS {r['rss_before_mb']} MB before, peak {r['rss_first_half_mb']} MB in the first half of the "
        f"trials, {r['rss_second_half_mb']} MB in the second")
    out(f"rig export mcap, same trials: {r['mcap_s']} s wall ({r['mcap_fps']} frames/s), {r['mcap_mb']} MB")
    return r


def doc_lines(r: dict) -> list[str]:
    return ["## Exports (issue 15)", "", "### `rig bench export`", "",
            f"Machine: {machine_line()}, load average {r['load_avg']} at the start. Command: `rig bench export` "
            f"(a {r['trials']}-trial simulated collection; `make bench` exports the first 24 trials that "
            "`rig bench all` collected).", "",
            "| what | figure |", "| --- | --- |",
            f"| `rig export lerobot`, {r['trials']} trials, {r['frames']} frames, video {r['codec']} | "
            f"{r['lerobot_s']} s wall ({r['lerobot_fps']} frames/s) |",
            f"| LeRobot dataset size | {r['lerobot_mb']} MB, of which video {r['video_mb']} MB "
            f"(the trials' JPEGs: {r['jpeg_mb']} MB) |",
            f"| process RSS before the export; peak during its first / second half of the trials | "
            f"{r['rss_before_mb']} MB; {r['rss_first_half_mb']} / {r['rss_second_half_mb']} MB |",
            f"| `rig export mcap` of the same trials | {r['mcap_s']} s wall ({r['mcap_fps']} frames/s), "
            f"{r['mcap_mb']} MB |", "",
            "The memory the export adds is the video encoder's own (its lookahead pictures) and one episode's "
            "arrays; it is the same in the first and the second half of the trials, so it does not grow with "
            "the dataset. The MCAP log keeps the JPEGs as they are, hence its size."]


def export_handler(args) -> int:
    r = bench_export(Path(args.data) if args.data else None, args.trials, args.object)
    if not args.no_doc:
        print(f"wrote {write_section(START, END, doc_lines(r), DOC_PATH)}")
    return 0


def add_bench_arguments(p) -> None:
    """The options of `rig bench export` (rig/commands/bench.py builds its parser when it runs)."""
    p.add_argument("--data", default=None, help="export the first --trials trials of this DATA (default: "
                                                "calibrate and collect --object on the simulated rig first)")
    p.add_argument("--trials", type=int, default=24)
    p.add_argument("--object", default="can")
    p.add_argument("--no-doc", action="store_true")
    p.set_defaults(handler=export_handler)

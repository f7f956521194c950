"""`rig bench monitor` end to end, at its smallest: one short row per mode beside the simulated rig recording,
the fastest-vs-fp32 replay, and its section of a BENCHMARKS.md that keeps every other section."""
import io
import math

from rig.bench_monitor import SECTION_END, SECTION_START, run_bench


def test_bench_monitor_measures_both_modes_and_rewrites_only_its_own_section(tmp_path):
    doc = tmp_path / "BENCHMARKS.md"
    doc.write_text(f"# Benchmarks\n\n<!-- other -->\nkept\n<!-- /other -->\n\n{SECTION_START}\nstale\n{SECTION_END}\n")
    out = io.StringIO()
    rows = run_bench(seconds=1.0, threads=1, backbones=("resnet18",), image_sizes=("64x48",), doc=doc, out=out,
                     isolations=("thread",))
    assert [(r.backbone, r.image_size, r.mode) for r in rows] == [("resnet18", "64x48", "fp32"),
                                                                  ("resnet18", "64x48", "fastest")]
    for r in rows:
        assert r.trials >= 1 and r.frames_recorded > 0 and r.recording_dropped == 0
        assert 0 < r.frames_monitored <= r.frames_recorded and r.skipped <= r.frames_recorded
        assert r.seconds >= 1.0 and r.rate_hz > 0
        assert len(r.latency_ms) == r.frames_monitored and min(r.latency_ms) > 0
        assert all(0 <= own <= lat + 1e-9 for own, lat in zip(r.own_latency_ms, r.latency_ms))
        assert r.slipping_trials + r.stable_trials == r.trials
    assert rows[0].backend.startswith("eager fp32") and "heads eager" in rows[0].backend
    text = doc.read_text()
    assert "<!-- other -->\nkept\n<!-- /other -->" in text and "stale" not in text
    assert text.count(SECTION_START) == 1 and text.count(SECTION_END) == 1
    section = text.split(SECTION_START)[1].split(SECTION_END)[0]
    table = [line for line in section.splitlines() if line.startswith("| resnet18 | 64x48 |")]
    assert len(table) == 2 and "| fp32 |" in table[0] and "| fastest |" in table[1]
    replay = [line for line in section.splitlines() if line.startswith("| resnet18@64x48 |")]
    assert len(replay) == 1
    max_dp = float(replay[0].split("|")[4])
    assert math.isfinite(max_dp) and max_dp < 1e-3            # the fastest mode computes the same p(slip)
    assert "RANDOMLY INITIALISED" in section and f"written to {doc}" in out.getvalue()

"""The live slip monitor: streaming CNN-MSTCN inference beside acquisition, the slip reflex hook, the live view.

streaming: StreamingMonitor (one new frame -> p(slip), exact vs the offline model), load_run and the speed-mode
runners. worker: MonitorWorker (its own thread behind a drop-oldest queue; never blocks the recorder) and
open_monitor. process: the same StreamingMonitor in a child process. reflex: SlipReflex, the protocols hook
behind `--on-slip log|stop|regrasp`. live_view / video / foxglove_view: `rig monitor` and `--view`.
Nothing is re-exported here: importing the package must not load torch (`rig --help` stays fast).
"""

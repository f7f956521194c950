"""One module per `rig` subcommand; each has `register(subparsers)` (see rig/cli.py).

Why the commands import their heavy modules inside the handler and not at the top: `rig` imports every command
module to build its parser, so anything imported here at module level is paid by every `rig ...`, `rig --help`
included. `import rig.cli` takes 0.1-0.4 s; with the learning, monitor, export and simulator modules at the top
it took 16-27 s on a loaded 2-core build machine (2026-12-17; torch, cv2 and pyrealsense2 are most of it).
Light modules of ours (the shell, protocols' formats, drivers' errors) are imported at the top as usual.
"""

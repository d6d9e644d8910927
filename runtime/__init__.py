"""Runtimes: what runs the stages. `plugins` knows the built-in plugins and loads the
registry, `selection` turns stage choices and settings into a Selection, `inprocess` plans
and executes runs in one process, `distributed` runs coordinator, trackers and world as
processes over Zenoh, `bench` runs the paper's experiments, `offline` reads recordings
back (replay, audit, diff, render), `tools` writes the generated schemas and docs."""

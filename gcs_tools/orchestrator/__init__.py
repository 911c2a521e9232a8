"""Orchestration: `octo-sim` and the stacks it starts (in-process, over the link, whole stack, HIL).

The only part of the repository that imports `sitl` beside `sitl` itself."""

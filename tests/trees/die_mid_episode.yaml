# The worker running this tree dies in its first tick (tests/test_bench_runs.py).
name: die_mid_episode
imports: [crash_leaves]
root:
  sequence: [observe, exit_process]

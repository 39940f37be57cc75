# Largest-First, but an episode raises while the file $flag exists on the heap with seed
# $seed (tests of bench errors: tests/test_bench_runs.py, tests/test_bench.py).
name: raise_on_flag
imports: [crash_leaves]
params: {t_thresh: 0.15, flag: "", seed: 6}
root:
  selector:
    - target_extracted
    - success_is_running:
        sequence:
          memory: true
          children:
            - raise_on_heap: {seed: $seed, flag: $flag}
            - within_step_limit: {per_object: 2}
            - target_in_bin
            - observe
            - segment: {method: auto}
            - recognize_target: {method: auto, threshold: 0.9}
            - rank_objects: {order: largest_first, target_first: true}
            - plan_grasp: {policies: [suction, parallel_jaw], threshold: $t_thresh}
            - execute

# Largest-First with leaves that hurt their worker on chosen heaps (by seed): a worker
# that dies on $die_seed every time, on $once_seed while the file $once_flag exists, and
# a heap ($block_seed) held while the file $block_flag exists (tests/test_bench_faults.py).
name: bench_faults
imports: [bench_fault_leaves]
params:
  t_thresh: 0.15
  die_seed: -1
  once_seed: -1
  once_flag: ""
  block_seed: -1
  block_flag: ""
root:
  selector:
    - target_extracted
    - success_is_running:
        sequence:
          memory: true
          children:
            - bench_exit_on_heap: {seed: $die_seed}
            - bench_exit_on_heap: {seed: $once_seed, flag: $once_flag}
            - bench_block_on_heap: {seed: $block_seed, flag: $block_flag}
            - within_step_limit: {per_object: 2}
            - target_in_bin
            - observe
            - segment: {method: auto}
            - recognize_target: {method: auto, threshold: 0.9}
            - rank_objects: {order: largest_first, target_first: true}
            - plan_grasp: {policies: [suction, parallel_jaw], threshold: $t_thresh}
            - execute

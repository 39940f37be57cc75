# SUCCESS if the target is recognised with recognize_target's default threshold (t_r),
# else a failure no leaf names (tests/test_episode_outcomes.py).
name: see_target
root:
  sequence: [observe, segment, recognize_target, target_visible]

# Looks and never acts or ends: only run_episode's max_ticks stops it.
name: observe_forever
root:
  success_is_running: observe

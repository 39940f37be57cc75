name: ill_typed
root:
  sequence:
    - dummy_config:
        count: 1
        enabled: "yes please"

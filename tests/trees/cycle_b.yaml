name: cycle_b
root:
  selector:
    - subtree:
        file: cycle_a.yaml

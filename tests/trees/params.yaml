name: params
params:
  count: 4
  threshold: 0.25
  whole: 1
  flag: true
  label: hello
  policies: [suction]
  weights: [1, 2.5]
  nothing: null
  dollar: $$literal
  label2: parallel_jaw
root:
  sequence:
    - dummy_config:
        count: $count
        threshold: $threshold
        enabled: $flag
        label: $label
        policies: $policies
        weights: $weights
        limit: $nothing
    - dummy_config: {count: 1, threshold: $whole, label: $$money}
    - dummy_config: {count: 1, label: $dollar}
    - dummy_config: {count: 1, label: "$$", policies: [$label2, suction]}

name: part
params:
  expect: 1
  grace: 1
root:
  sequence:
    - dummy_reader: {expect: $expect}
    - retry: {times: $grace, child: dummy_status}
    - subtree: common/leaf.yaml

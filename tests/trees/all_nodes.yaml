name: all_nodes
description: Every node kind of the language, once.
params:
  tries: 3
  wait: 2
root:
  selector:
    name: root
    children:
      - sequence:
          memory: true
          children: [dummy_status, {dummy_status: {status: failure}}]
      - sequence: [dummy_status, dummy_writer]
      - selector: [dummy_status: {status: failure}]
      - selector:
          memory: true
          name: remembering
          children: [dummy_status]
      - parallel: [dummy_status, dummy_status]
      - parallel: {policy: one, children: [dummy_status], name: any}
      - parallel: {policy: all, children: [dummy_status]}
      - inverter: dummy_status
      - inverter: {child: dummy_status, name: flip}
      - success_is_running: {dummy_status: {status: success}}
      - success_is_failure:
          sequence: [dummy_status]
      - failure_is_success: {name: forgive, child: {dummy_status: {status: failure}}}
      - failure_is_running: dummy_status
      - running_is_failure: dummy_status
      - retry: {times: $tries, child: dummy_status}
      - repeat: {times: 2, child: dummy_status, name: twice}
      - timeout: {seconds: $wait, child: dummy_status}
      - dummy_writer: {value: 7, name: write seven}
      - dummy_reader: null

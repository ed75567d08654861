format: nistbench-labels/1
run_id: rj45-011
annotator: truth
domain:
  name: insertion
  version: 1
segments:  # [start_ns, end_ns, state]
- [1767225600000000000, 1767225604000000000, FREE]
- [1767225604000000000, 1767225605700000000, ONSURFACE]
- [1767225605700000000, 1767225641600000000, SEARCHING]
